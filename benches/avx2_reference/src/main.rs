//! `cargo run --release` (in this folder): float32 rates on this CPU, GFLOP/s, best of `REPS` timings each, by
//! the wall clock and per second of this process's CPU time (which leaves out the time other processes held
//! the cores; at 2 threads it is the rate per core).
//! `fma_peak`: 12 independent chains of 8-wide FMAs on registers, nothing loaded (the hardware's ceiling);
//! `gemm` crate: `C = A Bᵀ` (row-major `A [m, k]`, `B [n, k]`, the layout of a PyTorch Linear) on the shapes
//! of `crates/nsdp-nn/examples/gemm_rate.rs` and on 2048³, single-threaded and on 2 threads.
use std::arch::x86_64::*;
use std::time::Instant;

const REPS: usize = 7;

#[target_feature(enable = "avx2,fma")]
unsafe fn fma_chains(iters: usize) -> f32 {
    let (x, y) = (_mm256_set1_ps(0.999_999), _mm256_set1_ps(1e-7));
    let mut acc = [_mm256_set1_ps(1.0); 12];
    for _ in 0..iters {
        for a in acc.iter_mut() {
            *a = _mm256_fmadd_ps(*a, x, y);
        }
    }
    let mut out = [0.0f32; 8];
    _mm256_storeu_ps(out.as_mut_ptr(), acc.iter().fold(_mm256_setzero_ps(), |s, &a| _mm256_add_ps(s, a)));
    out.iter().sum()
}

fn fma_peak(threads: usize) -> (f64, f64) {
    let iters = 50_000_000;
    let flop = (threads * iters * 12 * 8 * 2) as f64 / 1e9;
    let (wall, cpu) = best_time(|| {
        std::thread::scope(|s| {
            // SAFETY: main checked AVX2 and FMA.
            let hs: Vec<_> = (0..threads).map(|_| s.spawn(|| unsafe { fma_chains(iters) })).collect();
            std::hint::black_box(hs.into_iter().map(|h| h.join().unwrap()).sum::<f32>());
        })
    });
    (flop / wall, flop / cpu)
}

/// This process's CPU time in seconds (`CLOCK_PROCESS_CPUTIME_ID`, Linux).
fn cpu_seconds() -> f64 {
    #[repr(C)]
    struct Timespec {
        sec: i64,
        nsec: i64,
    }
    extern "C" {
        fn clock_gettime(clock: i32, t: *mut Timespec) -> i32;
    }
    let mut t = Timespec { sec: 0, nsec: 0 };
    // SAFETY: `t` is a valid timespec (64-bit Linux layout) to write; clock 2 is CLOCK_PROCESS_CPUTIME_ID.
    assert_eq!(unsafe { clock_gettime(2, &mut t) }, 0);
    t.sec as f64 + t.nsec as f64 * 1e-9
}

/// Best wall time and best CPU time of `REPS` runs after a warm-up.
fn best_time(mut f: impl FnMut()) -> (f64, f64) {
    f();
    (0..REPS).fold((f64::INFINITY, f64::INFINITY), |(w, c), _| {
        let (t, c0) = (Instant::now(), cpu_seconds());
        f();
        (w.min(t.elapsed().as_secs_f64()), c.min(cpu_seconds() - c0))
    })
}

fn gemm_rate(m: usize, k: usize, n: usize, threads: usize) -> (f64, f64) {
    let a: Vec<f32> = (0..m * k).map(|i| ((i * 7) % 11) as f32 * 0.1).collect();
    let b: Vec<f32> = (0..n * k).map(|i| ((i * 5) % 13) as f32 * 0.01).collect();
    let mut c = vec![0.0f32; m * n];
    let par = if threads == 1 { gemm::Parallelism::None } else { gemm::Parallelism::Rayon(threads) };
    let calls = (2e9 / (2.0 * (m * k * n) as f64)) as usize + 1;
    let (wall, cpu) = best_time(|| {
        for _ in 0..calls {
            // SAFETY: a is [m, k] row-major (column stride 1, row stride k); Bᵀ is [k, n] read from b [n, k]
            // (column stride k, row stride 1); c is [m, n] row-major; all three sized for that.
            unsafe {
                gemm::gemm(
                    m,
                    n,
                    k,
                    c.as_mut_ptr(),
                    1,
                    n as isize,
                    false,
                    a.as_ptr(),
                    1,
                    k as isize,
                    b.as_ptr(),
                    k as isize,
                    1,
                    0.0,
                    1.0,
                    false,
                    false,
                    false,
                    par,
                )
            }
        }
        std::hint::black_box(&c);
    });
    let flop = 2.0 * (m * k * n * calls) as f64 / 1e9;
    (flop / wall, flop / cpu)
}

fn main() {
    assert!(is_x86_feature_detected!("avx2") && is_x86_feature_detected!("fma"), "needs AVX2+FMA");
    for threads in [1, 2] {
        let (wall, cpu) = fma_peak(threads);
        println!("fma_peak threads={threads}: {wall:.1} GFLOP/s wall, {cpu:.1} GFLOP/s of CPU time");
    }
    let shapes = [
        (448, 200, 200),
        (512, 120, 120),
        (1600, 256, 256),
        (64, 200, 768),
        (512, 128, 128),
        (256, 3, 120),
        (256, 120, 120),
        (256, 256, 256),
        (2048, 2048, 2048),
    ];
    for threads in [1, 2] {
        for &(m, k, n) in &shapes {
            let (wall, cpu) = gemm_rate(m, k, n, threads);
            println!("gemm crate threads={threads} {m}x{k}x{n}: {wall:.1} GFLOP/s wall, {cpu:.1} GFLOP/s of CPU time");
        }
    }
}

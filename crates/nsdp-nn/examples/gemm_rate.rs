//! Achieved rate of the packed GEMM on the network's shapes: `cargo run --release -p nsdp-nn --example gemm_rate`
//! (`NSDP_PORTABLE=1` for the portable path). One thread; best of 5 timings of ~2 GFLOP per shape, by the
//! wall clock and (on Linux) by the thread's CPU time, which excludes the time other processes held the core.
use ndarray::Array2;
use nsdp_nn::PackedLinear;
use std::time::Instant;

/// This thread's CPU time in seconds (`CLOCK_THREAD_CPUTIME_ID`), 0 where unavailable.
fn thread_cpu_seconds() -> f64 {
    #[cfg(target_os = "linux")]
    {
        #[repr(C)]
        struct Timespec {
            sec: i64,
            nsec: i64,
        }
        extern "C" {
            fn clock_gettime(clock: i32, t: *mut Timespec) -> i32;
        }
        let mut t = Timespec { sec: 0, nsec: 0 };
        // SAFETY: `t` is a valid timespec (64-bit Linux layout) to write; clock 3 is CLOCK_THREAD_CPUTIME_ID.
        if unsafe { clock_gettime(3, &mut t) } == 0 {
            return t.sec as f64 + t.nsec as f64 * 1e-9;
        }
    }
    0.0
}

fn main() {
    println!("kernels: {}", nsdp_nn::kernels().name());
    // rows × in × out: decoder chunks of 64 queries × 7 anchors (448) and the Res-FC trunk (512 = 64 × 8 wide
    // blocks), encoder chunks of 256 attention rows at d 120 / 256 (fc_delta's 3 → d first layer too), the
    // PAB's 1,600 rows at d 256, and the decoder's stacked per-encoding projections.
    for &(m, k, n) in &[
        (448usize, 200usize, 200usize),
        (512, 120, 120),
        (1600, 256, 256),
        (64, 200, 768),
        (512, 128, 128),
        (256, 3, 120),
        (256, 120, 120),
        (256, 256, 256),
    ] {
        let a = Array2::from_shape_fn((m, k), |(i, j)| ((i * 7 + j * 3) % 11) as f32 * 0.1);
        let w = Array2::from_shape_fn((n, k), |(i, j)| ((i * 5 + j) % 13) as f32 * 0.01);
        let pl = PackedLinear::new(w, vec![0.0; n]);
        let mut out = Array2::zeros((m, n));
        let reps = (2e9 / (2.0 * (m * k * n) as f64)) as usize + 1;
        let (mut wall, mut cpu) = (f64::INFINITY, f64::INFINITY);
        for run in 0..6 {
            let (t, c) = (Instant::now(), thread_cpu_seconds());
            for _ in 0..reps {
                pl.apply(a.view(), out.view_mut(), false);
            }
            if run > 0 {
                wall = wall.min(t.elapsed().as_secs_f64());
                cpu = cpu.min(thread_cpu_seconds() - c);
            }
        }
        let flop = 2.0 * (m * k * n * reps) as f64 / 1e9;
        println!("{m}x{k}x{n}: {:.1} GFLOP/s wall, {:.1} GFLOP/s of CPU time", flop / wall, flop / cpu);
    }
}

//! Achieved rate of the packed GEMM on decoder-like shapes: `cargo run --release -p nsdp-nn --example gemm_rate`.
use ndarray::Array2;
use nsdp_nn::gemm::PackedLinear;
use std::time::Instant;

fn main() {
    for &(m, k, n) in
        &[(448usize, 200usize, 200usize), (512, 120, 120), (1600, 256, 256), (64, 200, 768), (512, 128, 128)]
    {
        let a = Array2::from_shape_fn((m, k), |(i, j)| ((i * 7 + j * 3) % 11) as f32 * 0.1);
        let w = Array2::from_shape_fn((n, k), |(i, j)| ((i * 5 + j) % 13) as f32 * 0.01);
        let pl = PackedLinear::new(w, vec![0.0; n]);
        let mut out = Array2::zeros((m, n));
        let reps = (2e9 / (2.0 * (m * k * n) as f64)) as usize + 1;
        let t = Instant::now();
        for _ in 0..reps {
            pl.apply(a.view(), out.view_mut(), false);
        }
        let s = t.elapsed().as_secs_f64();
        println!("{m}x{k}x{n}: {:.1} GFLOP/s", 2.0 * (m * k * n * reps) as f64 / s / 1e9);
    }
}

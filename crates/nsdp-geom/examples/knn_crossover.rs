//! Measure where the kd-tree kNN overtakes brute force (sets `BRUTE_FORCE_MAX_REFERENCE`).
//!
//! `cargo run --release -p nsdp-geom --example knn_crossover [-- --help]`
//! Runs single-threaded; queries = the reference set itself (the encoder's self-kNN), uniform random points,
//! seed 1. Prints ns per query for each method (tree build included), best of 7 runs.

use std::time::Instant;

use nsdp_geom::{knn_with, KnnMethod, Point3, Rng};

fn main() {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!("knn_crossover: time brute-force vs kd-tree kNN for reference sizes 16..16384 and k in {{7, 16}}.\nNo options; single thread, seed 1.");
        return;
    }
    let pool = rayon::ThreadPoolBuilder::new().num_threads(1).build().expect("thread pool");
    pool.install(|| {
        println!("{:>7} {:>3} {:>12} {:>12}", "N", "k", "brute ns/q", "kdtree ns/q");
        for &k in &[7usize, 16] {
            for &n in &[16usize, 32, 64, 128, 192, 256, 384, 512, 1024, 4096, 16384] {
                if k > n {
                    continue;
                }
                let mut rng = Rng::new(1);
                let pts: Vec<Point3> = (0..n).map(|_| [rng.next_f32(), rng.next_f32(), rng.next_f32()]).collect();
                let queries: Vec<Point3> = (0..n.max(2000)).map(|i| pts[i % n]).collect();
                let time = |m: KnnMethod| {
                    // Best of 7 runs: the machine is shared, the minimum is the least disturbed.
                    (0..7)
                        .map(|_| {
                            let t = Instant::now();
                            std::hint::black_box(knn_with(&pts, &queries, k, m));
                            t.elapsed().as_nanos() as f64 / queries.len() as f64
                        })
                        .fold(f64::INFINITY, f64::min)
                };
                let (b, t) = if n <= 4096 {
                    (time(KnnMethod::BruteForce), time(KnnMethod::KdTree))
                } else {
                    (f64::NAN, time(KnnMethod::KdTree))
                };
                println!("{n:>7} {k:>3} {b:>12.0} {t:>12.0}");
            }
        }
    });
}

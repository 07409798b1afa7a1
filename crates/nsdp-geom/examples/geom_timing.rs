//! Wall time of the geometry steps at the released configuration's sizes.
//!
//! `cargo run --release -p nsdp-geom --example geom_timing [-- --help]`
//! Uniform random cloud of 5,000 points (seed 1); FPS 5000→500→100; self-kNN k = 16 at 5,000 and 500 points;
//! decoder-like kNN of 5,000 queries among 100 anchors, k = 7; metrics on a 5,000-vertex grid mesh.
//! Each step is the best of 5 runs, on rayon's default pool.

use std::time::Instant;

use nsdp_geom::{farthest_point_sampling, knn, metrics, Mesh, Point3, Rng};

fn best_ms<T>(mut f: impl FnMut() -> T) -> f64 {
    (0..5)
        .map(|_| {
            let t = Instant::now();
            std::hint::black_box(f());
            t.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::INFINITY, f64::min)
}

fn main() {
    if std::env::args().any(|a| a == "--help" || a == "-h") {
        println!("geom_timing: time FPS, kNN and metrics at nsdp's released sizes. No options; seed 1.");
        return;
    }
    let mut rng = Rng::new(1);
    let cloud: Vec<Point3> =
        (0..5000).map(|_| [rng.next_f32() - 0.5, rng.next_f32() - 0.5, rng.next_f32() - 0.5]).collect();
    let c500: Vec<Point3> = farthest_point_sampling(&cloud, 500).iter().map(|&i| cloud[i as usize]).collect();
    let c100: Vec<Point3> = farthest_point_sampling(&c500, 100).iter().map(|&i| c500[i as usize]).collect();
    println!("threads: {}", rayon::current_num_threads());
    println!("fps 5000 -> 5000      {:8.2} ms", best_ms(|| farthest_point_sampling(&cloud, 5000)));
    println!("fps 5000 -> 500       {:8.2} ms", best_ms(|| farthest_point_sampling(&cloud, 500)));
    println!("fps 500 -> 100        {:8.2} ms", best_ms(|| farthest_point_sampling(&c500, 100)));
    println!("knn 5000 x 5000, k=16 {:8.2} ms", best_ms(|| knn(&cloud, &cloud, 16)));
    println!("knn 500 x 500, k=16   {:8.2} ms", best_ms(|| knn(&c500, &c500, 16)));
    println!("knn 5000 x 100, k=7   {:8.2} ms", best_ms(|| knn(&c100, &cloud, 7)));
    let n = 71u32; // 71² ≈ 5,000 vertices
    let vertices: Vec<Point3> = (0..n * n)
        .map(|i| [(i / n) as f32 / n as f32, (i % n) as f32 / n as f32, ((i * 7) % 13) as f32 * 1e-3])
        .collect();
    let faces: Vec<[u32; 3]> = (0..n - 1)
        .flat_map(|i| {
            (0..n - 1).flat_map(move |j| {
                let v = i * n + j;
                [[v, v + n, v + 1], [v + 1, v + n, v + n + 1]]
            })
        })
        .collect();
    let gt = Mesh { vertices, faces };
    let pred = Mesh {
        vertices: gt.vertices.iter().map(|p| [p[0], p[1], p[2] + 0.01 * p[0]]).collect(),
        faces: gt.faces.clone(),
    };
    println!("metrics 5041 vertices {:8.2} ms", best_ms(|| metrics(&pred, &gt, 1).unwrap()));
}

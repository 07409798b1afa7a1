//! Farthest point sampling with the rules of the release's CUDA kernel (SPEC 2).

use crate::{squared_distance, Point3};

/// Points with `(x*x + y*y) + z*z <= 1e-3` are never chosen nor updated. Compared in f32, as the Python
/// reference (`tools/nsdp_ref/geometry.py`) does; the CUDA kernel compares against the double 1e-3, which
/// differs for exactly one f32 magnitude (`1e-3f32` itself, eligible there, not here).
const ORIGIN_EPS: f32 = 1e-3;
/// Initial min-distance of every point, as in the kernel.
const FAR: f32 = 1e10;
/// Lanes of the max reduction; a multiple of common SIMD widths.
const LANES: usize = 8;

/// Indices of `npoint` points picked by farthest point sampling: the first is index 0 (whatever it is); every
/// point's min-squared-distance to the chosen set starts at 1e10; each step takes the largest, lowest index on
/// ties; points within √1e-3 of the origin are never chosen nor updated; when no eligible point exists the
/// step picks index 0. O(N · npoint), no allocation after setup. An empty `points` gives an empty result.
pub fn farthest_point_sampling(points: &[Point3], npoint: usize) -> Vec<u32> {
    let mut chosen = Vec::with_capacity(npoint);
    if points.is_empty() || npoint == 0 {
        return chosen;
    }
    // Compact the eligible points (in index order, so "lowest position" = "lowest index") into SoA arrays.
    let eligible: Vec<u32> = (0..points.len() as u32)
        .filter(|&i| {
            let p = points[i as usize];
            (p[0] * p[0] + p[1] * p[1]) + p[2] * p[2] > ORIGIN_EPS
        })
        .collect();
    let xyz: Vec<Point3> = eligible.iter().map(|&i| points[i as usize]).collect();
    let mut dist = vec![FAR; eligible.len()];

    let mut last = 0u32;
    chosen.push(last);
    for _ in 1..npoint {
        let centre = points[last as usize];
        let best = update_and_max(&xyz, &mut dist, centre);
        last = match best {
            // First position holding the maximum = lowest index on ties.
            Some(best) => eligible[dist.iter().position(|&d| d == best).unwrap_or(0)],
            None => 0,
        };
        chosen.push(last);
    }
    chosen
}

/// The first `count` points (all of them if fewer) of a plain farthest-point ordering of `points`: index 0
/// first, then each step the point farthest from those already taken, lowest index on ties; no index twice.
/// Unlike [`farthest_point_sampling`] (the release's kernel) no point is excluded, so it serves to thin a set
/// evenly, e.g. the handle vertices appended to the encoder cloud (SPEC 5). O(N · count).
pub fn farthest_point_order(points: &[Point3], count: usize) -> Vec<u32> {
    let count = count.min(points.len());
    let mut chosen = Vec::with_capacity(count);
    if count == 0 {
        return chosen;
    }
    let mut dist = vec![FAR; points.len()];
    let mut last = 0usize;
    loop {
        chosen.push(last as u32);
        // A taken point's distance is −∞: min() keeps it there, so it is never the maximum again.
        dist[last] = f32::NEG_INFINITY;
        if chosen.len() == count {
            return chosen;
        }
        last = update_and_argmax(points, &mut dist, points[last]);
    }
}

/// Sets at least this large are updated by chunks in parallel (the appended handle vertices of a
/// million-vertex mesh are 350,000: one core spent ~0.4 s here).
const PARALLEL_FROM: usize = 1 << 16;
/// Points per parallel chunk.
const CHUNK: usize = 1 << 14;

/// [`update_and_max`] over all of `xyz`, then the first index holding the maximum (0 when empty). Large sets go
/// by chunks in parallel: each chunk's maximum and its first index, the largest kept, the lower index on ties,
/// which is the same index as the sequential scan's.
fn update_and_argmax(xyz: &[Point3], dist: &mut [f32], centre: Point3) -> usize {
    let first_max = |offset: usize, p: &[Point3], d: &mut [f32]| {
        update_and_max(p, d, centre).map(|m| (m, offset + d.iter().position(|&x| x == m).unwrap_or(0)))
    };
    let best = if xyz.len() < PARALLEL_FROM {
        first_max(0, xyz, dist)
    } else {
        use rayon::prelude::*;
        xyz.par_chunks(CHUNK)
            .zip(dist.par_chunks_mut(CHUNK))
            .enumerate()
            .map(|(c, (p, d))| first_max(c * CHUNK, p, d))
            .reduce(
                || None,
                |a, b| match (a, b) {
                    (Some(a), Some(b)) => Some(if b.0 > a.0 || (b.0 == a.0 && b.1 < a.1) { b } else { a }),
                    (a, None) => a,
                    (None, b) => b,
                },
            )
    };
    best.map_or(0, |(_, i)| i)
}

/// `dist[i] = min(dist[i], |xyz[i] − centre|²)` and the maximum of the new `dist` (None when empty).
/// Lane-wise maxima keep the loop vectorisable; max is exact, so the result does not depend on lane order.
#[inline]
fn update_and_max(xyz: &[Point3], dist: &mut [f32], centre: Point3) -> Option<f32> {
    if dist.is_empty() {
        return None;
    }
    let mut lane_max = [f32::NEG_INFINITY; LANES];
    let mut p_chunks = xyz.chunks_exact(LANES);
    let mut d_chunks = dist.chunks_exact_mut(LANES);
    for (p, d) in (&mut p_chunks).zip(&mut d_chunks) {
        for l in 0..LANES {
            let v = d[l].min(squared_distance(p[l], centre));
            d[l] = v;
            lane_max[l] = if v > lane_max[l] { v } else { lane_max[l] };
        }
    }
    let mut best = f32::NEG_INFINITY;
    for (p, d) in p_chunks.remainder().iter().zip(d_chunks.into_remainder()) {
        let v = d.min(squared_distance(*p, centre));
        *d = v;
        best = if v > best { v } else { best };
    }
    for m in lane_max {
        best = if m > best { m } else { best };
    }
    Some(best)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;

    /// Straight transcription of the kernel's serial semantics, for comparison.
    fn fps_reference(points: &[Point3], npoint: usize) -> Vec<u32> {
        let mut temp = vec![FAR; points.len()];
        let mut out = vec![0u32];
        let mut old = 0usize;
        for _ in 1..npoint {
            let (mut best, mut besti) = (-1.0f32, 0usize);
            for k in 0..points.len() {
                let p = points[k];
                let mag = (p[0] * p[0] + p[1] * p[1]) + p[2] * p[2];
                if mag <= 1e-3f32 {
                    continue;
                }
                let d2 = squared_distance(p, points[old]).min(temp[k]);
                temp[k] = d2;
                if d2 > best {
                    best = d2;
                    besti = k;
                }
            }
            old = besti;
            out.push(old as u32);
        }
        out
    }

    fn random_points(n: usize, seed: u64) -> Vec<Point3> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| [r.next_f32() * 2.0 - 1.0, r.next_f32() * 2.0 - 1.0, r.next_f32() * 2.0 - 1.0]).collect()
    }

    fn grid(n: usize) -> Vec<Point3> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    v.push([i as f32 * 0.25 - 1.0, j as f32 * 0.25 - 0.5, k as f32 * 0.25 + 0.125]);
                }
            }
        }
        v
    }

    #[test]
    fn farthest_point_order_by_chunks_is_the_sequential_order() {
        // Above PARALLEL_FROM, with exact ties across chunk borders (every point three times, far apart), away
        // from the origin: there the order is the release's sampling as long as untaken points remain at a
        // positive distance (a taken point's copies are at distance 0, never the maximum).
        let base: Vec<Point3> =
            random_points(PARALLEL_FROM / 2 + 777, 9).into_iter().map(|p| p.map(|c| c + 3.0)).collect();
        let mut p = base.clone();
        p.extend(base.iter().rev());
        p.extend(&base[..1000]);
        assert!(p.len() >= PARALLEL_FROM);
        let got = farthest_point_order(&p, 64);
        assert_eq!(got, fps_reference(&p, 64));
        let mut unique = got.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), got.len(), "no index twice");
    }

    #[test]
    fn fps_matches_reference_on_random_points() {
        for (n, m, seed) in [(1000, 200, 1), (37, 37, 2), (5, 12, 3), (2048, 512, 4)] {
            let p = random_points(n, seed);
            assert_eq!(farthest_point_sampling(&p, m), fps_reference(&p, m), "n={n} m={m}");
        }
    }

    #[test]
    fn fps_breaks_ties_by_lowest_index_on_grids() {
        let p = grid(9);
        let got = farthest_point_sampling(&p, 300);
        assert_eq!(got, fps_reference(&p, 300));
        // Symmetric grid: the second pick is the farthest corner; all 729 points are used before repeats.
        let all = farthest_point_sampling(&p, p.len());
        let mut sorted = all.clone();
        sorted.sort();
        sorted.dedup();
        assert_eq!(sorted.len(), p.len());
    }

    #[test]
    fn fps_handles_duplicates_and_more_points_than_distinct() {
        let mut p = vec![[0.5f32, 0.5, 0.5]; 10];
        p.extend([[1.0, 1.0, 1.0]; 3]);
        let got = farthest_point_sampling(&p, 20);
        assert_eq!(got, fps_reference(&p, 20));
        assert_eq!(&got[..3], &[0, 10, 0]);
    }

    #[test]
    fn fps_skips_points_near_origin() {
        // Index 2 is far from everything but sits at the origin: never chosen, never updated.
        let p = vec![
            [1.0, 0.0, 0.0],
            [0.0, 1.0, 0.0],
            [0.0, 0.0, 0.0],
            [0.02, 0.02, 0.0],
            [-1.0, 0.0, 0.0],
            [0.0, 0.0, 0.0316],
        ];
        let got = farthest_point_sampling(&p, 6);
        assert_eq!(got, fps_reference(&p, 6));
        assert_eq!(&got[..3], &[0, 4, 1]);
        assert!(!got.contains(&2) && !got.contains(&3));
        // The magnitude test is (x*x + y*y) + z*z <= 1e-3: 0.0316² = 0.00099856 is skipped; a point whose
        // magnitude is exactly 1e-3f32 is skipped too, the next f32 above is eligible.
        assert!(!got.contains(&5));
        let at: Point3 = [f32::from_bits(0x3d01_86b8), f32::from_bits(0x38d1_b717), 0.0];
        assert_eq!((at[0] * at[0] + at[1] * at[1]) + at[2] * at[2], 1e-3f32);
        let mut r = vec![[1.0, 1.0, 1.0], at];
        assert_eq!(farthest_point_sampling(&r, 2), vec![0, 0]);
        r[1] = [0.0, 0.0, 0.0317];
        assert_eq!(farthest_point_sampling(&r, 2), vec![0, 1]);
        // Index 0 is taken first even when it is at the origin.
        let q = vec![[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [0.0, 2.0, 0.0]];
        assert_eq!(farthest_point_sampling(&q, 3), vec![0, 2, 1]);
    }

    #[test]
    fn farthest_point_order_takes_each_point_once_farthest_first() {
        // On a line: 0 first, then the far end, then the middle, then the quarter points, lowest on ties.
        let line: Vec<Point3> = (0..5).map(|i| [i as f32, 0.0, 0.0]).collect();
        assert_eq!(farthest_point_order(&line, 5), vec![0, 4, 2, 1, 3]);
        assert_eq!(farthest_point_order(&line, 2), vec![0, 4]);
        assert_eq!(farthest_point_order(&line, 9).len(), 5);
        // Points near the origin are ordinary points here, and duplicates are taken once each.
        let p = vec![[0.0f32, 0.0, 0.0], [0.01, 0.0, 0.0], [0.0, 0.0, 0.0], [0.0, 0.0, 0.0]];
        assert_eq!(farthest_point_order(&p, 4), vec![0, 1, 2, 3]);
        assert!(farthest_point_order(&[], 3).is_empty() && farthest_point_order(&line, 0).is_empty());
        // Away from the origin and without repeats it is the release's sampling.
        let r = random_points(700, 5);
        assert_eq!(farthest_point_order(&r, 300), fps_reference(&r, 300));
    }

    #[test]
    fn fps_picks_index_zero_when_nothing_is_eligible() {
        let p = vec![[0.01f32, 0.0, 0.0]; 4];
        assert_eq!(farthest_point_sampling(&p, 3), vec![0, 0, 0]);
        assert!(farthest_point_sampling(&[], 3).is_empty());
        assert!(farthest_point_sampling(&p, 0).is_empty());
    }
}

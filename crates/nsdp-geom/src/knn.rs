//! Exact k-nearest neighbours with the tie rule of SPEC 2: the k smallest squared distances (computed by
//! [`squared_distance`]), ascending, lowest index first on ties.
//!
//! A kd-tree's traversal order decides which of several equidistant points it reports, so kiddo is used only
//! to bound the answer: its k nearest give a radius R (the largest exact distance among them) that the true k-th
//! distance cannot exceed; every point within R (slightly widened against rounding differences between kiddo's
//! metric and ours) is then ranked exactly by (distance, index). Small reference sets are scanned directly.

use std::num::NonZero;

use kiddo::{ImmutableKdTree, SquaredEuclidean};
use rayon::prelude::*;

use crate::{squared_distance, Point3};

/// Reference sets up to this size are scanned by brute force; larger ones get a kd-tree. Measured with
/// `cargo run --release -p nsdp-geom --example knn_crossover` (one thread, tree build included): the tree
/// wins from about 128 points at k = 7 (the decoder) and 192–256 at k = 16 (the encoder).
pub const BRUTE_FORCE_MAX_REFERENCE: usize = 128;
/// Query sets at least this large are split over rayon's pool (results do not depend on the split).
const PARALLEL_MIN_QUERIES: usize = 128;
/// Queries per rayon task.
const CHUNK_QUERIES: usize = 64;

/// For each query, the indices of its `k` nearest reference points, row-major `[queries.len() × k]`,
/// ascending squared distance, lowest index first on ties; identical for every path and thread count.
///
/// `k > reference.len()` is a programming error (callers clamp k): it trips a debug assertion; release builds
/// pad each row by repeating its farthest neighbour (an empty reference gives an empty result).
pub fn knn(reference: &[Point3], queries: &[Point3], k: usize) -> Vec<u32> {
    KnnIndex::new(reference).query(queries, k)
}

/// How a [`KnnIndex`] searches; every method returns the same indices.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum KnnMethod {
    /// Brute force up to [`BRUTE_FORCE_MAX_REFERENCE`] reference points, kd-tree above.
    Auto,
    BruteForce,
    KdTree,
}

/// [`knn`] with the search method forced (for tests and for measuring the crossover).
pub fn knn_with(reference: &[Point3], queries: &[Point3], k: usize, method: KnnMethod) -> Vec<u32> {
    KnnIndex::with_method(reference, method).query(queries, k)
}

/// A reference set prepared for repeated kNN queries (the kd-tree is built once), same rules as [`knn`].
pub struct KnnIndex<'a> {
    reference: &'a [Point3],
    /// None: brute force (small or non-finite reference sets).
    tree: Option<ImmutableKdTree<f32, 3>>,
}

impl<'a> KnnIndex<'a> {
    /// Index `reference`, choosing brute force or a kd-tree by its size.
    pub fn new(reference: &'a [Point3]) -> Self {
        KnnIndex::with_method(reference, KnnMethod::Auto)
    }

    /// Index `reference` with the search method forced.
    pub fn with_method(reference: &'a [Point3], method: KnnMethod) -> Self {
        let use_tree = match method {
            KnnMethod::Auto => reference.len() > BRUTE_FORCE_MAX_REFERENCE,
            KnnMethod::BruteForce => false,
            KnnMethod::KdTree => !reference.is_empty(),
        };
        // kiddo needs finite coordinates; a non-finite reference set is scanned instead.
        let finite = reference.iter().all(|p| p.iter().all(|c| c.is_finite()));
        let tree = if use_tree && finite { ImmutableKdTree::<f32, 3>::new_from_slice(reference).ok() } else { None };
        KnnIndex { reference, tree }
    }

    /// Number of reference points.
    pub fn len(&self) -> usize {
        self.reference.len()
    }

    /// Whether the reference set is empty.
    pub fn is_empty(&self) -> bool {
        self.reference.is_empty()
    }

    /// [`knn`] against this index: `[queries.len() × k]`, split over rayon's pool for large query sets.
    pub fn query(&self, queries: &[Point3], k: usize) -> Vec<u32> {
        if self.reference.is_empty() && k > 0 {
            debug_assert!(false, "knn: k = {k} > 0 reference points");
            return Vec::new();
        }
        let mut out = vec![0u32; queries.len() * k];
        if queries.len() >= PARALLEL_MIN_QUERIES && k > 0 {
            out.par_chunks_mut(CHUNK_QUERIES * k)
                .enumerate()
                .for_each(|(c, rows)| self.query_into(&queries[c * CHUNK_QUERIES..], k, rows));
        } else {
            self.query_into(queries, k, &mut out);
        }
        out
    }

    /// Single-threaded form for callers that split work themselves: fills `out` (`rows × k`, rows ≤
    /// `queries.len()`) for the first `out.len() / k` queries, with no allocation on the brute-force path.
    pub fn query_into(&self, queries: &[Point3], k: usize, out: &mut [u32]) {
        debug_assert!(k <= self.reference.len(), "knn: k = {k} > {} reference points", self.reference.len());
        if k == 0 || self.reference.is_empty() {
            return;
        }
        let mut best = TopK::new(k.min(self.reference.len()));
        for (row, q) in out.chunks_exact_mut(k).zip(queries) {
            best.clear();
            match &self.tree {
                Some(tree) if q.iter().all(|c| c.is_finite()) => tree_query(tree, self.reference, *q, &mut best),
                _ => brute_force(self.reference, *q, &mut best),
            }
            best.write(row);
        }
    }
}

/// Scan every reference point: distances for a block go to a stack buffer (a vectorisable loop), then only
/// those that beat the current k-th best are offered.
fn brute_force(reference: &[Point3], q: Point3, best: &mut TopK) {
    const BLOCK: usize = 64;
    let mut d = [0.0f32; BLOCK];
    for (b, block) in reference.chunks(BLOCK).enumerate() {
        for (slot, p) in d.iter_mut().zip(block) {
            *slot = squared_distance(q, *p);
        }
        let mut worst = best.worst();
        for (j, &dj) in d[..block.len()].iter().enumerate() {
            // Indices arrive in increasing order, so an equal distance never displaces the current k-th.
            // `dj < worst`, or NaN (offered, and ranked as +inf there), or any distance while fewer than k are
            // held: an overflowed +inf (a point ~1e19 away) must still fill the row.
            if dj < worst || dj.is_nan() || !best.is_full() {
                best.offer(dj, (b * BLOCK + j) as u32);
                worst = best.worst();
            }
        }
    }
}

fn tree_query(tree: &ImmutableKdTree<f32, 3>, reference: &[Point3], q: Point3, best: &mut TopK) {
    // Our distance and kiddo's can differ by a few ulps (summation order): allow ~2⁻²⁰ relative either way.
    const SLACK: f32 = 1.0 / (1u32 << 20) as f32;
    // Fast path: kiddo's k + 1 nearest, ranked exactly. Every other point is at least kiddo's (k+1)-th distance
    // R away (by kiddo's metric, so ≥ R(1 − slack) by ours); if our k-th best is below that, no other point can
    // enter or tie the top k, and the answer is exact.
    if best.k < reference.len() {
        let found =
            tree.query(&q).nearest_n::<SquaredEuclidean<f32>>(NonZero::new(best.k + 1).expect("k + 1 > 0")).execute();
        let far = found.iter().map(|r| r.distance).fold(0.0f32, f32::max);
        for r in &found {
            best.offer(squared_distance(q, reference[r.item as usize]), r.item);
        }
        if found.len() == best.k + 1 && best.worst() < far - far * SLACK {
            return;
        }
        best.clear();
    }
    // Near-tie (or k = all points): every point within the exact k-th radius, ranked by (distance, index).
    let k = NonZero::new(best.k).expect("k > 0");
    let radius = tree
        .query(&q)
        .nearest_n::<SquaredEuclidean<f32>>(k)
        .execute()
        .iter()
        .map(|r| squared_distance(q, reference[r.item as usize]))
        .fold(0.0f32, f32::max);
    let widened = radius + radius * SLACK;
    tree.query(&q)
        .within::<SquaredEuclidean<f32>>(widened)
        .unsorted()
        .visit(|r| best.offer(squared_distance(q, reference[r.item as usize]), r.item));
}

/// The k best (distance, index) pairs seen so far, kept sorted; ties resolved by index, so the result does
/// not depend on the order candidates are offered in.
struct TopK {
    k: usize,
    items: Vec<(f32, u32)>,
}

impl TopK {
    fn new(k: usize) -> Self {
        TopK { k, items: Vec::with_capacity(k + 1) }
    }

    /// Whether k candidates are held.
    #[inline]
    fn is_full(&self) -> bool {
        self.items.len() == self.k
    }

    /// The k-th best distance so far, +inf until k candidates are held.
    #[inline]
    fn worst(&self) -> f32 {
        if self.items.len() == self.k {
            self.items[self.k - 1].0
        } else {
            f32::INFINITY
        }
    }

    fn clear(&mut self) {
        self.items.clear();
    }

    #[inline]
    fn offer(&mut self, d: f32, index: u32) {
        // NaN (only from non-finite input) ranks as +inf, so the order stays total and deterministic.
        let d = if d.is_nan() { f32::INFINITY } else { d };
        let less = |a: (f32, u32), b: (f32, u32)| a.0 < b.0 || (a.0 == b.0 && a.1 < b.1);
        if self.items.len() == self.k && !less((d, index), self.items[self.k - 1]) {
            return;
        }
        let mut pos = self.items.len();
        while pos > 0 && less((d, index), self.items[pos - 1]) {
            pos -= 1;
        }
        if self.items.len() == self.k {
            self.items.pop();
        }
        self.items.insert(pos, (d, index));
    }

    /// Write the indices; a row longer than k (k > reference size) repeats the farthest.
    fn write(&self, row: &mut [u32]) {
        for (i, slot) in row.iter_mut().enumerate() {
            *slot = self.items[i.min(self.items.len() - 1)].1;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::Rng;

    #[test]
    fn points_whose_distances_overflow_are_still_neighbours() {
        // Squared distances of 1e20 overflow f32 to +inf: every row is still filled, nearest first.
        let reference = [[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [3.0e19, 0.0, 0.0]];
        let queries = [[0.0, 1.0e20, 0.0], [0.5, 0.0, 0.0]];
        for method in [KnnMethod::BruteForce, KnnMethod::KdTree] {
            assert_eq!(knn_with(&reference, &queries, 2, method), vec![0, 1, 0, 1], "{method:?}");
        }
    }

    /// Sort every index by (distance, index): the definition itself.
    fn knn_reference(reference: &[Point3], queries: &[Point3], k: usize) -> Vec<u32> {
        let mut out = Vec::new();
        for q in queries {
            let mut all: Vec<(f32, u32)> =
                reference.iter().enumerate().map(|(j, p)| (squared_distance(*q, *p), j as u32)).collect();
            all.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.cmp(&b.1)));
            out.extend(all[..k].iter().map(|x| x.1));
        }
        out
    }

    fn random_points(n: usize, seed: u64) -> Vec<Point3> {
        let mut r = Rng::new(seed);
        (0..n).map(|_| [r.next_f32() - 0.5, r.next_f32() - 0.5, r.next_f32() - 0.5]).collect()
    }

    /// A grid in shuffled order, so equal distances are everywhere and index order is not spatial order.
    fn shuffled_grid(n: usize, seed: u64) -> Vec<Point3> {
        let mut v = Vec::new();
        for i in 0..n {
            for j in 0..n {
                for k in 0..n {
                    v.push([i as f32 * 0.1, j as f32 * 0.1, k as f32 * 0.1]);
                }
            }
        }
        let mut r = Rng::new(seed);
        for i in (1..v.len()).rev() {
            v.swap(i, (r.next_u64() % (i as u64 + 1)) as usize);
        }
        v
    }

    #[test]
    fn knn_matches_brute_force_on_random_points() {
        for (n, m, k, seed) in
            [(100, 50, 16, 1), (5000, 700, 16, 2), (1000, 1000, 7, 3), (300, 20, 300, 4), (257, 9, 1, 5)]
        {
            let r = random_points(n, seed);
            let q = random_points(m, seed + 100);
            assert_eq!(knn(&r, &q, k), knn_reference(&r, &q, k), "n={n} m={m} k={k}");
        }
    }

    #[test]
    fn knn_breaks_ties_by_lowest_index_on_grids() {
        let g = shuffled_grid(12, 7); // 1728 points: kd-tree path
                                      // Queries on grid points, cell centres, face centres and edge midpoints: many equidistant neighbours.
        let mut q: Vec<Point3> = g.iter().step_by(3).copied().collect();
        q.extend(g.iter().step_by(5).map(|p| [p[0] + 0.05, p[1] + 0.05, p[2] + 0.05]));
        q.extend(g.iter().step_by(7).map(|p| [p[0] + 0.05, p[1], p[2] + 0.05]));
        q.extend(g.iter().step_by(11).map(|p| [p[0] + 0.05, p[1], p[2]]));
        for k in [1, 6, 7, 10, 16, 27] {
            assert_eq!(knn(&g, &q, k), knn_reference(&g, &q, k), "k={k}");
        }
        let small = shuffled_grid(5, 8); // 125 points: brute-force path
        assert_eq!(knn(&small, &q, 16), knn_reference(&small, &q, 16));
        // And the kd-tree forced on tiny sets (a single leaf) and on a grid smaller than a bucket.
        assert_eq!(knn_with(&small, &q, 16, KnnMethod::KdTree), knn_reference(&small, &q, 16));
        let tiny = shuffled_grid(3, 9);
        assert_eq!(knn_with(&tiny, &q, 27, KnnMethod::KdTree), knn_reference(&tiny, &q, 27));
    }

    #[test]
    fn knn_handles_duplicate_points() {
        let mut r = vec![[0.25f32, 0.25, 0.25]; 400];
        r.extend(random_points(400, 9));
        let q = random_points(50, 10);
        let mut q2 = q.clone();
        q2.push([0.25, 0.25, 0.25]);
        assert_eq!(knn(&r, &q2, 16), knn_reference(&r, &q2, 16));
        // Every point identical: the whole set ties, the answer is 0..k.
        let same = vec![[0.5f32, -0.5, 0.5]; 1000];
        let got = knn_with(&same, &q2, 16, KnnMethod::KdTree);
        assert!(got.chunks(16).all(|row| row == (0..16).collect::<Vec<u32>>().as_slice()));
    }

    #[test]
    fn knn_is_identical_across_thread_counts() {
        let r = shuffled_grid(10, 11);
        let q = random_points(3000, 12);
        let one = rayon::ThreadPoolBuilder::new().num_threads(1).build().unwrap().install(|| knn(&r, &q, 16));
        let two = rayon::ThreadPoolBuilder::new().num_threads(2).build().unwrap().install(|| knn(&r, &q, 16));
        assert_eq!(one, two);
        assert_eq!(one, knn_reference(&r, &q, 16));
    }

    #[test]
    fn knn_index_is_reusable_and_query_into_matches() {
        let r = random_points(2000, 15);
        let q = random_points(300, 16);
        let index = KnnIndex::new(&r);
        let want = knn_reference(&r, &q, 16);
        assert_eq!(index.query(&q, 16), want);
        let mut out = vec![0u32; 100 * 16];
        index.query_into(&q[200..], 16, &mut out);
        assert_eq!(out, &want[200 * 16..]);
        let small = KnnIndex::new(&r[..50]);
        assert_eq!(small.query(&q, 7), knn_reference(&r[..50], &q, 7));
        assert_eq!(index.len(), 2000);
    }

    #[test]
    fn knn_includes_the_query_itself_first() {
        let r = random_points(600, 13);
        let got = knn(&r, &r, 4);
        for (i, row) in got.chunks(4).enumerate() {
            assert_eq!(row[0] as usize, i);
        }
    }

    #[test]
    fn knn_survives_non_finite_input_without_panicking() {
        let mut r = random_points(400, 14);
        r[3] = [f32::NAN, 0.0, 0.0];
        let q = vec![[0.0, 0.0, 0.0], [f32::INFINITY, 0.0, 0.0]];
        assert_eq!(knn(&r, &q, 5).len(), 10);
        assert!(knn(&[], &q, 0).is_empty());
    }
}

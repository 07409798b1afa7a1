//! Reusable buffers and the parallel row-chunk driver shared by every layer.

use ndarray::{Array2, ArrayViewMut2, Axis};
use ndarray::parallel::prelude::*;

/// A growable float buffer handed out as a `[rows, cols]` matrix; reused across chunks, so the hot loops
/// allocate only when a chunk is larger than any before it.
#[derive(Default)]
pub struct Buf(Vec<f32>);

impl Buf {
    /// A `[rows, cols]` view over the buffer (contents unspecified).
    pub fn matrix(&mut self, rows: usize, cols: usize) -> ArrayViewMut2<'_, f32> {
        if self.0.len() < rows * cols {
            self.0.resize(rows * cols, 0.0);
        }
        ArrayViewMut2::from_shape((rows, cols), &mut self.0[..rows * cols]).expect("buffer sized")
    }
}

/// Rows of work per chunk: large enough for efficient matrix products, small enough to stay in cache.
pub const ROWS_PER_CHUNK: usize = 512;

/// Fills `out` chunk by chunk in parallel. `f(scratch, first_row, chunk)` writes rows
/// `first_row .. first_row + chunk.nrows()`. Chunk boundaries depend only on `rows_per_item`, never on the
/// thread count, so results are identical for any number of threads.
pub fn par_row_chunks<S, I, F>(out: &mut Array2<f32>, rows_per_item: usize, init: I, f: F)
where
    S: Send,
    I: Fn() -> S + Sync + Send,
    F: Fn(&mut S, usize, ArrayViewMut2<f32>) + Sync + Send,
{
    let items = (ROWS_PER_CHUNK / rows_per_item.max(1)).max(1);
    out.axis_chunks_iter_mut(Axis(0), items)
        .into_par_iter()
        .enumerate()
        .for_each_init(init, |s, (c, chunk)| f(s, c * items, chunk));
}

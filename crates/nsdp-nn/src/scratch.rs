//! Reusable buffers and the parallel row-chunk driver shared by every layer.

use ndarray::parallel::prelude::*;
use ndarray::{Array2, ArrayViewMut2, Axis};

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
pub const ROWS_PER_CHUNK: usize = 256;

/// Fills `out` chunk by chunk in parallel. `f(first_row, chunk)` writes rows `first_row .. first_row +
/// chunk.nrows()`. Chunk boundaries depend only on `rows_per_item`, never on the thread count, so results are
/// identical for any number of threads. Each item of work produces `rows_per_item` rows of matrix products.
pub fn par_row_chunks<F>(out: &mut Array2<f32>, rows_per_item: usize, f: F)
where
    F: Fn(usize, ArrayViewMut2<f32>) + Sync + Send,
{
    let items = (ROWS_PER_CHUNK / rows_per_item.max(1)).max(1);
    out.axis_chunks_iter_mut(Axis(0), items).into_par_iter().enumerate().for_each(|(c, chunk)| f(c * items, chunk));
}

/// Per-thread scratch of type `T`, kept for the life of the thread so that buffers are allocated (and
/// page-faulted) once, not per chunk. `f` must not re-enter `with_scratch` for the same `T`.
pub fn with_scratch<T: Default + 'static, R>(f: impl FnOnce(&mut T) -> R) -> R {
    use std::any::{Any, TypeId};
    use std::cell::RefCell;
    use std::collections::HashMap;
    thread_local! {
        static SCRATCH: RefCell<HashMap<TypeId, Box<dyn Any>>> = RefCell::new(HashMap::new());
    }
    // Take the value out while `f` runs, so nested use of another type's scratch is fine.
    let mut value: Box<T> = SCRATCH.with_borrow_mut(|m| {
        m.remove(&TypeId::of::<T>()).map(|b| b.downcast::<T>().expect("keyed by type")).unwrap_or_default()
    });
    let result = f(&mut value);
    SCRATCH.with_borrow_mut(|m| m.insert(TypeId::of::<T>(), value));
    result
}

//! Linear layers, eval-mode BatchNorm as a per-channel affine map, and `Sequential(Linear, ReLU, Linear)`.

use ndarray::{Array1, Array2, ArrayView2, ArrayViewMut2, Axis};

use crate::gemm::PackedLinear;
use crate::scratch::par_row_chunks;
use crate::store::{LoadError, Params};

/// `y = x Wᵀ + b` over rows of `x`; weights `[out, in]` as in PyTorch (Conv1d `[out, in, 1]` too).
/// A layer without bias has a zero one (adding 0.0 changes no value).
#[derive(Debug, Clone)]
pub struct Linear {
    packed: PackedLinear,
}

impl Linear {
    /// Loads `weight` (and `bias` when `bias`) of the module `p`.
    pub fn load(p: &Params, in_dim: usize, out_dim: usize, bias: bool) -> Result<Self, LoadError> {
        let w =
            Array2::from_shape_vec((out_dim, in_dim), p.tensor("weight", &[out_dim, in_dim])?).expect("shape checked");
        let b = if bias { p.tensor("bias", &[out_dim])? } else { vec![0.0; out_dim] };
        Ok(Linear { packed: PackedLinear::new(w, b) })
    }

    /// Stacks linears with the same input into one whose output is their outputs side by side.
    pub fn concat(parts: &[&Linear]) -> Linear {
        let views: Vec<_> = parts.iter().map(|l| l.packed.weights().view()).collect();
        let w = ndarray::concatenate(Axis(0), &views).expect("same input width");
        let b = parts.iter().flat_map(|l| l.packed.bias().iter().copied()).collect();
        Linear { packed: PackedLinear::new(w, b) }
    }

    /// Input width.
    pub fn in_dim(&self) -> usize {
        self.packed.weights().ncols()
    }

    /// Output width.
    pub fn out_dim(&self) -> usize {
        self.packed.weights().nrows()
    }

    /// Folds a following affine map: `a(x Wᵀ + b)` becomes one linear.
    pub fn then_affine(self, a: &Affine) -> Linear {
        let mut w = self.packed.weights().clone();
        for (mut row, &s) in w.rows_mut().into_iter().zip(a.scale.iter()) {
            row *= s;
        }
        let b =
            self.packed.bias().iter().zip(a.scale.iter().zip(a.shift.iter())).map(|(b, (s, t))| b * s + t).collect();
        Linear { packed: PackedLinear::new(w, b) }
    }

    /// `out = x Wᵀ + b`.
    pub fn forward_into(&self, x: ArrayView2<f32>, out: ArrayViewMut2<f32>) {
        self.packed.apply(x, out, false);
    }

    /// `out = relu(x Wᵀ + b)`, fused.
    pub fn forward_relu_into(&self, x: ArrayView2<f32>, out: ArrayViewMut2<f32>) {
        self.packed.apply(x, out, true);
    }

    /// `x Wᵀ + b`, freshly allocated, rows split over threads (per-encoding projections of whole clouds).
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let mut out = Array2::zeros((x.nrows(), self.out_dim()));
        par_row_chunks(&mut out, 1, |first, chunk| {
            let rows = chunk.nrows();
            self.forward_into(x.slice(ndarray::s![first..first + rows, ..]), chunk);
        });
        out
    }

    /// `W v + b` for a single vector.
    pub fn forward_vec(&self, v: &[f32]) -> Vec<f32> {
        let x = ArrayView2::from_shape((1, v.len()), v).expect("vector");
        self.forward(x).into_raw_vec_and_offset().0
    }
}

/// Eval-mode BatchNorm, `y = (x - mean) / sqrt(var + 1e-5) * weight + bias`, kept as `y = x * scale + shift`.
#[derive(Debug, Clone)]
pub struct Affine {
    scale: Array1<f32>,
    shift: Array1<f32>,
}

impl Affine {
    /// Loads a `BatchNorm1d(dim)` and folds its statistics (PyTorch's CPU inference path does the same).
    pub fn load_batchnorm(p: &Params, dim: usize) -> Result<Self, LoadError> {
        let weight = p.tensor("weight", &[dim])?;
        let bias = p.tensor("bias", &[dim])?;
        let mean = p.tensor("running_mean", &[dim])?;
        let var = p.tensor("running_var", &[dim])?;
        let scale: Array1<f32> = (0..dim).map(|c| weight[c] / (var[c] + 1e-5).sqrt()).collect();
        let shift: Array1<f32> = (0..dim).map(|c| bias[c] - mean[c] * scale[c]).collect();
        Ok(Affine { scale, shift })
    }

    /// Applies the map to every row.
    pub fn apply_inplace(&self, mut x: ArrayViewMut2<f32>) {
        for mut row in x.rows_mut() {
            for ((v, &s), &t) in row.iter_mut().zip(self.scale.iter()).zip(self.shift.iter()) {
                *v = *v * s + t;
            }
        }
    }
}

/// `Sequential(Linear, ReLU, Linear)`: `mlp2(x) = L2(relu(L1(x)))` (modules `.0` and `.2`).
#[derive(Debug, Clone)]
pub struct Mlp2 {
    /// First linear (`.0`).
    pub l1: Linear,
    /// Second linear (`.2`).
    pub l2: Linear,
}

impl Mlp2 {
    /// Loads `p.0` (`in → mid`) and `p.2` (`mid → out`), both with biases.
    pub fn load(p: &Params, in_dim: usize, mid: usize, out_dim: usize) -> Result<Self, LoadError> {
        Ok(Mlp2 { l1: Linear::load(&p.pp(0), in_dim, mid, true)?, l2: Linear::load(&p.pp(2), mid, out_dim, true)? })
    }

    /// `out = L2(relu(L1(x)))`, with `hidden` as scratch of `[rows, mid]`.
    pub fn forward_into(&self, x: ArrayView2<f32>, mut hidden: ArrayViewMut2<f32>, out: ArrayViewMut2<f32>) {
        self.l1.forward_relu_into(x, hidden.view_mut());
        self.l2.forward_into(hidden.view(), out);
    }

    /// `L2(relu(L1(x)))`, freshly allocated.
    pub fn forward(&self, x: ArrayView2<f32>) -> Array2<f32> {
        let mut hidden = Array2::zeros((x.nrows(), self.l1.out_dim()));
        let mut out = Array2::zeros((x.nrows(), self.l2.out_dim()));
        self.forward_into(x, hidden.view_mut(), out.view_mut());
        out
    }
}

//! The tensors, matrix strides and the one GEMM every layer shares, and TensorFlow's padding rule.

/// TensorFlow's `padding='same'` for one spatial axis of a convolution with kernel `k` and
/// stride `s` on `in_len` samples: the output has `ceil(in_len / s)` samples and the padding
/// needed, `max((out − 1) s + k − in_len, 0)`, is split with the odd pixel at the end.
/// Returns `(out_len, pad_before)`.
pub fn tf_same_padding(in_len: usize, k: usize, s: usize) -> (usize, usize) {
    let out_len = in_len.div_ceil(s);
    let pad_total = ((out_len - 1) * s + k).saturating_sub(in_len);
    (out_len, pad_total / 2)
}

/// A planar tensor `[c][h][w]`.
#[derive(Debug, Clone, Default)]
pub(crate) struct Tensor {
    pub(crate) c: usize,
    pub(crate) h: usize,
    pub(crate) w: usize,
    pub(crate) data: Vec<f32>,
}

/// How a matrix lies in its slice: element (i, j) is `data[i·row + j·col]`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Strides {
    pub(crate) row: usize,
    pub(crate) col: usize,
}

impl Strides {
    /// Row-major with `n` floats from one row to the next.
    pub(crate) fn rows_of(n: usize) -> Self {
        Self { row: n, col: 1 }
    }

    /// Column-major with `n` floats from one column to the next.
    pub(crate) fn cols_of(n: usize) -> Self {
        Self { row: 1, col: n }
    }

    /// Floats an `r × c` matrix spans (r, c ≥ 1).
    fn reach(self, r: usize, c: usize) -> usize {
        (r - 1) * self.row + (c - 1) * self.col + 1
    }
}

/// `C[m×n] = A[m×k] · B[k×n]`, each matrix a slice with its strides; one thread (`gemm`
/// crate, runtime-dispatched to AVX-512/AVX2/SSE kernels, fastest when A and C are contiguous
/// down their columns). Panics if a matrix reaches past its slice.
pub(crate) fn sgemm(
    (m, n, k): (usize, usize, usize),
    (c, cs): (&mut [f32], Strides),
    (a, as_): (&[f32], Strides),
    (b, bs): (&[f32], Strides),
) {
    if m == 0 || n == 0 {
        return;
    }
    assert!(k > 0, "empty inner dimension");
    assert!(cs.reach(m, n) <= c.len() && as_.reach(m, k) <= a.len() && bs.reach(k, n) <= b.len());
    // SAFETY: the assertion above keeps every index the kernel touches inside the slices.
    // gemm takes each stride pair as (column, row).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.as_mut_ptr(),
            cs.col as isize,
            cs.row as isize,
            false,
            a.as_ptr(),
            as_.col as isize,
            as_.row as isize,
            b.as_ptr(),
            bs.col as isize,
            bs.row as isize,
            0.0,
            1.0,
            false,
            false,
            false,
            gemm::Parallelism::None,
        );
    }
}

/// How a tensor's values lie in its data: a layer's output, or a Winograd layer's input.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Layout {
    /// `[c][y][x]`, as [`Tensor`] says.
    Planar,
    /// `[y][x][c]`, what [`WinogradConv::run`] reads (and `WinogradConvT::run` can).
    ChannelsLast,
}

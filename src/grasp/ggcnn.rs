//! GG-CNN (Morrison, Corke, Leitner, RSS 2018) run exactly as TensorFlow runs the published
//! Keras model: 3 strided convolutions, 3 transposed convolutions, 4 linear 2×2 heads, every
//! layer with TensorFlow's `padding='same'`.
//!
//! Implementation: planar (channel, row, column) f32 tensors, single-threaded SGEMMs. A
//! convolution is an im2col copy (from the polyphase planes of its padded input, so every row
//! segment is one contiguous copy) and one GEMM; each transposed convolution is split into its
//! stride² sub-pixel phases, each an ordinary stride-1 correlation with a sub-kernel over the
//! same input windows, so all phases run as one GEMM with the phases stacked as rows (no
//! multiply by inserted zeros, one im2col per layer). The layers whose phases or polyphase
//! planes have 3×3 taps run as Winograd F(4×4, 3×3) correlations instead: conv1 and conv2
//! (`winograd_conv.rs`) and the last two transposed convolutions (`winograd.rs`; the last is
//! 0.83 of the network's 1.05 GFLOP), which hand their output over band by band,
//! channels-last: convt2's bands make convt3's channels-last input, and the 2×2 heads
//! (`heads.rs`) take each of convt3's bands while it is in cache.
//!
//! Weights come from a safetensors file in the layout of the Keras HDF5 file (names
//! `<layer>/<layer>/kernel` and `.../bias`, kernels H,W,in,out for convolutions and H,W,out,in
//! for transposed convolutions); `docs/ggcnn.md` describes it and `tools/ggcnn_to_safetensors.py`
//! writes it from the published Keras or PyTorch files.

use super::heads::{Heads, HeadsScratch};
use super::postprocess::{postprocess, PostprocessConfig};
use super::preprocess::{
    background_depth_m, preprocess, preprocess_window, PreprocessConfig, Preprocessed, ViewWindow,
};
use super::winograd::{WinogradConvT, WinogradScratch};
use super::winograd_conv::{Layout, WinogradConv, WinogradConvScratch};
use super::{validate_frame, Focus, GraspError, GraspMaps, GraspSynthesizer};
use hal::{DepthImage, Intrinsics};
use nalgebra::Point2;
use safetensors::{Dtype, SafeTensors};
use std::path::Path;

/// The network's input and output side length.
pub const INPUT_SIZE: usize = 300;

/// TensorFlow's `padding='same'` for one spatial axis of a convolution with kernel `k` and
/// stride `s` on `in_len` samples: the output has `ceil(in_len / s)` samples and the padding
/// needed, `max((out − 1) s + k − in_len, 0)`, is split with the odd pixel at the end.
/// Returns `(out_len, pad_before)`.
pub fn tf_same_padding(in_len: usize, k: usize, s: usize) -> (usize, usize) {
    let out_len = in_len.div_ceil(s);
    let pad_total = ((out_len - 1) * s + k).saturating_sub(in_len);
    (out_len, pad_total / 2)
}

/// One convolution layer; weights rearranged to `[out][in][kh][kw]`, a row-major GEMM LHS.
#[derive(Debug, Clone)]
struct Conv {
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    w: Vec<f32>,
    b: Vec<f32>,
}

/// One transposed-convolution layer. Output pixel o with `(o + pad) mod s = r` (its sub-pixel
/// phase r) receives only the kernel taps `r, r + s, r + 2s, …`; the weights are stored as one
/// stacked GEMM LHS `[(ry, rx, out)][(in, a, b)]` whose row block (ry, rx) holds tap
/// (ry + a s, rx + b s), zero where that lies outside the kernel.
#[derive(Debug, Clone)]
struct ConvT {
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    /// Taps per phase and axis, `ceil(k / s)`.
    j: usize,
    w: Vec<f32>,
    b: Vec<f32>,
}

/// A planar tensor `[c][h][w]`.
#[derive(Debug, Clone, Default)]
pub(super) struct Tensor {
    pub(super) c: usize,
    pub(super) h: usize,
    pub(super) w: usize,
    pub(super) data: Vec<f32>,
}

/// The four raw head outputs, 300×300 each, row-major, before any post-processing.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct RawOutputs {
    pub pos: Vec<f32>,
    pub cos: Vec<f32>,
    pub sin: Vec<f32>,
    pub width: Vec<f32>,
}

/// GG-CNN with loaded weights and reusable scratch buffers.
#[derive(Debug, Clone)]
pub struct GgCnn {
    conv1: WinogradConv,
    conv2: WinogradConv,
    conv3: Conv,
    convt1: ConvT,
    convt2: WinogradConvT,
    convt3: WinogradConvT,
    heads: Heads,
    /// Polyphase planes of a strided convolution's padded input.
    phases: Vec<f32>,
    cols: Vec<f32>,
    stacked: Vec<f32>,
    acts: [Tensor; 6],
    /// One per Winograd layer (convt2, convt3; conv1, conv2), so that each keeps its zero
    /// padding between frames.
    winograd: [WinogradScratch; 2],
    winograd_conv: [WinogradConvScratch; 2],
    heads_scratch: HeadsScratch,
}

/// The 10 layers: (name, kind, filters, kernel, stride) from the published architecture.
const CONV_LAYERS: [(&str, usize, usize, usize, usize); 3] = [
    ("conv2d_1", 1, 32, 9, 3),
    ("conv2d_2", 32, 16, 5, 2),
    ("conv2d_3", 16, 8, 3, 2),
];
const CONVT_LAYERS: [(&str, usize, usize, usize, usize); 3] = [
    ("conv2d_transpose_1", 8, 8, 3, 2),
    ("conv2d_transpose_2", 8, 16, 5, 2),
    ("conv2d_transpose_3", 16, 32, 9, 3),
];
const HEADS: [&str; 4] = ["pos_out", "cos_out", "sin_out", "width_out"];
const HEAD_CIN: usize = 32;
const HEAD_K: usize = 2;

/// Reads tensor `name` as f32, checking dtype and shape.
fn read_tensor(st: &SafeTensors, name: &str, shape: &[usize]) -> Result<Vec<f32>, GraspError> {
    let view = st.tensor(name).map_err(|_| GraspError::MissingTensor {
        name: name.to_string(),
    })?;
    if view.dtype() != Dtype::F32 || view.shape() != shape {
        return Err(GraspError::WrongShape {
            name: name.to_string(),
            expected: shape.to_vec(),
            got: view.shape().to_vec(),
            dtype: format!("{:?}", view.dtype()),
        });
    }
    Ok(view
        .data()
        .chunks_exact(4)
        .map(|b| f32::from_le_bytes([b[0], b[1], b[2], b[3]]))
        .collect())
}

/// Keras Conv2D kernel `[kh][kw][in][out]` → GEMM LHS `[out][in][kh][kw]`.
fn conv_from_hwio(hwio: &[f32], cin: usize, cout: usize, k: usize) -> Vec<f32> {
    let mut w = vec![0.0; cout * cin * k * k];
    for kh in 0..k {
        for kw in 0..k {
            for ci in 0..cin {
                for co in 0..cout {
                    w[((co * cin + ci) * k + kh) * k + kw] =
                        hwio[((kh * k + kw) * cin + ci) * cout + co];
                }
            }
        }
    }
    w
}

/// Keras Conv2DTranspose kernel `[kh][kw][out][in]` → the phase-stacked GEMM LHS of
/// [`ConvT`]; returns `(j, w)`.
fn stack_phases(hwoi: &[f32], cin: usize, cout: usize, k: usize, s: usize) -> (usize, Vec<f32>) {
    let j = k.div_ceil(s);
    let kdim = cin * j * j;
    let mut w = vec![0.0; s * s * cout * kdim];
    for ry in 0..s {
        for rx in 0..s {
            for co in 0..cout {
                for ci in 0..cin {
                    for a in 0..j {
                        for b in 0..j {
                            let (kh, kw) = (ry + a * s, rx + b * s);
                            if kh < k && kw < k {
                                w[((ry * s + rx) * cout + co) * kdim + (ci * j + a) * j + b] =
                                    hwoi[((kh * k + kw) * cout + co) * cin + ci];
                            }
                        }
                    }
                }
            }
        }
    }
    (j, w)
}

/// How a matrix lies in its slice: element (i, j) is `data[i·row + j·col]`.
#[derive(Debug, Clone, Copy)]
pub(super) struct Strides {
    pub(super) row: usize,
    pub(super) col: usize,
}

impl Strides {
    /// Row-major with `n` floats from one row to the next.
    pub(super) fn rows_of(n: usize) -> Self {
        Self { row: n, col: 1 }
    }

    /// Column-major with `n` floats from one column to the next.
    pub(super) fn cols_of(n: usize) -> Self {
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
pub(super) fn sgemm(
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

/// Largest im2col block in floats (512 KiB): written once and read at once by the GEMM's
/// packing, it should not leave the L2 cache.
const COLS_TILE_FLOATS: usize = 1 << 17;

/// One im2col row segment: `dst[o] = src[o + off]` where that index is inside `src`, else 0
/// (the zero padding).
fn gather_row(dst: &mut [f32], src: &[f32], off: isize) {
    let (n, w) = (dst.len() as isize, src.len() as isize);
    // Valid o: 0 ≤ o + off ≤ w − 1.
    let lo = (-off).clamp(0, n) as usize;
    let hi = (w - off).clamp(lo as isize, n) as usize;
    dst[..lo].fill(0.0);
    dst[hi..].fill(0.0);
    let start = (lo as isize + off) as usize;
    dst[lo..hi].copy_from_slice(&src[start..start + (hi - lo)]);
}

/// Convolution with TensorFlow 'same' padding: im2col of the padded input windows into
/// `cols[(in, kh, kw)][(oy, ox)]`, then `out = W · cols`, plus bias and optional ReLU.
///
/// The zero-padded input is first split into its s² polyphase planes
/// `phases[in][py][px][t][u] = x_pad[t s + py][u s + px]`, so that every im2col row segment is
/// one contiguous copy: tap (kh, kw) of output row oy reads phase (kh mod s, kw mod s), row
/// `oy + kh / s`, from column `kw / s`.
fn conv2d_same(
    x: &Tensor,
    conv: &Conv,
    relu: bool,
    phases: &mut Vec<f32>,
    cols: &mut Vec<f32>,
    out: &mut Tensor,
) {
    let (ho, pad_y) = tf_same_padding(x.h, conv.k, conv.s);
    let (wo, pad_x) = tf_same_padding(x.w, conv.k, conv.s);
    let (k, s) = (conv.k, conv.s);
    let kdim = conv.cin * k * k;
    let (ph, pw) = (ho + (k - 1) / s, wo + (k - 1) / s);
    phases.clear();
    phases.resize(conv.cin * s * s * ph * pw, 0.0);
    for ci in 0..conv.cin {
        let plane = &x.data[ci * x.h * x.w..][..x.h * x.w];
        for py in 0..s {
            for px in 0..s {
                let dst = &mut phases[((ci * s + py) * s + px) * ph * pw..][..ph * pw];
                for (t, drow) in dst.chunks_exact_mut(pw).enumerate() {
                    let Some(iy) = (t * s + py).checked_sub(pad_y).filter(|&iy| iy < x.h) else {
                        continue;
                    };
                    let srow = &plane[iy * x.w..][..x.w];
                    for (u, d) in drow.iter_mut().enumerate() {
                        if let Some(v) = (u * s + px).checked_sub(pad_x).and_then(|ix| srow.get(ix))
                        {
                            *d = *v;
                        }
                    }
                }
            }
        }
    }
    // Tile over output rows so the im2col block stays in the L2 cache.
    let rows_per_tile = COLS_TILE_FLOATS / (kdim * wo).max(1);
    let rows_per_tile = rows_per_tile.clamp(1, ho);
    out.c = conv.cout;
    out.h = ho;
    out.w = wo;
    out.data.resize(conv.cout * ho * wo, 0.0);
    cols.resize(kdim * rows_per_tile * wo, 0.0);
    let mut oy0 = 0;
    while oy0 < ho {
        let oy1 = (oy0 + rows_per_tile).min(ho);
        let n = (oy1 - oy0) * wo;
        for ci in 0..conv.cin {
            for kh in 0..k {
                for kw in 0..k {
                    let phase = ((ci * s + kh % s) * s + kw % s) * ph * pw;
                    let row = &mut cols[((ci * k + kh) * k + kw) * n..][..n];
                    for (dst, oy) in row.chunks_exact_mut(wo).zip(oy0..oy1) {
                        let at = phase + (oy + kh / s) * pw + kw / s;
                        dst.copy_from_slice(&phases[at..at + wo]);
                    }
                }
            }
        }
        // Cᵀ[p][co] = Σ cols[kk][p] · W[co][kk]: the pixels as the GEMM's long, vectorised side.
        sgemm(
            (n, conv.cout, kdim),
            (&mut out.data[oy0 * wo..], Strides::cols_of(ho * wo)),
            (&cols[..kdim * n], Strides::cols_of(n)),
            (&conv.w, Strides::cols_of(kdim)),
        );
        oy0 = oy1;
    }
    bias_activation(out, &conv.b, relu);
}

/// Adds the per-channel bias and applies ReLU if asked.
fn bias_activation(t: &mut Tensor, bias: &[f32], relu: bool) {
    let plane = t.h * t.w;
    for (c, b) in bias.iter().enumerate() {
        for v in &mut t.data[c * plane..(c + 1) * plane] {
            let y = *v + b;
            *v = if relu { y.max(0.0) } else { y };
        }
    }
}

/// Transposed convolution with TensorFlow 'same' padding (the gradient of a 'same' convolution
/// from `in·s` samples to `in`): output `in·s`, and output o collects input i through kernel tap
/// `kk = o + pad − i s`, where `pad` is the forward convolution's leading padding. Writing
/// `o + pad = q s + r`, the taps are `r + a s` at input `q − a`: for every phase r a stride-1
/// correlation over the same input windows. So one im2col of the windows `x[q − a, q − b]`
/// and one GEMM with all s² phases stacked as rows give every output, which is then scattered
/// to `o = q s + r − pad` (bias, ReLU).
fn conv2d_transpose_same(
    x: &Tensor,
    layer: &ConvT,
    cols: &mut Vec<f32>,
    stacked: &mut Vec<f32>,
    out: &mut Tensor,
) {
    let (s, k, j) = (layer.s, layer.k, layer.j);
    let (ho, wo) = (x.h * s, x.w * s);
    let (_, pad_y) = tf_same_padding(ho, k, s);
    let (_, pad_x) = tf_same_padding(wo, k, s);
    out.c = layer.cout;
    out.h = ho;
    out.w = wo;
    out.data.resize(layer.cout * ho * wo, 0.0);
    // The q grid covering every output: q ∈ [0, (len − 1 + pad) / s].
    let (qh, qw) = ((ho - 1 + pad_y) / s + 1, (wo - 1 + pad_x) / s + 1);
    let kdim = layer.cin * j * j;
    let m = s * s * layer.cout;
    // Tile over q rows so the im2col block stays in the L2 cache.
    let rows_per_tile = (COLS_TILE_FLOATS / (kdim * qw)).clamp(1, qh);
    let mut ty0 = 0;
    while ty0 < qh {
        let ty1 = (ty0 + rows_per_tile).min(qh);
        let n = (ty1 - ty0) * qw;
        cols.resize(kdim * n, 0.0);
        for ci in 0..layer.cin {
            let plane = &x.data[ci * x.h * x.w..(ci + 1) * x.h * x.w];
            for a in 0..j {
                for b in 0..j {
                    let row = &mut cols[((ci * j + a) * j + b) * n..][..n];
                    for (yi, qy) in (ty0..ty1).enumerate() {
                        let dst = &mut row[yi * qw..][..qw];
                        let iy = qy as isize - a as isize;
                        if iy < 0 || iy >= x.h as isize {
                            dst.fill(0.0);
                            continue;
                        }
                        gather_row(dst, &plane[iy as usize * x.w..][..x.w], -(b as isize));
                    }
                }
            }
        }
        stacked.resize(m * n, 0.0);
        sgemm(
            (m, n, kdim),
            (stacked, Strides::rows_of(n)),
            (&layer.w, Strides::rows_of(kdim)),
            (&cols[..kdim * n], Strides::rows_of(n)),
        );
        for ry in 0..s {
            for rx in 0..s {
                // Valid q along x: 0 ≤ q s + rx − pad_x < wo.
                let qx0 = pad_x.saturating_sub(rx).div_ceil(s);
                let qx1 = ((wo - 1 + pad_x - rx) / s + 1).min(qw);
                let ox0 = qx0 * s + rx - pad_x;
                for co in 0..layer.cout {
                    let bias = layer.b[co];
                    let src = &stacked[((ry * s + rx) * layer.cout + co) * n..][..n];
                    let dst = &mut out.data[co * ho * wo..(co + 1) * ho * wo];
                    for (yi, qy) in (ty0..ty1).enumerate() {
                        let oy = (qy * s + ry) as isize - pad_y as isize;
                        if oy < 0 || oy >= ho as isize {
                            continue;
                        }
                        let drow = &mut dst[oy as usize * wo..][..wo];
                        let srow = &src[yi * qw + qx0..yi * qw + qx1];
                        for (d, v) in drow[ox0..].iter_mut().step_by(s).zip(srow) {
                            *d = (v + bias).max(0.0);
                        }
                    }
                }
            }
        }
        ty0 = ty1;
    }
}

/// The original GG-CNN weights shipped with the project (`models/ggcnn/`; Morrison, Corke,
/// Leitner 2018, the epoch-29 network the authors' lab ran on a Panda with a wrist RealSense;
/// Copyright (c) 2018 Douglas Morrison, ACRV, QUT, BSD-3-Clause: `models/ggcnn/LICENSE`).
/// Compiled in, so the CLI finds them wherever it runs.
pub const SHIPPED_WEIGHTS: &[u8] =
    include_bytes!("../../models/ggcnn/ggcnn_epoch_29_weights.safetensors");

/// The licence of [`SHIPPED_WEIGHTS`], reproduced with every binary that carries them.
pub const SHIPPED_WEIGHTS_LICENSE: &str = include_str!("../../models/ggcnn/LICENSE");

impl GgCnn {
    /// The network with the weights shipped in `models/ggcnn/` ([`SHIPPED_WEIGHTS`]).
    pub fn shipped() -> Result<Self, GraspError> {
        Self::from_safetensors(SHIPPED_WEIGHTS)
    }

    /// Loads the weights from a safetensors file (see the module doc for the layout).
    pub fn load(path: &Path) -> Result<Self, GraspError> {
        let bytes = std::fs::read(path).map_err(|e| GraspError::WeightsFile {
            path: path.display().to_string(),
            detail: e.to_string(),
        })?;
        Self::from_safetensors(&bytes).map_err(|e| match e {
            GraspError::WeightsFile { detail, .. } => GraspError::WeightsFile {
                path: path.display().to_string(),
                detail,
            },
            other => other,
        })
    }

    /// Builds the network from the bytes of a safetensors file.
    pub fn from_safetensors(bytes: &[u8]) -> Result<Self, GraspError> {
        let st = SafeTensors::deserialize(bytes).map_err(|e| GraspError::WeightsFile {
            path: "<bytes>".into(),
            detail: format!("not a safetensors file: {e}"),
        })?;
        let kernel = |n: &str| format!("{n}/{n}/kernel");
        let bias = |n: &str| format!("{n}/{n}/bias");
        let conv = |(name, cin, cout, k, s): (&str, usize, usize, usize, usize)| {
            let hwio = read_tensor(&st, &kernel(name), &[k, k, cin, cout])?;
            Ok::<_, GraspError>(Conv {
                cin,
                cout,
                k,
                s,
                w: conv_from_hwio(&hwio, cin, cout, k),
                b: read_tensor(&st, &bias(name), &[cout])?,
            })
        };
        let winograd_conv = |layer| {
            let c: Conv = conv(layer)?;
            Ok::<_, GraspError>(WinogradConv::new(&c.w, c.cin, c.cout, (c.k, c.s), &c.b))
        };
        let convt = |(name, cin, cout, k, s): (&str, usize, usize, usize, usize)| {
            let hwoi = read_tensor(&st, &kernel(name), &[k, k, cout, cin])?;
            let (j, w) = stack_phases(&hwoi, cin, cout, k, s);
            Ok::<_, GraspError>(ConvT {
                cin,
                cout,
                k,
                s,
                j,
                w,
                b: read_tensor(&st, &bias(name), &[cout])?,
            })
        };
        let winograd_convt = |layer| {
            let t: ConvT = convt(layer)?;
            Ok::<_, GraspError>(WinogradConvT::from_stacked(
                &t.w, t.cin, t.cout, t.k, t.s, &t.b,
            ))
        };
        let mut head_w = Vec::with_capacity(4 * HEAD_CIN * HEAD_K * HEAD_K);
        let mut head_b = [0.0; HEADS.len()];
        for (name, b) in HEADS.into_iter().zip(&mut head_b) {
            let hwio = read_tensor(&st, &kernel(name), &[HEAD_K, HEAD_K, HEAD_CIN, 1])?;
            head_w.extend(conv_from_hwio(&hwio, HEAD_CIN, 1, HEAD_K));
            *b = read_tensor(&st, &bias(name), &[1])?[0];
        }
        Ok(Self {
            conv1: winograd_conv(CONV_LAYERS[0])?,
            conv2: winograd_conv(CONV_LAYERS[1])?,
            conv3: conv(CONV_LAYERS[2])?,
            convt1: convt(CONVT_LAYERS[0])?,
            convt2: winograd_convt(CONVT_LAYERS[1])?,
            convt3: winograd_convt(CONVT_LAYERS[2])?,
            heads: Heads::new(&head_w, HEAD_CIN, head_b),
            phases: Vec::new(),
            cols: Vec::new(),
            stacked: Vec::new(),
            acts: Default::default(),
            winograd: Default::default(),
            winograd_conv: Default::default(),
            heads_scratch: HeadsScratch::default(),
        })
    }

    /// Runs the network on one pre-processed 300×300 input (row-major) and returns the raw
    /// head outputs.
    pub fn forward(&mut self, input: &[f32]) -> Result<RawOutputs, GraspError> {
        let mut raw = RawOutputs::default();
        self.forward_into(input, &mut raw)?;
        Ok(raw)
    }

    /// [`GgCnn::forward`] writing into `raw`, reusing its buffers.
    pub fn forward_into(&mut self, input: &[f32], raw: &mut RawOutputs) -> Result<(), GraspError> {
        if input.len() != INPUT_SIZE * INPUT_SIZE {
            return Err(GraspError::InvalidInput(format!(
                "GG-CNN input must be {INPUT_SIZE}x{INPUT_SIZE} = {} values, got {}",
                INPUT_SIZE * INPUT_SIZE,
                input.len()
            )));
        }
        if let Some(i) = input.iter().position(|v| !v.is_finite()) {
            return Err(GraspError::InvalidInput(format!(
                "GG-CNN input has a non-finite value at row {}, column {} (pre-process first)",
                i / INPUT_SIZE,
                i % INPUT_SIZE
            )));
        }
        let [a0, a1, a2, a3, a4, a5] = &mut self.acts;
        a0.c = 1;
        a0.h = INPUT_SIZE;
        a0.w = INPUT_SIZE;
        a0.data.clear();
        a0.data.extend_from_slice(input);
        let (cols, ph) = (&mut self.cols, &mut self.stacked);
        let phases = &mut self.phases;
        // conv1's output stays channels-last, what conv2 reads.
        let [conv1_scratch, conv2_scratch] = &mut self.winograd_conv;
        self.conv1.run(a0, conv1_scratch, a1, Layout::ChannelsLast);
        self.conv2.run(a1, conv2_scratch, a2, Layout::Planar);
        conv2d_same(a2, &self.conv3, true, phases, cols, a3);
        conv2d_transpose_same(a3, &self.convt1, cols, ph, a4);
        // convt2's bands go channels-last into a5, what convt3 reads.
        let [convt2_scratch, convt3_scratch] = &mut self.winograd;
        (a5.c, a5.h, a5.w) = (
            self.convt2.cout(),
            a4.h * self.convt2.s(),
            a4.w * self.convt2.s(),
        );
        a5.data.resize(a5.c * a5.h * a5.w, 0.0);
        let row_len = a5.w * a5.c;
        self.convt2
            .run(a4, Layout::Planar, convt2_scratch, |rows, y0, _| {
                a5.data[y0 * row_len..][..rows.len()].copy_from_slice(rows);
            });
        // The heads run on each band of convt3's output while it is in cache.
        let mut raw = [&mut raw.pos, &mut raw.cos, &mut raw.sin, &mut raw.width];
        for dst in raw.iter_mut() {
            // The heads rewrite every value each frame; a new buffer starts as NaN, so that a
            // value left unwritten would show in the tests.
            if dst.len() != INPUT_SIZE * INPUT_SIZE {
                dst.clear();
                dst.resize(INPUT_SIZE * INPUT_SIZE, f32::NAN);
            }
        }
        let (heads, hs) = (&self.heads, &mut self.heads_scratch);
        self.convt3.run(
            a5,
            Layout::ChannelsLast,
            convt3_scratch,
            |rows, y0, last| {
                heads.band(rows, INPUT_SIZE, (y0, last), hs, &mut raw);
            },
        );
        Ok(())
    }
}

/// How GG-CNN's window is cut from the depth image.
///
/// GG-CNN was trained on Cornell crops zoomed by 0.4–1.0 and deployed by its authors at about
/// 670–1280 map pixels per metre (mvp_grasp: a 350 px crop resized to 300 on a ~373 px camera
/// at 0.54 → 0.25 m; ggcnn_kinova_grasping: 400 → 300 on an SR300 from ~0.42 m). The D415 at
/// 640×480 (fx ≈ 615 px) seen 1:1 through a 300 px crop gives ~1900 px/m at the start pose and
/// ~2400 px/m at the handover, where the network's quality is a ring on the object's rim and
/// ends rather than a ridge on its centre line.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub enum GgCnnCrop {
    /// The authors' fixed 300 px crop ([`PreprocessConfig`]), image pixels 1:1.
    Fixed,
    /// A square window whose side follows the range to the tracked grasp, so that the maps
    /// hold `px_per_m` map pixels per metre there, centred on the grasp (the image centre
    /// shifted by the crop offset before there is one); padded with the table's depth where it
    /// reaches past the image.
    Metric {
        px_per_m: f64,
        /// Windows turned by multiples of 90°/`views` (1: unturned). GG-CNN is not rotation
        /// equivariant: it misjudges some boxes at some orientations to the image (with their
        /// quality lower there), so the view whose best grasp is best is taken.
        #[serde(default = "default_views")]
        views: u32,
    },
}

fn default_views() -> u32 {
    2
}

impl Default for GgCnnCrop {
    fn default() -> Self {
        GgCnnCrop::Metric {
            px_per_m: 800.0,
            views: default_views(),
        }
    }
}

impl GgCnnCrop {
    /// Side of the window in image pixels for an object at `range_m` (`None`: the fixed crop).
    pub fn side_px(&self, range_m: f64, intrinsics: &Intrinsics) -> Option<f64> {
        match *self {
            GgCnnCrop::Fixed => None,
            GgCnnCrop::Metric { px_per_m, .. } => {
                Some(INPUT_SIZE as f64 * intrinsics.fx_px / (range_m * px_per_m))
            }
        }
    }

    /// The window turns, in radians (one, 0, for the fixed crop).
    pub fn rotations_rad(&self) -> Vec<f64> {
        let n = match *self {
            GgCnnCrop::Fixed => 1,
            GgCnnCrop::Metric { views, .. } => views,
        };
        (0..n)
            .map(|k| k as f64 * std::f64::consts::FRAC_PI_2 / n as f64)
            .collect()
    }
}

/// GG-CNN with the authors' pre- and post-processing, as a [`GraspSynthesizer`].
#[derive(Debug, Clone)]
pub struct GgCnnSynthesizer {
    pub net: GgCnn,
    pub preprocess: PreprocessConfig,
    pub postprocess: PostprocessConfig,
    pub crop: GgCnnCrop,
    focus: Focus,
    raw: RawOutputs,
    /// With several views, the raw outputs of the best one so far.
    best_raw: RawOutputs,
}

impl GgCnnSynthesizer {
    pub fn new(net: GgCnn) -> Self {
        Self {
            net,
            preprocess: PreprocessConfig::default(),
            postprocess: PostprocessConfig::default(),
            crop: GgCnnCrop::default(),
            focus: Focus::default(),
            raw: RawOutputs::default(),
            best_raw: RawOutputs::default(),
        }
    }

    /// Loads weights from `path` with the default (authors') processing.
    pub fn load(path: &Path) -> Result<Self, GraspError> {
        Ok(Self::new(GgCnn::load(path)?))
    }

    /// The raw head outputs behind the maps of the last [`GraspSynthesizer::grasp_maps`] call
    /// (of the view chosen, when there are several).
    pub fn last_raw(&self) -> &RawOutputs {
        &self.raw
    }

    /// Inference and post-processing on an already pre-processed frame (the raw outputs are
    /// kept for [`GgCnnSynthesizer::last_raw`]).
    pub fn maps_from_preprocessed(&mut self, pre: &Preprocessed) -> Result<GraspMaps, GraspError> {
        self.net.forward_into(&pre.input, &mut self.raw)?;
        postprocess(&self.raw, pre, &self.postprocess)
    }
}

impl GraspSynthesizer for GgCnnSynthesizer {
    fn grasp_maps(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<GraspMaps, GraspError> {
        validate_frame(depth, intrinsics)?;
        let Some(window) = self.window(depth, intrinsics)? else {
            let pre = preprocess(depth, &self.preprocess)?;
            return self.maps_from_preprocessed(&pre);
        };
        // One view per turn of the window; the maps whose best grasp is best.
        // (maps, their best quality); `None` quality (no finite value) loses to any other.
        let mut best: Option<(GraspMaps, Option<f32>)> = None;
        for rotation_rad in self.crop.rotations_rad() {
            let w = ViewWindow {
                rotation_rad: rotation_rad + self.focus.window_rotation_rad,
                ..window
            };
            let maps =
                self.maps_from_preprocessed(&preprocess_window(depth, &w, &self.preprocess)?)?;
            let q = maps
                .argmax_quality()
                .map(|(c, r)| maps.quality[r * maps.size + c]);
            if best.as_ref().is_none_or(|(_, bq)| q > *bq) {
                best = Some((maps, q));
                // Keep this view's raw outputs for `last_raw`; the next view writes into the
                // other buffer (no copy).
                std::mem::swap(&mut self.raw, &mut self.best_raw);
            }
        }
        std::mem::swap(&mut self.raw, &mut self.best_raw);
        best.map(|(maps, _)| maps)
            .ok_or_else(|| GraspError::InvalidInput("ggcnn_crop metric views must be ≥ 1".into()))
    }

    fn focus(&mut self, focus: &Focus) {
        self.focus = *focus;
    }
}

impl GgCnnSynthesizer {
    /// This frame's window ([`GgCnnCrop`]); `None` for the fixed crop. Before a grasp is
    /// tracked, the range is the table's distance (the object is nearer, so its scale comes out
    /// a little above `px_per_m` on the first frame).
    pub fn window(
        &self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<Option<ViewWindow>, GraspError> {
        if self.crop == GgCnnCrop::Fixed {
            return Ok(None);
        }
        let background_m = background_depth_m(depth).ok_or(GraspError::NoValidDepth)?;
        let range_m = self
            .focus
            .range_m
            .filter(|r| r.is_finite() && *r > 0.0)
            .unwrap_or(background_m as f64);
        let (dx, dy) = self.preprocess.crop_offset_px;
        let centre_px = self
            .focus
            .image_px
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .unwrap_or(Point2::new(
                intrinsics.cx_px + dx as f64,
                intrinsics.cy_px + dy as f64,
            ));
        Ok(self
            .crop
            .side_px(range_m, intrinsics)
            .map(|side_px| ViewWindow {
                centre_px,
                side_px,
                background_m,
                rotation_rad: 0.0,
            }))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_padding_matches_tensorflow_rule() {
        // The GG-CNN sizes: 300 -> 100 -> 50 -> 25, and the transposed layers' forward views.
        assert_eq!(tf_same_padding(300, 9, 3), (100, 3));
        assert_eq!(tf_same_padding(100, 5, 2), (50, 1)); // total 3: 1 before, 2 after
        assert_eq!(tf_same_padding(50, 3, 2), (25, 0)); // total 1: all after
        assert_eq!(tf_same_padding(300, 2, 1), (300, 0)); // total 1: all after
        assert_eq!(tf_same_padding(7, 3, 2), (4, 1));
        assert_eq!(tf_same_padding(5, 1, 3), (2, 0));
    }

    /// Direct (textbook) convolution on zero-padded input, for checking the im2col path.
    fn direct_conv(
        x: &Tensor,
        hwio: &[f32],
        bias: &[f32],
        cout: usize,
        k: usize,
        s: usize,
    ) -> Tensor {
        let (ho, py) = tf_same_padding(x.h, k, s);
        let (wo, px) = tf_same_padding(x.w, k, s);
        let mut out = vec![0.0f32; cout * ho * wo];
        for co in 0..cout {
            for oy in 0..ho {
                for ox in 0..wo {
                    let mut acc = bias[co] as f64;
                    for kh in 0..k {
                        for kw in 0..k {
                            let iy = (oy * s + kh) as isize - py as isize;
                            let ix = (ox * s + kw) as isize - px as isize;
                            if iy < 0 || ix < 0 || iy >= x.h as isize || ix >= x.w as isize {
                                continue;
                            }
                            for ci in 0..x.c {
                                acc += (x.data[(ci * x.h + iy as usize) * x.w + ix as usize]
                                    * hwio[((kh * k + kw) * x.c + ci) * cout + co])
                                    as f64;
                            }
                        }
                    }
                    out[(co * ho + oy) * wo + ox] = acc as f32;
                }
            }
        }
        Tensor {
            c: cout,
            h: ho,
            w: wo,
            data: out,
        }
    }

    /// Transposed convolution by scattering every input pixel through the whole kernel into a
    /// zero-padded output, then cropping TensorFlow's leading padding — the definition, not
    /// the phase decomposition.
    fn scatter_convt(
        x: &Tensor,
        hwoi: &[f32],
        bias: &[f32],
        cout: usize,
        k: usize,
        s: usize,
    ) -> Tensor {
        let (ho, wo) = (x.h * s, x.w * s);
        let (_, py) = tf_same_padding(ho, k, s);
        let (_, px) = tf_same_padding(wo, k, s);
        let (fh, fw) = ((x.h - 1) * s + k, (x.w - 1) * s + k);
        let mut full = vec![0.0f64; cout * fh * fw];
        for ci in 0..x.c {
            for iy in 0..x.h {
                for ix in 0..x.w {
                    let v = x.data[(ci * x.h + iy) * x.w + ix] as f64;
                    for kh in 0..k {
                        for kw in 0..k {
                            for co in 0..cout {
                                full[(co * fh + iy * s + kh) * fw + ix * s + kw] +=
                                    v * hwoi[((kh * k + kw) * cout + co) * x.c + ci] as f64;
                            }
                        }
                    }
                }
            }
        }
        let mut out = vec![0.0f32; cout * ho * wo];
        for co in 0..cout {
            for oy in 0..ho {
                for ox in 0..wo {
                    let y = full[(co * fh + oy + py) * fw + ox + px] + bias[co] as f64;
                    out[(co * ho + oy) * wo + ox] = y.max(0.0) as f32;
                }
            }
        }
        Tensor {
            c: cout,
            h: ho,
            w: wo,
            data: out,
        }
    }

    fn pseudo_random(n: usize, seed: u32) -> Vec<f32> {
        let mut st = seed.wrapping_mul(2654435761).wrapping_add(1);
        (0..n)
            .map(|_| {
                st ^= st << 13;
                st ^= st >> 17;
                st ^= st << 5;
                (st as f32 / u32::MAX as f32) * 2.0 - 1.0
            })
            .collect()
    }

    /// Largest |a − b|; infinite where either is NaN (an output never written), which
    /// `f32::max` would skip.
    fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .map(|d| if d.is_nan() { f32::INFINITY } else { d })
            .fold(0.0, f32::max)
    }

    /// A random input, Keras kernel `[kh][kw][in][out]` and bias (seeds `seed`, `seed + 1`,
    /// `seed + 2`).
    fn random_conv(
        (cin, cout, k): (usize, usize, usize),
        (h, w): (usize, usize),
        seed: u32,
    ) -> (Tensor, Vec<f32>, Vec<f32>) {
        let x = Tensor {
            c: cin,
            h,
            w,
            data: pseudo_random(cin * h * w, seed),
        };
        let hwio = pseudo_random(k * k * cin * cout, seed + 1);
        (x, hwio, pseudo_random(cout, seed + 2))
    }

    #[test]
    fn winograd_strided_conv_matches_direct_convolution() {
        // GG-CNN's conv1 and conv2 (conv1's 25 tile rows go 3 to a GEMM, the last group
        // short), and odd sizes with channel counts off the vector blocks.
        for &(cin, cout, k, s, h, w) in &[
            (1, 32, 9, 3, 300, 300),
            (32, 16, 5, 2, 100, 100),
            (3, 5, 5, 2, 11, 12),
            (2, 3, 9, 3, 7, 20),
        ] {
            let (x, hwio, bias) = random_conv((cin, cout, k), (h, w), 11);
            let layer = winograd_from_hwio(&hwio, (cin, cout, k, s), &bias);
            let out = run_strided(&layer, &x, &mut WinogradConvScratch::default());
            let want = direct_conv_relu(&x, &hwio, &bias, (cout, k, s));
            assert_eq!((out.c, out.h, out.w), (want.c, want.h, want.w));
            // Relative to the outputs' size, as for convt3's F(4, 3).
            let scale = want.data.iter().fold(1.0f32, |a, v| a.max(v.abs()));
            let err = max_abs_diff(&out.data, &want.data);
            assert!(err < 1e-5 * scale, "k{k} s{s} {h}x{w}: {err} of {scale}");
        }
    }

    /// A Winograd strided layer from an HWIO kernel.
    fn winograd_from_hwio(
        hwio: &[f32],
        (cin, cout, k, s): (usize, usize, usize, usize),
        bias: &[f32],
    ) -> WinogradConv {
        WinogradConv::new(&conv_from_hwio(hwio, cin, cout, k), cin, cout, (k, s), bias)
    }

    /// [`direct_conv`] followed by ReLU, what the Winograd layers compute.
    fn direct_conv_relu(
        x: &Tensor,
        hwio: &[f32],
        bias: &[f32],
        (cout, k, s): (usize, usize, usize),
    ) -> Tensor {
        let mut want = direct_conv(x, hwio, bias, cout, k, s);
        want.data.iter_mut().for_each(|v| *v = v.max(0.0));
        want
    }

    /// `layer` on planar `x` (converted to the channels-last input it reads), planar out.
    fn run_strided(layer: &WinogradConv, x: &Tensor, scratch: &mut WinogradConvScratch) -> Tensor {
        let mut out = Tensor::default();
        layer.run(&channels_last(x), scratch, &mut out, Layout::Planar);
        out
    }

    /// The Winograd layers keep their zero padding between frames of one size and lay it out
    /// again when the size changes: one scratch through frames of changing sizes and data.
    #[test]
    fn winograd_scratch_reuse_keeps_the_padding_zero() {
        let (cin, cout, k, s) = (3, 5, 5, 2);
        let (_, hwio, bias) = random_conv((cin, cout, k), (1, 1), 31);
        let layer = winograd_from_hwio(&hwio, (cin, cout, k, s), &bias);
        let mut scratch = WinogradConvScratch::default();
        for (frame, hw) in [(11, 12), (11, 12), (9, 13), (11, 12)]
            .into_iter()
            .enumerate()
        {
            let (x, _, _) = random_conv((cin, cout, k), hw, 40 + frame as u32);
            let out = run_strided(&layer, &x, &mut scratch);
            let want = direct_conv_relu(&x, &hwio, &bias, (cout, k, s));
            assert!(
                max_abs_diff(&out.data, &want.data) < 1e-4,
                "frame {frame} {hw:?}"
            );
        }
        let (_, hwoi, t) = random_convt(cin, cout, k, s, (1, 1), 50);
        let layer = WinogradConvT::from_stacked(&t.w, cin, cout, k, s, &t.b);
        let mut scratch = WinogradScratch::default();
        for (frame, hw) in [(5, 4), (5, 4), (3, 6), (5, 4)].into_iter().enumerate() {
            let (x, _, _) = random_convt(cin, cout, k, s, hw, 60 + frame as u32);
            let want = scatter_convt(&x, &hwoi, &t.b, cout, k, s);
            // Alternating input layouts: the padding is the same for both.
            let layout = [Layout::Planar, Layout::ChannelsLast][frame % 2];
            let got = run_transposed(&layer, (&x, layout), &mut scratch, cout, (want.h, want.w));
            assert!(
                max_abs_diff(&got, &want.data) < 1e-4,
                "frame {frame} {hw:?}"
            );
        }
    }

    #[test]
    fn im2col_conv_matches_direct_convolution() {
        for &(cin, cout, k, s, h, w) in &[
            (1, 9, 9, 3, 20, 17),
            (3, 5, 5, 2, 11, 12),
            (2, 3, 2, 1, 6, 7),
        ] {
            let (x, hwio, bias) = random_conv((cin, cout, k), (h, w), 1);
            let conv = Conv {
                cin,
                cout,
                k,
                s,
                w: conv_from_hwio(&hwio, cin, cout, k),
                b: bias.clone(),
            };
            let (mut cols, mut out) = (Vec::new(), Tensor::default());
            conv2d_same(&x, &conv, false, &mut Vec::new(), &mut cols, &mut out);
            let want = direct_conv(&x, &hwio, &bias, cout, k, s);
            assert_eq!((out.h, out.w), (want.h, want.w));
            assert!(max_abs_diff(&out.data, &want.data) < 1e-5, "k{k} s{s}");
        }
    }

    #[test]
    fn banded_heads_match_direct_convolution() {
        // GG-CNN's heads (32 → 4, 2×2, stride 1) on a small map, handed over in uneven bands.
        for &(cin, h, w, bands) in &[
            (32, 9, 11, &[2, 3, 4][..]),
            (3, 5, 4, &[5]),
            (1, 3, 1, &[1, 1, 1]),
        ] {
            let x = Tensor {
                c: cin,
                h,
                w,
                data: pseudo_random(cin * h * w, 7),
            };
            let hwio = pseudo_random(2 * 2 * cin * HEADS.len(), 8);
            let bias = pseudo_random(HEADS.len(), 9);
            let want = direct_conv(&x, &hwio, &bias, HEADS.len(), 2, 1);
            let w_oikk: Vec<f32> = (0..HEADS.len())
                .flat_map(|h| {
                    let one: Vec<f32> = hwio.iter().skip(h).step_by(HEADS.len()).copied().collect();
                    conv_from_hwio(&one, cin, 1, 2)
                })
                .collect();
            let heads = Heads::new(&w_oikk, cin, std::array::from_fn(|i| bias[i]));
            let mut planes: [Vec<f32>; 4] = Default::default();
            for p in &mut planes {
                p.resize(h * w, f32::NAN);
            }
            let [a, b, c, d] = &mut planes;
            let mut out = [a, b, c, d];
            let mut scratch = HeadsScratch::default();
            let mut y0 = 0;
            for &n in bands {
                let mut rows = Vec::new();
                for y in y0..y0 + n {
                    for col in 0..w {
                        rows.extend((0..cin).map(|ci| x.data[(ci * h + y) * w + col]));
                    }
                }
                heads.band(&rows, w, (y0, y0 + n == h), &mut scratch, &mut out);
                y0 += n;
            }
            let got: Vec<f32> = planes.concat();
            assert!(max_abs_diff(&got, &want.data) < 1e-5, "{cin}x{h}x{w}");
        }
    }

    /// A random input, Keras kernel `[kh][kw][out][in]` and the phase-stacked layer made from
    /// it (seeds `seed`, `seed + 1`, `seed + 2` for input, kernel, bias).
    fn random_convt(
        cin: usize,
        cout: usize,
        k: usize,
        s: usize,
        (h, w): (usize, usize),
        seed: u32,
    ) -> (Tensor, Vec<f32>, ConvT) {
        let x = Tensor {
            c: cin,
            h,
            w,
            data: pseudo_random(cin * h * w, seed),
        };
        let hwoi = pseudo_random(k * k * cout * cin, seed + 1);
        let (j, stacked) = stack_phases(&hwoi, cin, cout, k, s);
        let layer = ConvT {
            cin,
            cout,
            k,
            s,
            j,
            w: stacked,
            b: pseudo_random(cout, seed + 2),
        };
        (x, hwoi, layer)
    }

    #[test]
    fn phase_transposed_conv_matches_scatter_definition() {
        for &(cin, cout, k, s, h, w) in
            &[(2, 3, 3, 2, 5, 6), (3, 2, 5, 2, 4, 7), (2, 4, 9, 3, 6, 5)]
        {
            let (x, hwoi, layer) = random_convt(cin, cout, k, s, (h, w), 4);
            let bias = &layer.b;
            let (mut cols, mut ph, mut out) = (Vec::new(), Vec::new(), Tensor::default());
            conv2d_transpose_same(&x, &layer, &mut cols, &mut ph, &mut out);
            let want = scatter_convt(&x, &hwoi, bias, cout, k, s);
            assert_eq!((out.h, out.w), (want.h, want.w));
            assert!(max_abs_diff(&out.data, &want.data) < 1e-5, "k{k} s{s}");
        }
    }

    #[test]
    fn winograd_transposed_conv_matches_scatter_definition() {
        // GG-CNN's convt3 and convt2 shapes on small inputs, and odd ones, each input layout.
        for &(cin, cout, k, s, h, w) in &[
            (16, 32, 9, 3, 7, 6),
            (8, 16, 5, 2, 9, 7),
            (3, 2, 5, 2, 5, 4),
            (2, 4, 9, 3, 1, 2),
        ] {
            let (x, hwoi, t) = random_convt(cin, cout, k, s, (h, w), 9);
            let layer = WinogradConvT::from_stacked(&t.w, cin, cout, k, s, &t.b);
            let want = scatter_convt(&x, &hwoi, &t.b, cout, k, s);
            // F(4, 3)'s transforms scale values by up to 10 each way: f32 rounding relative to
            // the outputs' size (here up to ~14; 2.6e-6 of it measured on the first case).
            let scale = want.data.iter().fold(1.0f32, |a, v| a.max(v.abs()));
            for layout in [Layout::Planar, Layout::ChannelsLast] {
                let mut scratch = WinogradScratch::default();
                let got =
                    run_transposed(&layer, (&x, layout), &mut scratch, cout, (want.h, want.w));
                let err = max_abs_diff(&got, &want.data);
                assert!(
                    err < 1e-5 * scale,
                    "k{k} s{s} {h}x{w} {layout:?}: {err} of {scale}"
                );
            }
        }
    }

    /// `x` (planar) with its data channels-last.
    fn channels_last(x: &Tensor) -> Tensor {
        let mut x_hwc = x.clone();
        for (i, v) in x_hwc.data.iter_mut().enumerate() {
            let (p, ci) = (i / x.c, i % x.c);
            *v = x.data[ci * x.h * x.w + p];
        }
        x_hwc
    }

    /// `layer` on planar `x`, given to it in `layout`, its channels-last bands gathered into a
    /// planar `[cout][ho][wo]` output; checks that the bands come in order, each once, and the
    /// last is marked.
    fn run_transposed(
        layer: &WinogradConvT,
        (x, layout): (&Tensor, Layout),
        scratch: &mut WinogradScratch,
        cout: usize,
        (ho, wo): (usize, usize),
    ) -> Vec<f32> {
        let x = match layout {
            Layout::Planar => x.clone(),
            Layout::ChannelsLast => channels_last(x),
        };
        let mut got = vec![f32::NAN; cout * ho * wo];
        let (mut next, mut finished) = (0, false);
        layer.run(&x, layout, scratch, |rows, y0, last| {
            assert!(!finished && y0 == next, "bands in order, each once");
            let n = rows.len() / (wo * cout);
            for (i, v) in rows.iter().enumerate() {
                let (p, co) = (i / cout, i % cout);
                got[(co * ho + y0 + p / wo) * wo + p % wo] = *v;
            }
            next = y0 + n;
            finished = last;
        });
        assert!(
            finished && next == ho,
            "every row handed over, the last band marked"
        );
        got
    }

    /// Every tensor the loader needs, zero-filled, with `edit` applied to the (name, shape) list.
    fn synthetic_weights(edit: impl Fn(&mut Vec<(String, Vec<usize>)>)) -> Vec<u8> {
        let mut specs: Vec<(String, Vec<usize>)> = Vec::new();
        for (n, cin, cout, k, _) in CONV_LAYERS {
            specs.push((format!("{n}/{n}/kernel"), vec![k, k, cin, cout]));
            specs.push((format!("{n}/{n}/bias"), vec![cout]));
        }
        for (n, cin, cout, k, _) in CONVT_LAYERS {
            specs.push((format!("{n}/{n}/kernel"), vec![k, k, cout, cin]));
            specs.push((format!("{n}/{n}/bias"), vec![cout]));
        }
        for n in HEADS {
            specs.push((format!("{n}/{n}/kernel"), vec![2, 2, 32, 1]));
            specs.push((format!("{n}/{n}/bias"), vec![1]));
        }
        edit(&mut specs);
        let bufs: Vec<(String, Vec<usize>, Vec<u8>)> = specs
            .into_iter()
            .map(|(n, s)| {
                let len = s.iter().product::<usize>() * 4;
                (n, s, vec![0u8; len])
            })
            .collect();
        let views = bufs.iter().map(|(n, s, b)| {
            (
                n.clone(),
                safetensors::tensor::TensorView::new(Dtype::F32, s.clone(), b).unwrap(),
            )
        });
        safetensors::serialize(views, &None).unwrap()
    }

    #[test]
    fn loader_accepts_complete_weights_and_runs() {
        let mut net = GgCnn::from_safetensors(&synthetic_weights(|_| {})).unwrap();
        // Zero weights and biases: every output is exactly 0.
        let raw = net.forward(&vec![0.3; INPUT_SIZE * INPUT_SIZE]).unwrap();
        assert!(raw.pos.iter().chain(&raw.width).all(|&v| v == 0.0));
        assert_eq!(raw.cos.len(), INPUT_SIZE * INPUT_SIZE);
    }

    #[test]
    fn loader_names_a_missing_tensor() {
        let bytes = synthetic_weights(|s| {
            s.retain(|(n, _)| n != "conv2d_transpose_2/conv2d_transpose_2/bias")
        });
        match GgCnn::from_safetensors(&bytes) {
            Err(GraspError::MissingTensor { name }) => {
                assert_eq!(name, "conv2d_transpose_2/conv2d_transpose_2/bias")
            }
            other => panic!("expected MissingTensor, got {other:?}"),
        }
    }

    #[test]
    fn loader_names_a_wrong_shape() {
        // A transposed kernel stored as H,W,in,out instead of H,W,out,in.
        let bytes = synthetic_weights(|s| {
            for (n, shape) in s.iter_mut() {
                if n == "conv2d_transpose_2/conv2d_transpose_2/kernel" {
                    *shape = vec![5, 5, 8, 16];
                }
            }
        });
        let err = GgCnn::from_safetensors(&bytes).unwrap_err();
        let msg = err.to_string();
        assert!(matches!(err, GraspError::WrongShape { .. }), "{msg}");
        assert!(
            msg.contains("conv2d_transpose_2/conv2d_transpose_2/kernel")
                && msg.contains("[5, 5, 16, 8]"),
            "{msg}"
        );
    }

    #[test]
    fn loader_reports_missing_file_and_garbage() {
        let err = GgCnn::load(Path::new("/nonexistent/ggcnn.safetensors")).unwrap_err();
        assert!(
            err.to_string().contains("/nonexistent/ggcnn.safetensors"),
            "{err}"
        );
        assert!(matches!(
            GgCnn::from_safetensors(b"not a model"),
            Err(GraspError::WeightsFile { .. })
        ));
    }

    #[test]
    fn forward_rejects_wrong_size_and_nan_input() {
        let mut net = GgCnn::from_safetensors(&synthetic_weights(|_| {})).unwrap();
        assert!(matches!(
            net.forward(&[0.0; 100]),
            Err(GraspError::InvalidInput(_))
        ));
        let mut x = vec![0.0; INPUT_SIZE * INPUT_SIZE];
        x[301] = f32::NAN;
        let msg = net.forward(&x).unwrap_err().to_string();
        assert!(msg.contains("row 1, column 1"), "{msg}");
    }

    #[test]
    fn with_two_views_last_raw_is_the_chosen_views_output() {
        // A 14 × 6 cm box at 0.45 m on a table at 0.5 m, its long side at `beta` to the rows.
        let k = Intrinsics::d415_640x480();
        let mut chosen = Vec::new();
        for beta in [0.0f64, 0.6, 1.2, 1.9] {
            let mut depth = DepthImage::new(k.width_px, k.height_px);
            for v in 0..k.height_px {
                for u in 0..k.width_px {
                    let r = k.pixel_ray(u as f64, v as f64) * 0.45;
                    let along = r.x * beta.cos() + r.y * beta.sin();
                    let across = -r.x * beta.sin() + r.y * beta.cos();
                    let on = along.abs() < 0.07 && across.abs() < 0.03;
                    depth.data_m[(v * k.width_px + u) as usize] = if on { 0.45 } else { 0.5 };
                }
            }
            let mut syn = GgCnnSynthesizer::new(GgCnn::shipped().unwrap());
            syn.focus(&Focus {
                image_px: Some(Point2::new(319.5, 239.5)),
                range_m: Some(0.45),
                ..Focus::default()
            });
            assert_eq!(syn.crop.rotations_rad().len(), 2);
            let maps = syn.grasp_maps(&depth, &k).unwrap();
            // Recompute the chosen view alone: its raw outputs are what `last_raw` holds.
            let c = maps.crop;
            chosen.push(c.rotation_rad);
            let w = ViewWindow {
                centre_px: c.map_to_image(149.5, 149.5),
                side_px: c.size_px as f64,
                background_m: 0.5,
                rotation_rad: c.rotation_rad,
            };
            let pre = preprocess_window(&depth, &w, &syn.preprocess).unwrap();
            assert_eq!(pre.crop, c);
            let raw = GgCnn::shipped().unwrap().forward(&pre.input).unwrap();
            assert_eq!(syn.last_raw().pos, raw.pos, "beta {beta}");
            assert_eq!(syn.last_raw().sin, raw.sin, "beta {beta}");
        }
        // Both views won somewhere, so both orders of the buffers were exercised.
        assert!(
            chosen.contains(&0.0) && chosen.iter().any(|&r| r > 0.0),
            "{chosen:?}"
        );
    }
}

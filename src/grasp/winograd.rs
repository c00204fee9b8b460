//! GG-CNN's last transposed convolution (16 → 32 channels, 9×9 kernel, stride 3, 300×300
//! output: 0.83 of the network's 1.05 GFLOP) with Winograd's minimal filtering F(2×2, 3×3)
//! (Lavin & Gray, "Fast Algorithms for Convolutional Neural Networks", CVPR 2016).
//!
//! Split into its s² sub-pixel phases (see `ggcnn::ConvT`), a stride-s transposed convolution
//! whose phases have 3×3 taps is one stride-1 3×3 correlation of the input with s²·cout output
//! channels. F(2×2, 3×3) computes each 2×2 block of that correlation from a 4×4 input tile with
//! 16 element-wise products per channel pair instead of 36: `Y = Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`.
//! The 16 products over all channel pairs are 16 GEMMs `[tiles × cin] · [cin × s²·cout]`, so
//! the multiply count drops 2.25× and the transforms are a few additions per value.
//!
//! Each tile's 2×2 outputs of every phase go (bias, ReLU) to their sub-pixel positions in a
//! channels-last band of one tile row (contiguous per phase), handed to the caller while it is
//! in cache: the whole 300×300×32 map (11.5 MB) is never written, the heads consume it band by
//! band.

use super::ggcnn::{sgemm, tf_same_padding, Strides, Tensor};

/// Winograd F(2, 3) tile: 4 input samples per axis give 2 outputs of a 3-tap correlation.
const TILE_IN: usize = 4;
const TAPS: usize = 3;
/// Element-wise products per tile and channel pair.
const ELEMS: usize = TILE_IN * TILE_IN;

/// A transposed convolution whose sub-pixel phases have 3×3 taps (`ceil(k / s) = 3`), with its
/// weights in the Winograd domain.
#[derive(Debug, Clone)]
pub(super) struct WinogradConvT {
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    /// `G g Gᵀ` for every (phase, out, in) as 16 GEMM right-hand sides `[e][in][(phase, out)]`.
    u: Vec<f32>,
    b: Vec<f32>,
}

/// Scratch buffers of [`WinogradConvT::run`], reused between frames.
#[derive(Debug, Clone, Default)]
pub(super) struct WinogradScratch {
    /// The input, channels-last, zero-padded to whole tiles.
    x: Vec<f32>,
    /// One tile row of transformed input `[e][tile][in]`.
    v: Vec<f32>,
    /// One tile row of products `[e][tile][(phase, out)]`.
    m: Vec<f32>,
    /// One tile's 2×2 outputs `[dy·2 + dx][(phase, out)]`.
    y: Vec<f32>,
    /// One tile row's outputs, channels-last `[row][x][out]`.
    band: Vec<f32>,
}

/// `G g Gᵀ` with `G = [[1, 0, 0], [½, ½, ½], [½, −½, ½], [0, 0, 1]]` (in f64, rounded once).
fn kernel_transform(g: &[[f64; TAPS]; TAPS]) -> [[f64; TILE_IN]; TILE_IN] {
    let gm = [
        [1.0, 0.0, 0.0],
        [0.5, 0.5, 0.5],
        [0.5, -0.5, 0.5],
        [0.0, 0.0, 1.0],
    ];
    let mut u = [[0.0; TILE_IN]; TILE_IN];
    for (i, ui) in u.iter_mut().enumerate() {
        for (j, uij) in ui.iter_mut().enumerate() {
            for a in 0..TAPS {
                for b in 0..TAPS {
                    *uij += gm[i][a] * g[a][b] * gm[j][b];
                }
            }
        }
    }
    u
}

impl WinogradConvT {
    /// From the phase-stacked GEMM LHS `[(ry, rx, out)][(in, a, b)]` of `ggcnn::ConvT` (tap
    /// (ry + a s, rx + b s) of phase (ry, rx) multiplies input `q − a`, `q − b`). Panics unless
    /// the phases have 3×3 taps: only GG-CNN's fixed architecture calls it.
    pub(super) fn from_stacked(
        w: &[f32],
        cin: usize,
        cout: usize,
        k: usize,
        s: usize,
        b: &[f32],
    ) -> Self {
        assert_eq!(
            k.div_ceil(s),
            TAPS,
            "Winograd F(2,3) needs 3×3 taps per phase"
        );
        let m = s * s * cout;
        let kdim = cin * TAPS * TAPS;
        assert_eq!(w.len(), m * kdim);
        let mut u = vec![0.0; ELEMS * cin * m];
        for row in 0..m {
            for ci in 0..cin {
                // As a correlation over increasing input index: tap a' = 2 − a.
                let mut g = [[0.0; TAPS]; TAPS];
                for (a, ga) in g.iter_mut().enumerate() {
                    for (bb, gab) in ga.iter_mut().enumerate() {
                        *gab = w[row * kdim + (ci * TAPS + TAPS - 1 - a) * TAPS + TAPS - 1 - bb]
                            as f64;
                    }
                }
                let t = kernel_transform(&g);
                for (e, v) in t.iter().flatten().enumerate() {
                    u[(e * cin + ci) * m + row] = *v as f32;
                }
            }
        }
        Self {
            cin,
            cout,
            k,
            s,
            u,
            b: b.to_vec(),
        }
    }

    /// Runs the layer (bias and ReLU included) on `x`: output `h·s × w·s` with TensorFlow
    /// 'same' padding, handed over band by band so that it never leaves the cache (the whole
    /// 300×300×32 map is 11.5 MB). For each tile row, `emit(rows, y0, last)` gets the new
    /// output rows `y0 .. y0 + n` channels-last (`rows[(r·w·s + x)·cout + out]`, output row
    /// `y0 + r`), in order, `last` on the final band.
    pub(super) fn run(
        &self,
        x: &Tensor,
        scratch: &mut WinogradScratch,
        mut emit: impl FnMut(&[f32], usize, bool),
    ) {
        let (cin, cout, s) = (self.cin, self.cout, self.s);
        let (h, w) = (x.h, x.w);
        assert_eq!(x.c, cin);
        let (ho, wo) = (h * s, w * s);
        let pad_y = tf_same_padding(ho, self.k, s).1;
        let pad_x = tf_same_padding(wo, self.k, s).1;
        let x = &x.data;
        // Output o = q s + r − pad: the q range that reaches [0, len) in some phase r.
        let q_range = |len: usize, pad: usize| {
            let q0 = (pad + 1).saturating_sub(s).div_ceil(s);
            (q0, (len - 1 + pad) / s + 1)
        };
        let (qy0, qy1) = q_range(ho, pad_y);
        let (qx0, qx1) = q_range(wo, pad_x);
        let (ty_n, tx_n) = ((qy1 - qy0).div_ceil(2), (qx1 - qx0).div_ceil(2));
        // Correlation input X'[y'][x'] = x[y' + q0 − 2][x' + q0 − 2], zero outside.
        let (xh, xw) = (2 * ty_n + 2, 2 * tx_n + 2);
        let xs = &mut scratch.x;
        xs.clear();
        xs.resize(xh * xw * cin, 0.0);
        for yp in 0..xh {
            let Some(iy) = (yp + qy0).checked_sub(TAPS - 1).filter(|&iy| iy < h) else {
                continue;
            };
            for xp in 0..xw {
                let Some(ix) = (xp + qx0).checked_sub(TAPS - 1).filter(|&ix| ix < w) else {
                    continue;
                };
                for ci in 0..cin {
                    xs[(yp * xw + xp) * cin + ci] = x[(ci * h + iy) * w + ix];
                }
            }
        }
        let m = s * s * cout;
        scratch.v.resize(ELEMS * tx_n * cin, 0.0);
        scratch.m.resize(ELEMS * tx_n * m, 0.0);
        scratch.y.resize(4 * m, 0.0);
        // One tile row's outputs, channels-last: band row r = dy·s + ry is output row
        // (qy0 + 2ty)·s + r − pad_y.
        let band_rows = 2 * s;
        scratch.band.resize(band_rows * wo * cout, 0.0);
        for ty in 0..ty_n {
            input_transform(xs, xw, cin, ty, tx_n, &mut scratch.v);
            // mm[e][t][m] = Σ_in v[e][t][in] · u[e][in][m], the output channels (contiguous in
            // u and mm) as the GEMM's long side.
            for e in 0..ELEMS {
                sgemm(
                    (m, tx_n, cin),
                    (
                        &mut scratch.m[e * tx_n * m..][..tx_n * m],
                        Strides::cols_of(m),
                    ),
                    false,
                    (&self.u[e * cin * m..][..cin * m], Strides::cols_of(m)),
                    (
                        &scratch.v[e * tx_n * cin..][..tx_n * cin],
                        Strides::cols_of(cin),
                    ),
                );
            }
            for tx in 0..tx_n {
                output_transform(&scratch.m, tx_n, tx, m, &mut scratch.y);
                for (d, yd) in scratch.y.chunks_exact(m).enumerate() {
                    let qx = qx0 + 2 * tx + d % 2;
                    for (p, yp) in yd.chunks_exact(cout).enumerate() {
                        let Some(ox) = (qx * s + p % s).checked_sub(pad_x).filter(|&o| o < wo)
                        else {
                            continue;
                        };
                        let r = (d / 2) * s + p / s;
                        let dst = &mut scratch.band[(r * wo + ox) * cout..][..cout];
                        for ((o, v), b) in dst.iter_mut().zip(yp).zip(&self.b) {
                            *o = (v + b).max(0.0);
                        }
                    }
                }
            }
            let base = (qy0 + 2 * ty) * s;
            let r_lo = pad_y.saturating_sub(base).min(band_rows);
            let r_hi = (ho + pad_y).saturating_sub(base).min(band_rows);
            if r_hi <= r_lo {
                continue;
            }
            let y0 = base + r_lo - pad_y;
            let rows = &scratch.band[r_lo * wo * cout..r_hi * wo * cout];
            emit(rows, y0, y0 + r_hi - r_lo == ho);
        }
    }
}

/// `V = Bᵀ d B` for the 4×4 tiles of tile row `ty`, `Bᵀ = [[1, 0, −1, 0], [0, 1, 1, 0],
/// [0, −1, 1, 0], [0, 1, 0, −1]]`, into `v[e][tile][in]`; vectorised over the channels.
fn input_transform(xs: &[f32], xw: usize, cin: usize, ty: usize, tx_n: usize, v: &mut [f32]) {
    // Bᵀ applied to 4 samples.
    let bt = |d: [f32; TILE_IN]| [d[0] - d[2], d[1] + d[2], d[2] - d[1], d[1] - d[3]];
    let stride_e = tx_n * cin;
    for tx in 0..tx_n {
        let at = |r: usize, c: usize| &xs[((2 * ty + r) * xw + 2 * tx + c) * cin..][..cin];
        for ci in 0..cin {
            // Down each column c: t[c][ξ] = (Bᵀ d)[ξ][c]; then along each row ξ.
            let t: [[f32; TILE_IN]; TILE_IN] =
                std::array::from_fn(|c| bt(std::array::from_fn(|r| at(r, c)[ci])));
            for xi in 0..TILE_IN {
                let row = bt(std::array::from_fn(|c| t[c][xi]));
                for (nu, val) in row.into_iter().enumerate() {
                    v[(xi * TILE_IN + nu) * stride_e + tx * cin + ci] = val;
                }
            }
        }
    }
}

/// `Y = Aᵀ M A` for tile `tx`, `Aᵀ = [[1, 1, 1, 0], [0, 1, −1, −1]]`, from `mm[e][tile][m]`
/// into `y[dy·2 + dx][m]`; vectorised over the output channels.
fn output_transform(mm: &[f32], tx_n: usize, tx: usize, m: usize, y: &mut [f32]) {
    let e: [&[f32]; ELEMS] = std::array::from_fn(|e| &mm[(e * tx_n + tx) * m..][..m]);
    let (y0, rest) = y[..4 * m].split_at_mut(m);
    let (y1, rest) = rest.split_at_mut(m);
    let (y2, y3) = rest.split_at_mut(m);
    for i in 0..m {
        let v: [f32; ELEMS] = std::array::from_fn(|k| e[k][i]);
        // Rows: t0 = M₀ + M₁ + M₂, t1 = M₁ − M₂ − M₃ (each a row of 4).
        let t0: [f32; TILE_IN] = std::array::from_fn(|c| v[c] + v[4 + c] + v[8 + c]);
        let t1: [f32; TILE_IN] = std::array::from_fn(|c| v[4 + c] - v[8 + c] - v[12 + c]);
        y0[i] = t0[0] + t0[1] + t0[2];
        y1[i] = t0[1] - t0[2] - t0[3];
        y2[i] = t1[0] + t1[1] + t1[2];
        y3[i] = t1[1] - t1[2] - t1[3];
    }
}

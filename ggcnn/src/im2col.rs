//! The layers that run as im2col + one GEMM: conv3 and convt1 (convt1 split into its
//! sub-pixel phases), and the Keras kernel re-arrangements for them.

use crate::tensor::{sgemm, tf_same_padding, Strides, Tensor};

/// One convolution layer; weights rearranged to `[out][in][kh][kw]`, a row-major GEMM LHS.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    pub(crate) cin: usize,
    pub(crate) cout: usize,
    pub(crate) k: usize,
    pub(crate) s: usize,
    pub(crate) w: Vec<f32>,
    pub(crate) b: Vec<f32>,
}

/// One transposed-convolution layer. Output pixel o with `(o + pad) mod s = r` (its sub-pixel
/// phase r) receives only the kernel taps `r, r + s, r + 2s, …`; the weights are stored as one
/// stacked GEMM LHS `[(ry, rx, out)][(in, a, b)]` whose row block (ry, rx) holds tap
/// (ry + a s, rx + b s), zero where that lies outside the kernel.
#[derive(Debug, Clone)]
pub(crate) struct ConvT {
    pub(crate) cin: usize,
    pub(crate) cout: usize,
    pub(crate) k: usize,
    pub(crate) s: usize,
    /// Taps per phase and axis, `ceil(k / s)`.
    pub(crate) j: usize,
    pub(crate) w: Vec<f32>,
    pub(crate) b: Vec<f32>,
}

/// Keras Conv2D kernel `[kh][kw][in][out]` → GEMM LHS `[out][in][kh][kw]`.
pub(crate) fn conv_from_hwio(hwio: &[f32], cin: usize, cout: usize, k: usize) -> Vec<f32> {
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
pub(crate) fn stack_phases(
    hwoi: &[f32],
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
) -> (usize, Vec<f32>) {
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

/// Largest im2col block in floats (512 KiB): written once and read at once by the GEMM's
/// packing, it should not leave the L2 cache.
pub(crate) const COLS_TILE_FLOATS: usize = 1 << 17;

/// One im2col row segment: `dst[o] = src[o + off]` where that index is inside `src`, else 0
/// (the zero padding).
pub(crate) fn gather_row(dst: &mut [f32], src: &[f32], off: isize) {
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
pub(crate) fn conv2d_same(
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
pub(crate) fn bias_activation(t: &mut Tensor, bias: &[f32], relu: bool) {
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
pub(crate) fn conv2d_transpose_same(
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

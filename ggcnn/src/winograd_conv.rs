//! GG-CNN's first two convolutions (9×9 stride 3 on 1 channel, 5×5 stride 2 on 32) with
//! Winograd's F(4×4, 3×3), like the last transposed convolution (`winograd.rs`).
//!
//! A stride-s convolution reads, for output (oy, ox) and tap (kh, kw), the padded input at
//! (oy·s + kh, ox·s + kw): polyphase plane (kh mod s, kw mod s) at (oy + kh / s, ox + kw / s).
//! When `ceil(k / s) = 3` every plane contributes a stride-1 3×3 correlation (taps past the
//! kernel are zero), so the layer is one 3×3 correlation over `cin·s²` channels: 36 GEMMs per
//! group of tile rows instead of `k²·cin` multiplies per output (conv1 26 → 6.5 M, conv2
//! 32 → 11.5 M with the zero taps).

use crate::tensor::{tf_same_padding, Layout, Tensor};
use crate::winograd::{
    output_transform, products, store_kernel, zero_padded, InputTiles, ELEMS, OUT, TAPS,
};

/// Fewest tiles per GEMM (tile rows are grouped to reach it)...
const MIN_TILES: usize = 128;
/// ... unless their transformed inputs and products exceed this many floats (512 KiB).
const GROUP_FLOATS: usize = 1 << 17;

/// A stride-s convolution with `ceil(k / s) = 3`, its weights in the Winograd domain.
#[derive(Debug, Clone)]
pub(crate) struct WinogradConv {
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    /// `G g Gᵀ` of every (out, py, px, in) plane kernel, as 36 GEMM LHS `[e][(py, px, in)][out]`.
    u: Vec<f32>,
    b: Vec<f32>,
}

/// Scratch buffers of [`WinogradConv::run`], reused between frames.
#[derive(Debug, Clone, Default)]
pub(crate) struct WinogradConvScratch {
    /// The polyphase planes of the padded input, channels-last `[t][u][(py, px, in)]`.
    x: Vec<f32>,
    /// The input size `x`'s zero padding was laid out for (see [`zero_padded`]).
    padded_for: Option<(usize, usize)>,
    /// A group of tile rows' transformed input `[e][tile][(py, px, in)]`.
    v: Vec<f32>,
    /// Their products `[tile][e][out]`.
    m: Vec<f32>,
    /// One tile's 4×4 outputs `[dy·4 + dx][out]`.
    y: Vec<f32>,
}

impl WinogradConv {
    /// From weights `[out][in][kh][kw]` and biases. Panics unless `ceil(k / s) = 3`: only
    /// GG-CNN's fixed architecture calls it.
    pub(crate) fn new(
        w: &[f32],
        cin: usize,
        cout: usize,
        (k, s): (usize, usize),
        b: &[f32],
    ) -> Self {
        assert_eq!(
            k.div_ceil(s),
            TAPS,
            "Winograd F(4,3) needs 3×3 taps per plane"
        );
        assert_eq!(w.len(), cout * cin * k * k);
        let c2 = cin * s * s;
        let mut u = vec![0.0; ELEMS * c2 * cout];
        for co in 0..cout {
            for ci in 0..cin {
                for py in 0..s {
                    for px in 0..s {
                        let mut g = [[0.0; TAPS]; TAPS];
                        for (a, ga) in g.iter_mut().enumerate() {
                            for (bb, gab) in ga.iter_mut().enumerate() {
                                let (kh, kw) = (a * s + py, bb * s + px);
                                if kh < k && kw < k {
                                    *gab = w[((co * cin + ci) * k + kh) * k + kw] as f64;
                                }
                            }
                        }
                        let c = (py * s + px) * cin + ci;
                        store_kernel(&mut u, &g, (c, c2), (co, cout));
                    }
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

    /// Runs the layer (bias and ReLU included) with TensorFlow 'same' padding on `x`, whose
    /// data is **channels-last** (`x.data[(y·w + x)·c + ch]`; for one channel the same as
    /// planar), into `out`, planar or channels-last as `out_layout` says.
    pub(crate) fn run(
        &self,
        x: &Tensor,
        scratch: &mut WinogradConvScratch,
        out: &mut Tensor,
        out_layout: Layout,
    ) {
        let (cin, cout, k, s) = (self.cin, self.cout, self.k, self.s);
        assert_eq!(x.c, cin);
        let (ho, pad_y) = tf_same_padding(x.h, k, s);
        let (wo, pad_x) = tf_same_padding(x.w, k, s);
        let (ty_n, tx_n) = (ho.div_ceil(OUT), wo.div_ceil(OUT));
        let (xh, xw) = (OUT * ty_n + TAPS - 1, OUT * tx_n + TAPS - 1);
        let c2 = cin * s * s;
        // Plane (py, px) at (t, u) is x_pad[t·s + py][u·s + px]: all channels of one input
        // pixel, contiguous in both.
        let xs = zero_padded(
            &mut scratch.x,
            &mut scratch.padded_for,
            (x.h, x.w),
            xh * xw * c2,
        );
        for (iy, row) in x.data.chunks_exact(x.w * cin).enumerate() {
            let (t, py) = ((iy + pad_y) / s, (iy + pad_y) % s);
            if t >= xh {
                break;
            }
            let (mut u, mut px) = (pad_x / s, pad_x % s);
            for pixel in row.chunks_exact(cin) {
                if u >= xw {
                    break;
                }
                let dst = (t * xw + u) * c2 + (py * s + px) * cin;
                match pixel {
                    // One channel (conv1): a store, not a call to copy one value.
                    &[v] => xs[dst] = v,
                    _ => xs[dst..][..cin].copy_from_slice(pixel),
                }
                px += 1;
                if px == s {
                    (u, px) = (u + 1, 0);
                }
            }
        }
        out.c = cout;
        out.h = ho;
        out.w = wo;
        out.data.resize(cout * ho * wo, 0.0);
        // Several tile rows per GEMM when few channels make a row's GEMMs too small to pay for
        // their set-up, as long as the transformed tiles and products stay in the L2 cache.
        let tile_floats = ELEMS * (c2 + cout);
        let group = MIN_TILES
            .div_ceil(tx_n)
            .min(GROUP_FLOATS / (tile_floats * tx_n))
            .clamp(1, ty_n);
        scratch.v.resize(ELEMS * group * tx_n * c2, 0.0);
        scratch.m.resize(ELEMS * group * tx_n * cout, 0.0);
        scratch.y.resize(OUT * OUT * cout, 0.0);
        // The transforms are compiled for the best vector instructions the CPU has.
        let arch = pulp::Arch::new();
        for ty0 in (0..ty_n).step_by(group) {
            let rows = ty0..(ty0 + group).min(ty_n);
            let tiles = rows.len() * tx_n;
            arch.dispatch(InputTiles {
                xs,
                xw,
                cin: c2,
                rows: rows.clone(),
                tx_n,
                v: &mut scratch.v[..ELEMS * tiles * c2],
            });
            products(&self.u, &scratch.v, &mut scratch.m, (cout, tiles, c2));
            arch.dispatch(OutputPlanes {
                mm: &scratch.m,
                y: &mut scratch.y,
                out: &mut out.data,
                bias: &self.b,
                rows,
                tx_n,
                size: (ho, wo),
                layout: out_layout,
            });
        }
    }
}

/// A group of tile rows' output transforms, bias and ReLU into the output in its layout; a
/// `pulp` kernel.
struct OutputPlanes<'a> {
    mm: &'a [f32],
    y: &'a mut [f32],
    out: &'a mut [f32],
    bias: &'a [f32],
    rows: std::ops::Range<usize>,
    tx_n: usize,
    size: (usize, usize),
    layout: Layout,
}

impl pulp::WithSimd for OutputPlanes<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let (cout, (ho, wo)) = (self.bias.len(), self.size);
        for (tile, (ty, tx)) in self
            .rows
            .flat_map(|ty| (0..self.tx_n).map(move |tx| (ty, tx)))
            .enumerate()
        {
            output_transform(self.mm, tile, cout, self.y);
            for (d, yd) in self.y.chunks_exact(cout).enumerate() {
                let (oy, ox) = (OUT * ty + d / OUT, OUT * tx + d % OUT);
                if oy >= ho || ox >= wo {
                    continue;
                }
                match self.layout {
                    Layout::Planar => {
                        for (co, (v, b)) in yd.iter().zip(self.bias).enumerate() {
                            self.out[(co * ho + oy) * wo + ox] = (v + b).max(0.0);
                        }
                    }
                    Layout::ChannelsLast => {
                        let dst = &mut self.out[(oy * wo + ox) * cout..][..cout];
                        for ((o, v), b) in dst.iter_mut().zip(yd).zip(self.bias) {
                            *o = (v + b).max(0.0);
                        }
                    }
                }
            }
        }
    }
}

//! GG-CNN's last two transposed convolutions (convt3: 16 → 32 channels, 9×9 kernel, stride 3,
//! 300×300 output, 0.83 of the network's 1.05 GFLOP; convt2: 8 → 16, 5×5, stride 2) with
//! Winograd's minimal filtering F(4×4, 3×3) (Lavin & Gray, "Fast Algorithms for Convolutional
//! Neural Networks", CVPR 2016).
//!
//! Split into its s² sub-pixel phases (see `im2col::ConvT`), a stride-s transposed convolution
//! whose phases have 3×3 taps is one stride-1 3×3 correlation of the input with s²·cout output
//! channels. F(4×4, 3×3) computes each 4×4 block of that correlation from a 6×6 input tile with
//! 36 element-wise products per channel pair instead of 144: `Y = Aᵀ [(G g Gᵀ) ⊙ (Bᵀ d B)] A`.
//! The 36 products over all channel pairs are 36 GEMMs `[tiles × cin] · [cin × s²·cout]`, so
//! the multiply count drops 4× and the transforms are a few additions per value. (F(2×2, 3×3),
//! 2.25× fewer, had smaller rounding; with F(4×4) here and in conv1/conv2 the network stays
//! within 3×10⁻⁶ of TensorFlow on the reference cases.) The transforms run as `pulp` kernels,
//! compiled for the CPU's widest vectors (AVX-512 here) and picked at run time.
//!
//! Each tile's 4×4 outputs of every phase go (bias, ReLU) to their sub-pixel positions in a
//! channels-last band of one tile row (contiguous per phase), handed to the caller while it is
//! in cache: the whole 300×300×32 map (11.5 MB) is never written, the heads consume it band by
//! band.

use crate::tensor::{sgemm, tf_same_padding, Layout, Strides, Tensor};

/// Winograd F(4, 3) tile: 6 input samples per axis give 4 outputs of a 3-tap correlation.
pub(crate) const OUT: usize = 4;
pub(crate) const TAPS: usize = 3;
pub(crate) const TILE_IN: usize = OUT + TAPS - 1;
/// Element-wise products per tile and channel pair.
pub(crate) const ELEMS: usize = TILE_IN * TILE_IN;

/// A transposed convolution whose sub-pixel phases have 3×3 taps (`ceil(k / s) = 3`), with its
/// weights in the Winograd domain.
#[derive(Debug, Clone)]
pub(crate) struct WinogradConvT {
    cin: usize,
    cout: usize,
    k: usize,
    s: usize,
    /// `G g Gᵀ` for every (phase, out, in) as 36 GEMM left-hand sides `[e][in][(phase, out)]`.
    u: Vec<f32>,
    b: Vec<f32>,
}

/// Scratch buffers of [`WinogradConvT::run`], reused between frames.
#[derive(Debug, Clone, Default)]
pub(crate) struct WinogradScratch {
    /// The input, channels-last, zero-padded to whole tiles.
    x: Vec<f32>,
    /// The input size `x`'s zero padding was laid out for (see [`zero_padded`]).
    padded_for: Option<(usize, usize)>,
    /// One tile row of transformed input `[e][tile][in]`.
    v: Vec<f32>,
    /// One tile row of products `[tile][e][(phase, out)]`.
    m: Vec<f32>,
    /// One tile's 4×4 outputs `[dy·4 + dx][(phase, out)]`.
    y: Vec<f32>,
    /// One tile row's outputs, channels-last `[row][x][out]`.
    band: Vec<f32>,
}

/// A layer's padded-input buffer of `len` values, all zero unless it was last laid out for the
/// same input size `hw`: the layer then rewrites every value that came from the input, and the
/// padding it never writes is still zero — no clearing of the whole buffer per frame.
pub(crate) fn zero_padded<'a>(
    buf: &'a mut Vec<f32>,
    padded_for: &mut Option<(usize, usize)>,
    hw: (usize, usize),
    len: usize,
) -> &'a mut [f32] {
    if *padded_for != Some(hw) || buf.len() != len {
        buf.clear();
        buf.resize(len, 0.0);
        *padded_for = Some(hw);
    }
    buf
}

/// `G g Gᵀ` with Lavin & Gray's F(4, 3) `G` (interpolation points 0, ±1, ±2, ∞; in f64,
/// rounded once).
fn kernel_transform(g: &[[f64; TAPS]; TAPS]) -> [[f64; TILE_IN]; TILE_IN] {
    let gm = [
        [1.0 / 4.0, 0.0, 0.0],
        [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
        [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
        [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
        [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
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

/// Puts `G g Gᵀ` of one 3×3 kernel into 36 GEMM operands laid out `[e][r][c]` (`rows × cols`
/// each) at row `r`, column `c`.
pub(crate) fn store_kernel(
    u: &mut [f32],
    g: &[[f64; TAPS]; TAPS],
    (r, rows): (usize, usize),
    (c, cols): (usize, usize),
) {
    for (e, v) in kernel_transform(g).iter().flatten().enumerate() {
        u[(e * rows + r) * cols + c] = *v as f32;
    }
}

impl WinogradConvT {
    /// From the phase-stacked GEMM LHS `[(ry, rx, out)][(in, a, b)]` of `im2col::ConvT` (tap
    /// (ry + a s, rx + b s) of phase (ry, rx) multiplies input `q − a`, `q − b`). Panics unless
    /// the phases have 3×3 taps: only GG-CNN's fixed architecture calls it.
    pub(crate) fn from_stacked(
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
            "Winograd F(4,3) needs 3×3 taps per phase"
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
                store_kernel(&mut u, &g, (ci, cin), (row, m));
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

    /// Output channels.
    pub(crate) fn cout(&self) -> usize {
        self.cout
    }

    /// Stride (the output is `s` times the input's size).
    pub(crate) fn s(&self) -> usize {
        self.s
    }

    /// Runs the layer (bias and ReLU included) on `x`, whose data lies as `layout` says:
    /// output `h·s × w·s` with TensorFlow 'same' padding, handed over band by band so that it
    /// never leaves the cache (the whole 300×300×32 map is 11.5 MB). For each tile row,
    /// `emit(rows, y0, last)` gets the new output rows `y0 .. y0 + n` channels-last
    /// (`rows[(r·w·s + x)·cout + out]`, output row `y0 + r`), in order, `last` on the final band.
    pub(crate) fn run(
        &self,
        x: &Tensor,
        layout: Layout,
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
        let (ty_n, tx_n) = ((qy1 - qy0).div_ceil(OUT), (qx1 - qx0).div_ceil(OUT));
        // Correlation input X'[y'][x'] = x[y' + q0 − 2][x' + q0 − 2], zero outside.
        let (xh, xw) = (OUT * ty_n + TAPS - 1, OUT * tx_n + TAPS - 1);
        let xs = zero_padded(
            &mut scratch.x,
            &mut scratch.padded_for,
            (h, w),
            xh * xw * cin,
        );
        // Columns x' whose input column x' + q0 − 2 lies in [0, w): one run per row.
        let xp0 = (TAPS - 1).saturating_sub(qx0);
        let xp1 = (w + TAPS - 1).saturating_sub(qx0).min(xw);
        let ix0 = xp0 + qx0 - (TAPS - 1);
        for yp in 0..xh {
            let Some(iy) = (yp + qy0).checked_sub(TAPS - 1).filter(|&iy| iy < h) else {
                continue;
            };
            if xp1 <= xp0 {
                continue;
            }
            let dst = &mut xs[(yp * xw + xp0) * cin..(yp * xw + xp1) * cin];
            match layout {
                Layout::ChannelsLast => {
                    dst.copy_from_slice(&x[(iy * w + ix0) * cin..][..(xp1 - xp0) * cin]);
                }
                Layout::Planar => {
                    for (j, px) in dst.chunks_exact_mut(cin).enumerate() {
                        for (ci, v) in px.iter_mut().enumerate() {
                            *v = x[(ci * h + iy) * w + ix0 + j];
                        }
                    }
                }
            }
        }
        let m = s * s * cout;
        scratch.v.resize(ELEMS * tx_n * cin, 0.0);
        scratch.m.resize(ELEMS * tx_n * m, 0.0);
        scratch.y.resize(OUT * OUT * m, 0.0);
        // One tile row's outputs, channels-last: band row r = dy·s + ry is output row
        // (qy0 + OUT·ty)·s + r − pad_y.
        let band_rows = OUT * s;
        scratch.band.resize(band_rows * wo * cout, 0.0);
        // The transforms are compiled for the best vector instructions the CPU has.
        let arch = pulp::Arch::new();
        for ty in 0..ty_n {
            arch.dispatch(InputTiles {
                xs,
                xw,
                cin,
                rows: ty..ty + 1,
                tx_n,
                v: &mut scratch.v,
            });
            products(&self.u, &scratch.v, &mut scratch.m, (m, tx_n, cin));
            arch.dispatch(OutputTiles {
                mm: &scratch.m,
                y: &mut scratch.y,
                band: &mut scratch.band,
                bias: &self.b,
                s,
                tx_n,
                qx0,
                pad_x,
                wo,
            });
            let base = (qy0 + OUT * ty) * s;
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

/// The 36 element-wise products of one tile row's `tiles` tiles as GEMMs,
/// `mm[tile][e][m] = Σ_in v[e][tile][in] · u[e][in][m]`, the output channels (contiguous in u
/// and mm) as the GEMM's long side.
pub(crate) fn products(
    u: &[f32],
    v: &[f32],
    mm: &mut [f32],
    (m, tiles, cin): (usize, usize, usize),
) {
    for e in 0..ELEMS {
        sgemm(
            (m, tiles, cin),
            (&mut mm[e * m..], Strides::cols_of(ELEMS * m)),
            (&u[e * cin * m..][..cin * m], Strides::cols_of(m)),
            (&v[e * tiles * cin..][..tiles * cin], Strides::cols_of(cin)),
        );
    }
}

/// The input transforms (`input_transform`) of tile rows `rows`, `tx_n` tiles each, as a `pulp`
/// kernel: compiled for the widest vectors the CPU has.
pub(crate) struct InputTiles<'a> {
    pub(crate) xs: &'a [f32],
    pub(crate) xw: usize,
    pub(crate) cin: usize,
    pub(crate) rows: std::ops::Range<usize>,
    pub(crate) tx_n: usize,
    pub(crate) v: &'a mut [f32],
}

impl pulp::WithSimd for InputTiles<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let tiles = self.rows.len() * self.tx_n;
        for (i, ty) in self.rows.enumerate() {
            for tx in 0..self.tx_n {
                let tile = (i * self.tx_n + tx, tiles);
                input_transform(self.xs, (self.xw, self.cin), (ty, tx), tile, self.v);
            }
        }
    }
}

/// A tile row's output transforms from `mm[tile][e][(phase, out)]`, each tile's outputs
/// (bias, ReLU) scattered to their pixels in the channels-last band; a `pulp` kernel like
/// [`InputTiles`].
struct OutputTiles<'a> {
    mm: &'a [f32],
    y: &'a mut [f32],
    band: &'a mut [f32],
    bias: &'a [f32],
    s: usize,
    tx_n: usize,
    qx0: usize,
    pad_x: usize,
    wo: usize,
}

impl pulp::WithSimd for OutputTiles<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let (s, cout) = (self.s, self.bias.len());
        let m = s * s * cout;
        for tx in 0..self.tx_n {
            output_transform(self.mm, tx, m, self.y);
            for (d, yd) in self.y.chunks_exact(m).enumerate() {
                let qx = self.qx0 + OUT * tx + d % OUT;
                for (p, yp) in yd.chunks_exact(cout).enumerate() {
                    let Some(ox) = (qx * s + p % s)
                        .checked_sub(self.pad_x)
                        .filter(|&o| o < self.wo)
                    else {
                        continue;
                    };
                    let r = (d / OUT) * s + p / s;
                    let dst = &mut self.band[(r * self.wo + ox) * cout..][..cout];
                    for ((o, v), b) in dst.iter_mut().zip(yp).zip(self.bias) {
                        *o = (v + b).max(0.0);
                    }
                }
            }
        }
    }
}

/// `L` lanes of one transform value — a block of channels — so that each transform is written
/// once and runs vectorised across the channels.
#[derive(Clone, Copy)]
struct Lanes<const L: usize>([f32; L]);

impl<const L: usize> Lanes<L> {
    #[inline(always)]
    fn load(src: &[f32]) -> Self {
        let mut v = [0.0; L];
        v.copy_from_slice(&src[..L]);
        Self(v)
    }
}

impl<const L: usize> std::ops::Add for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn add(mut self, o: Self) -> Self {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a += b;
        }
        self
    }
}

impl<const L: usize> std::ops::Sub for Lanes<L> {
    type Output = Self;
    #[inline(always)]
    fn sub(mut self, o: Self) -> Self {
        for (a, b) in self.0.iter_mut().zip(o.0) {
            *a -= b;
        }
        self
    }
}

impl<const L: usize> std::ops::Mul<Lanes<L>> for f32 {
    type Output = Lanes<L>;
    #[inline(always)]
    fn mul(self, mut o: Lanes<L>) -> Lanes<L> {
        for a in &mut o.0 {
            *a *= self;
        }
        o
    }
}

/// Channels per vector block of the transforms (one AVX-512 register).
const BLOCK: usize = 16;

/// Lavin & Gray's F(4, 3) `Bᵀ` applied to 6 samples.
#[inline(always)]
fn bt<const L: usize>(d: [Lanes<L>; TILE_IN]) -> [Lanes<L>; TILE_IN] {
    [
        4.0 * d[0] - 5.0 * d[2] + d[4],
        d[3] + d[4] - 4.0 * (d[1] + d[2]),
        4.0 * (d[1] - d[2]) - d[3] + d[4],
        2.0 * (d[3] - d[1]) - d[2] + d[4],
        2.0 * (d[1] - d[3]) - d[2] + d[4],
        4.0 * d[1] - 5.0 * d[3] + d[5],
    ]
}

/// F(4, 3)'s `Aᵀ = [[1, 1, 1, 1, 1, 0], [0, 1, −1, 2, −2, 0], [0, 1, 1, 4, 4, 0],
/// [0, 1, −1, 8, −8, 1]]` applied to 6 products.
#[inline(always)]
fn at<const L: usize>(v: [Lanes<L>; TILE_IN]) -> [Lanes<L>; OUT] {
    let (a, b) = (v[1] + v[2], v[1] - v[2]);
    let (c, d) = (v[3] + v[4], v[3] - v[4]);
    [v[0] + a + c, b + 2.0 * d, a + 4.0 * c, b + 8.0 * d + v[5]]
}

/// `V = Bᵀ d B` for the 6×6 tile (ty, tx) of `xs[(y·xw + x)·in + c]`, into `v[e][tile][in]` as
/// tile `tile.0` of `tile.1`.
#[inline(always)]
fn input_transform(
    xs: &[f32],
    (xw, cin): (usize, usize),
    (ty, tx): (usize, usize),
    (tile, tiles): (usize, usize),
    v: &mut [f32],
) {
    let geometry = (xw, cin, tiles * cin, tile * cin);
    let mut ci = 0;
    while ci < cin {
        ci += match cin - ci {
            r if r >= BLOCK => input_block::<BLOCK>(xs, geometry, (ty, tx, ci), v),
            r if r >= BLOCK / 2 => input_block::<{ BLOCK / 2 }>(xs, geometry, (ty, tx, ci), v),
            _ => input_block::<1>(xs, geometry, (ty, tx, ci), v),
        };
    }
}

/// [`input_transform`] for input channels `ci .. ci + L`; returns `L`.
#[inline(always)]
fn input_block<const L: usize>(
    xs: &[f32],
    (xw, cin, stride_e, at_tile): (usize, usize, usize, usize),
    (ty, tx, ci): (usize, usize, usize),
    v: &mut [f32],
) -> usize {
    let at = |r: usize, c: usize| {
        Lanes::<L>::load(&xs[((OUT * ty + r) * xw + OUT * tx + c) * cin + ci..])
    };
    // Down each column c: t[c][ξ] = (Bᵀ d)[ξ][c]; then along each row ξ.
    let mut t = [[Lanes([0.0; L]); TILE_IN]; TILE_IN];
    for (c, tc) in t.iter_mut().enumerate() {
        *tc = bt([at(0, c), at(1, c), at(2, c), at(3, c), at(4, c), at(5, c)]);
    }
    for xi in 0..TILE_IN {
        let row = bt([t[0][xi], t[1][xi], t[2][xi], t[3][xi], t[4][xi], t[5][xi]]);
        for (nu, val) in row.into_iter().enumerate() {
            v[(xi * TILE_IN + nu) * stride_e + at_tile + ci..][..L].copy_from_slice(&val.0);
        }
    }
    L
}

/// `Y = Aᵀ M A` for tile `tile`, from `mm[tile][e][m]` into `y[dy·4 + dx][m]`.
#[inline(always)]
pub(crate) fn output_transform(mm: &[f32], tile: usize, m: usize, y: &mut [f32]) {
    let mut i = 0;
    while i < m {
        i += match m - i {
            r if r >= BLOCK => output_block::<BLOCK>(mm, (tile, m), i, y),
            r if r >= BLOCK / 2 => output_block::<{ BLOCK / 2 }>(mm, (tile, m), i, y),
            _ => output_block::<1>(mm, (tile, m), i, y),
        };
    }
}

/// [`output_transform`] for outputs `i .. i + L`; returns `L`.
#[inline(always)]
fn output_block<const L: usize>(
    mm: &[f32],
    (tile, m): (usize, usize),
    i: usize,
    y: &mut [f32],
) -> usize {
    let ld = |e: usize| Lanes::<L>::load(&mm[(tile * ELEMS + e) * m + i..]);
    // Down each column, then along each of the 4 rows.
    let mut t = [[Lanes([0.0; L]); OUT]; TILE_IN];
    for (c, tc) in t.iter_mut().enumerate() {
        *tc = at([
            ld(c),
            ld(6 + c),
            ld(12 + c),
            ld(18 + c),
            ld(24 + c),
            ld(30 + c),
        ]);
    }
    for dy in 0..OUT {
        let row = at([t[0][dy], t[1][dy], t[2][dy], t[3][dy], t[4][dy], t[5][dy]]);
        for (dx, val) in row.into_iter().enumerate() {
            y[(dy * OUT + dx) * m + i..][..L].copy_from_slice(&val.0);
        }
    }
    L
}

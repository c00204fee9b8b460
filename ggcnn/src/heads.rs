//! GG-CNN's four linear 2×2 heads (pos, cos, sin, width) on the channels-last bands that the
//! last transposed convolution hands over. TensorFlow 'same' padding with stride 1 puts the
//! whole padding at the end: output (y, x) reads inputs (y ..= y + 1, x ..= x + 1), zeros
//! past the bottom and right edges.
//!
//! Each pixel's channels go through one `[in × 16]` product to its 16 contributions (4 taps ×
//! 4 heads; a small FMA kernel reading the band in place, as the Winograd output left it —
//! faster here than a GEMM, which first packs the band), then every output adds the four taps
//! of its 2×2 window: the 32-channel map is never made planar.

/// pos, cos, sin, width.
pub(crate) const HEADS: usize = 4;
/// The 2×2 kernel's taps, `kh·2 + kw`.
const TAPS: usize = 4;
/// Contributions per pixel, `tap·HEADS + head`.
const LANES: usize = TAPS * HEADS;

/// The four heads' weights as one per-pixel product.
#[derive(Debug, Clone)]
pub(crate) struct Heads {
    cin: usize,
    /// `[in][tap·HEADS + head]`.
    w: Vec<f32>,
    b: [f32; HEADS],
}

/// Scratch of [`Heads::band`], carried from one band to the next.
#[derive(Debug, Clone, Default)]
pub(crate) struct HeadsScratch {
    /// The band's contributions `[row][x][tap·HEADS + head]`; row 0 is the previous band's
    /// last row.
    p: Vec<f32>,
    /// Rows of `p` in use.
    rows: usize,
}

impl Heads {
    /// From the heads' kernels `[head][in][kh][kw]` and biases.
    pub(crate) fn new(w_oikk: &[f32], cin: usize, b: [f32; HEADS]) -> Self {
        assert_eq!(w_oikk.len(), HEADS * cin * TAPS);
        let mut w = vec![0.0; cin * LANES];
        for h in 0..HEADS {
            for c in 0..cin {
                for t in 0..TAPS {
                    w[c * LANES + t * HEADS + h] = w_oikk[(h * cin + c) * TAPS + t];
                }
            }
        }
        Self { cin, w, b }
    }

    /// Takes input rows `y0 .. y0 + n` of a map `width` wide, channels-last
    /// (`rows[(r·width + x)·in + c]`), bands in order from `y0 = 0`, and writes every output
    /// row whose window is complete into `out` (4 row-major planes `width` wide): rows
    /// `y0 − 1 .. y0 + n − 1`, and on the `last` band its final row too.
    pub(crate) fn band(
        &self,
        rows: &[f32],
        width: usize,
        (y0, last): (usize, bool),
        scratch: &mut HeadsScratch,
        out: &mut [&mut Vec<f32>; HEADS],
    ) {
        let n = rows.len() / (width * self.cin);
        assert_eq!(rows.len(), n * width * self.cin);
        let stride = width * LANES;
        let p = &mut scratch.p;
        if y0 > 0 {
            p.copy_within((scratch.rows - 1) * stride..scratch.rows * stride, 0);
        }
        scratch.rows = n + 1;
        p.resize(scratch.rows * stride, 0.0);
        let arch = pulp::Arch::new();
        arch.dispatch(Products {
            rows,
            w: &self.w,
            cin: self.cin,
            p: &mut p[stride..],
        });
        arch.dispatch(Combine {
            p,
            b: self.b,
            width,
            rows: usize::from(y0 == 0)..if last { n + 1 } else { n },
            n,
            y0,
            out,
        });
    }
}

/// Every pixel's 16 contributions, `p[x][lane] = Σ_in rows[x][in] · w[in][lane]`, with the
/// weight rows broadcast against blocks of pixels read in place (no packing); a `pulp` kernel,
/// fused multiply-adds where the CPU has them.
struct Products<'a> {
    rows: &'a [f32],
    w: &'a [f32],
    cin: usize,
    p: &'a mut [f32],
}

impl pulp::WithSimd for Products<'_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(mut self, simd: S) {
        // Pixels per block: as many accumulators as the vector registers hold beside the
        // weight row (32 with AVX-512, 16 with AVX2), to keep both FMA units busy.
        match S::F32_LANES {
            16.. => products_blocks::<S, 12>(simd, &mut self),
            8 => products_blocks::<S, 6>(simd, &mut self),
            _ => products_blocks::<S, 1>(simd, &mut self),
        }
    }
}

/// [`Products`] in blocks of `N` pixels, the remainder one by one.
#[inline(always)]
fn products_blocks<S: pulp::Simd, const N: usize>(simd: S, k: &mut Products<'_>) {
    let pixels = k.rows.len() / k.cin;
    let full = pixels / N * N;
    for p0 in (0..full).step_by(N) {
        products_block::<S, N>(simd, k, p0);
    }
    for p0 in full..pixels {
        products_block::<S, 1>(simd, k, p0);
    }
}

/// [`Products`] for pixels `p0 .. p0 + N`.
#[inline(always)]
fn products_block<S: pulp::Simd, const N: usize>(simd: S, k: &mut Products<'_>, p0: usize) {
    // Vectors per pixel's 16 lanes (1 with AVX-512, 2 with AVX2, 16 scalars otherwise).
    assert!(S::F32_LANES <= LANES && LANES.is_multiple_of(S::F32_LANES));
    let nv = LANES / S::F32_LANES;
    let zero = simd.splat_f32s(0.0);
    let mut acc = [[zero; LANES]; N];
    let cin = k.cin;
    let x: [&[f32]; N] = std::array::from_fn(|j| &k.rows[(p0 + j) * cin..][..cin]);
    let w = &k.w[..cin * LANES];
    for c in 0..cin {
        let w = S::as_simd_f32s(&w[c * LANES..][..LANES]).0;
        for (acc, x) in acc.iter_mut().zip(&x) {
            let xv = simd.splat_f32s(x[c]);
            for (a, w) in acc[..nv].iter_mut().zip(w) {
                *a = simd.mul_add_e_f32s(xv, *w, *a);
            }
        }
    }
    let p = &mut k.p[p0 * LANES..][..N * LANES];
    for (dst, acc) in p.chunks_exact_mut(LANES).zip(&acc) {
        S::as_mut_simd_f32s(dst).0.copy_from_slice(&acc[..nv]);
    }
}

/// Each output adds the four taps of its window from the band's contributions; a `pulp`
/// kernel, compiled for the CPU's widest vectors.
struct Combine<'a, 'o> {
    p: &'a [f32],
    b: [f32; HEADS],
    width: usize,
    /// Band rows r whose output row `y0 + r − 1` is complete; row `n` has no row below it.
    rows: std::ops::Range<usize>,
    n: usize,
    y0: usize,
    out: &'a mut [&'o mut Vec<f32>; HEADS],
}

impl pulp::WithSimd for Combine<'_, '_> {
    type Output = ();
    #[inline(always)]
    fn with_simd<S: pulp::Simd>(self, _: S) {
        let (w, stride) = (self.width, self.width * LANES);
        // Tap t of every head at pixel x of `row`.
        let tap = |row: &[f32], x: usize, t: usize| -> [f32; HEADS] {
            let v = &row[x * LANES + t * HEADS..][..HEADS];
            [v[0], v[1], v[2], v[3]]
        };
        let add =
            |a: [f32; HEADS], b: [f32; HEADS]| [a[0] + b[0], a[1] + b[1], a[2] + b[2], a[3] + b[3]];
        for r in self.rows {
            let y = self.y0 + r - 1;
            let top = &self.p[r * stride..][..stride];
            let below = (r < self.n).then(|| &self.p[(r + 1) * stride..][..stride]);
            let [o0, o1, o2, o3] = &mut *self.out;
            let (o0, o1) = (&mut o0[y * w..][..w], &mut o1[y * w..][..w]);
            let (o2, o3) = (&mut o2[y * w..][..w], &mut o3[y * w..][..w]);
            for x in 0..w {
                let mut acc = add(self.b, tap(top, x, 0));
                if x + 1 < w {
                    acc = add(acc, tap(top, x + 1, 1));
                }
                if let Some(below) = below {
                    acc = add(acc, tap(below, x, 2));
                    if x + 1 < w {
                        acc = add(acc, tap(below, x + 1, 3));
                    }
                }
                (o0[x], o1[x], o2[x], o3[x]) = (acc[0], acc[1], acc[2], acc[3]);
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use pulp::Simd;

    /// The product kernel on every instruction set this CPU has (their block sizes and vector
    /// counts differ) against a plain f64 sum, on a pixel count no block size divides.
    #[test]
    fn products_agree_on_every_instruction_set() {
        let (cin, pixels) = (32, 37);
        let value = |i: usize| ((i * 7919 % 1000) as f32 / 500.0) - 1.0;
        let rows: Vec<f32> = (0..pixels * cin).map(value).collect();
        let w: Vec<f32> = (0..cin * LANES).map(|i| value(i + 13)).collect();
        let want: Vec<f64> = (0..pixels * LANES)
            .map(|i| {
                let (p, l) = (i / LANES, i % LANES);
                (0..cin)
                    .map(|c| rows[p * cin + c] as f64 * w[c * LANES + l] as f64)
                    .sum()
            })
            .collect();
        let check = |name: &str, run: &dyn Fn(Products)| {
            let mut p = vec![f32::NAN; pixels * LANES];
            run(Products {
                rows: &rows,
                w: &w,
                cin,
                p: &mut p,
            });
            assert!(
                p.iter().all(|v| v.is_finite()),
                "{name}: pixels left unwritten"
            );
            let err = p
                .iter()
                .zip(&want)
                .map(|(a, b)| (*a as f64 - b).abs())
                .fold(0.0, f64::max);
            assert!(err < 1e-5, "{name}: max error {err}");
        };
        check("scalar", &|k| Simd::vectorize(pulp::Scalar::new(), k));
        if let Some(simd) = pulp::x86::V3::try_new() {
            check("AVX2", &|k| Simd::vectorize(simd, k));
        }
        if let Some(simd) = pulp::x86::V4::try_new() {
            check("AVX-512", &|k| Simd::vectorize(simd, k));
        }
    }
}

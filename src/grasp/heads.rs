//! GG-CNN's four linear 2×2 heads (pos, cos, sin, width) on the channels-last bands that the
//! last transposed convolution hands over. TensorFlow 'same' padding with stride 1 puts the
//! whole padding at the end: output (y, x) reads inputs (y ..= y + 1, x ..= x + 1), zeros
//! past the bottom and right edges.
//!
//! Each pixel's channels go through one `[in × 16]` product to its 16 contributions (4 taps ×
//! 4 heads; one GEMM per band, reading the band as the Winograd output left it), then every
//! output adds the four taps of its 2×2 window: the 32-channel map is never made planar.

use super::ggcnn::{sgemm, Strides};

/// pos, cos, sin, width.
pub(super) const HEADS: usize = 4;
/// The 2×2 kernel's taps, `kh·2 + kw`.
const TAPS: usize = 4;
/// Contributions per pixel, `tap·HEADS + head`.
const LANES: usize = TAPS * HEADS;

/// The four heads' weights as one per-pixel product.
#[derive(Debug, Clone)]
pub(super) struct Heads {
    cin: usize,
    /// `[in][tap·HEADS + head]`.
    w: Vec<f32>,
    b: [f32; HEADS],
}

/// Scratch of [`Heads::band`], carried from one band to the next.
#[derive(Debug, Clone, Default)]
pub(super) struct HeadsScratch {
    /// The band's contributions `[row][x][tap·HEADS + head]`; row 0 is the previous band's
    /// last row.
    p: Vec<f32>,
    /// Rows of `p` in use.
    rows: usize,
}

impl Heads {
    /// From the heads' kernels `[head][in][kh][kw]` and biases.
    pub(super) fn new(w_oikk: &[f32], cin: usize, b: [f32; HEADS]) -> Self {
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
    pub(super) fn band(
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
        sgemm(
            (n * width, LANES, self.cin),
            (&mut p[stride..], Strides::rows_of(LANES)),
            false,
            (rows, Strides::rows_of(self.cin)),
            (&self.w, Strides::rows_of(LANES)),
        );
        pulp::Arch::new().dispatch(Combine {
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

//! Procedural, seeded surface textures with mipmaps.
//!
//! SIFT needs real structure at every scale the camera sees: at Handover (25 cm) a pixel covers
//! ~0.4 mm of the surface, at the grasp pose (~7 cm) ~0.11 mm. The generators therefore layer
//! large shapes, centimetre marks and millimetre glyphs, and the renderer picks the mip level
//! from each pixel's footprint so that distant views are filtered rather than aliased.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// What a face is printed with.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub enum TextureStyle {
    /// Packaging print: colour fields, shapes, logo-like marks and lines of text.
    Print,
    /// A label: bands of colour with text rows and bar-code like stripes.
    Stripes,
    /// Dense text-like glyphs on a light ground (a page, a leaflet).
    Glyphs,
    /// A "photo": multi-octave coloured noise with a few objects drawn into it.
    Photo,
    /// Nearly uniform surface: a faint smooth shading only. Deliberately poor for features.
    Plain,
    /// Table top: low-contrast wood-like grain.
    Wood,
}

/// One mip level. The texels are stored as little-endian RGBX words in rows of `w + 1` with
/// one more row: the extra column and row repeat the last ones, so the bilinear footprint of
/// any coordinate in range is two 64-bit loads of adjacent texels, without edge tests.
#[derive(Debug, Clone)]
struct Level {
    w: usize,
    texels: Vec<u32>,
    /// Texels of this level per metre of surface.
    texels_per_m: f64,
    /// The last column and row, `w − 1` and `h − 1`.
    max_x: f64,
    max_y: f64,
}

impl Level {
    fn new(w: usize, h: usize, rgb: &[[u8; 3]], texels_per_m: f64) -> Self {
        let stride = w + 1;
        let mut texels = Vec::with_capacity(stride * (h + 1));
        for row in rgb.chunks_exact(w).chain(rgb.chunks_exact(w).last()) {
            texels.extend(
                row.iter()
                    .map(|&[r, g, b]| u32::from_le_bytes([r, g, b, 0])),
            );
            texels.push(texels[texels.len() - 1]);
        }
        Self {
            w,
            texels,
            texels_per_m,
            max_x: (w - 1) as f64,
            max_y: (h - 1) as f64,
        }
    }

    /// Row stride of `texels`.
    fn stride(&self) -> usize {
        self.w + 1
    }

    /// The level's texels row by row, without the padding.
    #[cfg(test)]
    fn rgb(&self) -> impl Iterator<Item = [u8; 3]> + '_ {
        self.texels
            .chunks_exact(self.stride())
            .take(self.texels.len() / self.stride() - 1)
            .flat_map(|row| {
                row[..self.w].iter().map(|t| {
                    let [r, g, b, _] = t.to_le_bytes();
                    [r, g, b]
                })
            })
    }
}

/// Where a trilinear sample reads: `level` blended towards the next by `frac`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MipLevel {
    level: usize,
    frac: f32,
}

impl MipLevel {
    /// The base level alone: what a footprint of at most one texel reads.
    pub const BASE: MipLevel = MipLevel {
        level: 0,
        frac: 0.0,
    };
}

/// A texture over a rectangle of the surface, `width_m` × `height_m`, with its mip chain.
#[derive(Debug, Clone)]
pub struct Texture {
    /// The mip chain, base level first; never empty.
    levels: Vec<Level>,
}

impl Texture {
    /// Build from a base level; the chain is made by 2×2 box filtering.
    pub fn from_rgb(w: usize, h: usize, rgb: Vec<[u8; 3]>, texels_per_m: f64) -> Self {
        assert_eq!(rgb.len(), w * h, "texture buffer does not match its size");
        let mut levels = vec![Level::new(w, h, &rgb, texels_per_m)];
        let (mut w, mut h, mut rgb) = (w, h, rgb);
        while w > 1 || h > 1 {
            let (nw, nh) = ((w / 2).max(1), (h / 2).max(1));
            let mut out = Vec::with_capacity(nw * nh);
            for y in 0..nh {
                for x in 0..nw {
                    let mut acc = [0u32; 3];
                    for (dx, dy) in [(0, 0), (1, 0), (0, 1), (1, 1)] {
                        let sx = (2 * x + dx).min(w - 1);
                        let sy = (2 * y + dy).min(h - 1);
                        let p = rgb[sy * w + sx];
                        for c in 0..3 {
                            acc[c] += p[c] as u32;
                        }
                    }
                    out.push([
                        ((acc[0] + 2) / 4) as u8,
                        ((acc[1] + 2) / 4) as u8,
                        ((acc[2] + 2) / 4) as u8,
                    ]);
                }
            }
            let texels_per_m = texels_per_m / (1u64 << levels.len()) as f64;
            levels.push(Level::new(nw, nh, &out, texels_per_m));
            (w, h, rgb) = (nw, nh, out);
        }
        Self { levels }
    }

    /// Trilinear sample at surface coordinates `(s_m, t_m)` from the texture's top-left corner,
    /// for a pixel whose footprint on the surface is `footprint_m` wide. Returns linear RGB in
    /// [0, 1].
    pub fn sample(&self, s_m: f64, t_m: f64, footprint_m: f64) -> [f32; 3] {
        self.sample_at(s_m, t_m, self.mip_level(footprint_m))
    }

    /// The mip level [`Texture::sample`] reads for a footprint `footprint_m` wide.
    pub fn mip_level(&self, footprint_m: f64) -> MipLevel {
        let texels = (footprint_m * self.texels_per_m()).max(1.0);
        // A footprint of at most one texel reads the base level: log2(1) = 0 without libm.
        let lod = if texels == 1.0 {
            0.0
        } else {
            (texels.log2() as f32).min((self.levels.len() - 1) as f32)
        };
        // lod ≥ 0, so truncation is the floor (and needs no libm call).
        let level = lod as usize;
        MipLevel {
            level,
            frac: lod - level as f32,
        }
    }

    /// [`Texture::sample`] with its mip level found beforehand.
    pub fn sample_at(&self, s_m: f64, t_m: f64, mip: MipLevel) -> [f32; 3] {
        let MipLevel { level, frac } = mip;
        let a = self.bilinear(level, s_m, t_m);
        if frac <= 1e-3 || level + 1 >= self.levels.len() {
            return [a[0], a[1], a[2]];
        }
        let b = self.bilinear(level + 1, s_m, t_m);
        let c: [f32; 4] = std::array::from_fn(|k| a[k] + (b[k] - a[k]) * frac);
        [c[0], c[1], c[2]]
    }

    /// Texels per metre of the base level.
    pub fn texels_per_m(&self) -> f64 {
        self.levels[0].texels_per_m
    }

    fn bilinear(&self, level: usize, s_m: f64, t_m: f64) -> [f32; 4] {
        let lv = &self.levels[level];
        let scale = lv.texels_per_m;
        let x = (s_m * scale - 0.5).clamp(0.0, lv.max_x);
        let y = (t_m * scale - 0.5).clamp(0.0, lv.max_y);
        // In [0, size − 1] after the clamp, so truncation to i32 is the floor.
        let (x0, y0) = (x as i32, y as i32);
        let (fx, fy) = ((x - x0 as f64) as f32, (y - y0 as f64) as f32);
        // Texels (x0, y0), (x0 + 1, y0) and the pair below; on the last column / row the
        // padding repeats it, which its zero weight ignores either way.
        let i = y0 as usize * lv.stride() + x0 as usize;
        let pair = |i: usize| {
            let [a, b]: [u32; 2] = lv.texels[i..i + 2].try_into().unwrap();
            u64::from(a) | u64::from(b) << 32
        };
        lerp_texels(pair(i), pair(i + lv.stride()), fx, fy)
    }
}

/// Bilinear blend of the RGBX texel pairs `top` = (p00, p10) and `bottom` = (p01, p11), each
/// packed as two little-endian words, at fractions (fx, fy); in [0, 1]. Per channel
/// `(top + (bottom − top) · fy) / 255` with `top = p00 + (p10 − p00) · fx`: the SSE2 form does
/// the same IEEE operations four channels at a time, so both give the same bits.
#[cfg(target_arch = "x86_64")]
fn lerp_texels(top: u64, bottom: u64, fx: f32, fy: f32) -> [f32; 4] {
    use std::arch::x86_64::*;
    let mut out = [0f32; 4];
    // SAFETY: SSE2 is part of the x86_64 baseline, so the intrinsics are always available;
    // `out` is 16 bytes and `storeu` needs no alignment.
    unsafe {
        let zero = _mm_setzero_si128();
        let widen = |pair: u64| {
            let words = _mm_unpacklo_epi8(_mm_cvtsi64_si128(pair as i64), zero);
            (
                _mm_cvtepi32_ps(_mm_unpacklo_epi16(words, zero)),
                _mm_cvtepi32_ps(_mm_unpackhi_epi16(words, zero)),
            )
        };
        let ((p00, p10), (p01, p11)) = (widen(top), widen(bottom));
        let (fx, fy) = (_mm_set1_ps(fx), _mm_set1_ps(fy));
        let top = _mm_add_ps(p00, _mm_mul_ps(_mm_sub_ps(p10, p00), fx));
        let bot = _mm_add_ps(p01, _mm_mul_ps(_mm_sub_ps(p11, p01), fx));
        let v = _mm_div_ps(
            _mm_add_ps(top, _mm_mul_ps(_mm_sub_ps(bot, top), fy)),
            _mm_set1_ps(255.0),
        );
        _mm_storeu_ps(out.as_mut_ptr(), v);
    }
    out
}

#[cfg(not(target_arch = "x86_64"))]
fn lerp_texels(top: u64, bottom: u64, fx: f32, fy: f32) -> [f32; 4] {
    lerp_texels_scalar(top, bottom, fx, fy)
}

/// [`lerp_texels`] one channel at a time.
#[cfg_attr(target_arch = "x86_64", allow(dead_code))]
fn lerp_texels_scalar(top: u64, bottom: u64, fx: f32, fy: f32) -> [f32; 4] {
    let texel = |pair: u64, k: usize| f32::from((pair >> (8 * k)) as u8);
    std::array::from_fn(|c| {
        let t = texel(top, c) + (texel(top, c + 4) - texel(top, c)) * fx;
        let b = texel(bottom, c) + (texel(bottom, c + 4) - texel(bottom, c)) * fx;
        (t + (b - t) * fy) / 255.0
    })
}

/// A canvas the generators draw into, in texel units.
pub(crate) struct Canvas {
    w: usize,
    h: usize,
    rgb: Vec<[u8; 3]>,
}

impl Canvas {
    pub(crate) fn new(w: usize, h: usize, fill: [u8; 3]) -> Self {
        Self {
            w,
            h,
            rgb: vec![fill; w * h],
        }
    }

    pub(crate) fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3]) {
        let xa = (x0.max(0.0).round() as usize).min(self.w);
        let ya = (y0.max(0.0).round() as usize).min(self.h);
        let xb = (x1.round().max(0.0) as usize).clamp(xa, self.w);
        let yb = (y1.round().max(0.0) as usize).min(self.h);
        for y in ya..yb {
            self.rgb[y * self.w + xa..y * self.w + xb].fill(c);
        }
    }

    pub(crate) fn fill_circle(&mut self, cx: f64, cy: f64, r: f64, c: [u8; 3]) {
        let ya = (cy - r).floor().max(0.0) as usize;
        let yb = ((cy + r).ceil().max(0.0) as usize).min(self.h);
        for y in ya..yb {
            let dy = y as f64 + 0.5 - cy;
            let half = (r * r - dy * dy).max(0.0).sqrt();
            self.fill_rect(cx - half, y as f64, cx + half, y as f64 + 1.0, c);
        }
    }

    fn fill_ring(&mut self, cx: f64, cy: f64, r_out: f64, r_in: f64, c: [u8; 3]) {
        let ya = (cy - r_out).floor().max(0.0) as usize;
        let yb = ((cy + r_out).ceil().max(0.0) as usize).min(self.h);
        let xa = (cx - r_out).floor().max(0.0) as usize;
        let xb = ((cx + r_out).ceil().max(0.0) as usize).min(self.w);
        for y in ya..yb {
            for x in xa..xb {
                let d2 = (x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2);
                if d2 <= r_out * r_out && d2 >= r_in * r_in {
                    self.rgb[y * self.w + x] = c;
                }
            }
        }
    }

    /// Fill a convex polygon given by its vertices in order (either winding).
    pub(crate) fn fill_convex(&mut self, pts: &[(f64, f64)], c: [u8; 3]) {
        let ya = pts
            .iter()
            .map(|p| p.1)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as usize;
        let yb = (pts
            .iter()
            .map(|p| p.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .max(0.0) as usize)
            .min(self.h);
        for y in ya..yb {
            let yc = y as f64 + 0.5;
            let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
            for k in 0..pts.len() {
                let (a, b) = (pts[k], pts[(k + 1) % pts.len()]);
                if (a.1 <= yc && b.1 > yc) || (b.1 <= yc && a.1 > yc) {
                    let x = a.0 + (yc - a.1) / (b.1 - a.1) * (b.0 - a.0);
                    lo = lo.min(x);
                    hi = hi.max(x);
                }
            }
            if lo < hi {
                self.fill_rect(lo, y as f64, hi, y as f64 + 1.0, c);
            }
        }
    }

    pub(crate) fn into_texture(self, texels_per_m: f64) -> Texture {
        Texture::from_rgb(self.w, self.h, self.rgb, texels_per_m)
    }

    /// A thick line segment.
    fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, thick: f64, c: [u8; 3]) {
        let len = ((x1 - x0).powi(2) + (y1 - y0).powi(2)).sqrt().max(1e-9);
        let steps = (len / (thick * 0.5).max(0.5)).ceil() as usize + 1;
        for i in 0..=steps {
            let t = i as f64 / steps as f64;
            self.fill_circle(x0 + (x1 - x0) * t, y0 + (y1 - y0) * t, thick * 0.5, c);
        }
    }

    /// A text-like glyph: a random subset of the strokes of a 2×3 cell segment display, so every
    /// glyph has corners and line ends (what SIFT responds to) and glyphs differ from each other.
    fn glyph(&mut self, rng: &mut ChaCha8Rng, x: f64, y: f64, size: f64, c: [u8; 3]) {
        let (w, h) = (size * 0.6, size);
        let nodes = [
            (0.0, 0.0),
            (w, 0.0),
            (0.0, h * 0.5),
            (w, h * 0.5),
            (0.0, h),
            (w, h),
        ];
        const SEGS: [(usize, usize); 10] = [
            (0, 1),
            (2, 3),
            (4, 5),
            (0, 2),
            (2, 4),
            (1, 3),
            (3, 5),
            (0, 3),
            (2, 5),
            (1, 2),
        ];
        let thick = (size * 0.13).max(1.0);
        let mut drawn = 0;
        for (i, (a, b)) in SEGS.iter().enumerate() {
            if rng.gen_bool(0.42) || (i == SEGS.len() - 1 && drawn < 2) {
                let (pa, pb) = (nodes[*a], nodes[*b]);
                self.line(x + pa.0, y + pa.1, x + pb.0, y + pb.1, thick, c);
                drawn += 1;
            }
        }
    }

    /// Rows of glyphs ("text") in a box.
    #[allow(clippy::too_many_arguments)]
    fn text_block(
        &mut self,
        rng: &mut ChaCha8Rng,
        x0: f64,
        y0: f64,
        x1: f64,
        y1: f64,
        size: f64,
        c: [u8; 3],
    ) {
        let mut y = y0;
        while y + size <= y1 {
            let mut x = x0;
            while x + size * 0.6 <= x1 {
                if rng.gen_bool(0.12) {
                    x += size * 0.6; // a space between words
                } else {
                    self.glyph(rng, x, y, size, c);
                }
                x += size * 0.85;
            }
            y += size * 1.5;
        }
    }
}

fn rand_color(rng: &mut ChaCha8Rng) -> [u8; 3] {
    [rng.gen(), rng.gen(), rng.gen()]
}

fn dark(rng: &mut ChaCha8Rng) -> [u8; 3] {
    [
        rng.gen_range(0..90),
        rng.gen_range(0..90),
        rng.gen_range(0..90),
    ]
}

fn light(rng: &mut ChaCha8Rng) -> [u8; 3] {
    [
        rng.gen_range(170..=255),
        rng.gen_range(170..=255),
        rng.gen_range(170..=255),
    ]
}

/// Smooth value noise in [0, 1] on a lattice of `cell` texels, hashed from `seed`.
fn value_noise(seed: u64, x: f64, y: f64, cell: f64) -> f64 {
    let (gx, gy) = (x / cell, y / cell);
    let (ix, iy) = (gx.floor() as i64, gy.floor() as i64);
    let (fx, fy) = (gx - ix as f64, gy - iy as f64);
    let h = |a: i64, b: i64| -> f64 {
        let mut z = seed
            ^ (a as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15)
            ^ (b as u64).wrapping_mul(0xC2B2_AE3D_27D4_EB4F);
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        ((z ^ (z >> 31)) >> 11) as f64 / (1u64 << 53) as f64
    };
    let s = |t: f64| t * t * (3.0 - 2.0 * t);
    let (sx, sy) = (s(fx), s(fy));
    let top = h(ix, iy) + (h(ix + 1, iy) - h(ix, iy)) * sx;
    let bot = h(ix, iy + 1) + (h(ix + 1, iy + 1) - h(ix, iy + 1)) * sx;
    top + (bot - top) * sy
}

/// Generate a texture of `width_m` × `height_m` in the given style, seeded.
pub fn generate(
    style: TextureStyle,
    width_m: f64,
    height_m: f64,
    texels_per_m: f64,
    seed: u64,
) -> Texture {
    let w = ((width_m * texels_per_m).round() as usize).max(2);
    let h = ((height_m * texels_per_m).round() as usize).max(2);
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let mm = texels_per_m / 1000.0; // texels per millimetre
    let area_cm2 = width_m * height_m * 1e4;
    let cv = match style {
        TextureStyle::Print => {
            let mut cv = Canvas::new(w, h, light(&mut rng));
            for _ in 0..(area_cm2 * 0.12).ceil() as usize + 2 {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let s = rng.gen_range(8.0..30.0) * mm;
                let c = rand_color(&mut rng);
                if rng.gen_bool(0.5) {
                    cv.fill_rect(x, y, x + s * 1.6, y + s, c);
                } else {
                    cv.fill_circle(x, y, s * 0.6, c);
                }
            }
            for _ in 0..(area_cm2 * 1.2).ceil() as usize + 4 {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let s = rng.gen_range(1.5..9.0) * mm;
                let c = rand_color(&mut rng);
                match rng.gen_range(0..3) {
                    0 => cv.fill_ring(x, y, s, s * 0.55, c),
                    1 => cv.line(x, y, x + s * 2.0, y + s * 0.7, s * 0.35, c),
                    _ => cv.fill_rect(x, y, x + s, y + s * 0.6, c),
                }
            }
            let n_blocks = (area_cm2 * 0.09).ceil() as usize + 1;
            for _ in 0..n_blocks {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let bw = rng.gen_range(15.0..40.0) * mm;
                let bh = rng.gen_range(6.0..15.0) * mm;
                let size = rng.gen_range(1.6..3.5) * mm;
                let c = dark(&mut rng);
                cv.text_block(&mut rng, x, y, x + bw, y + bh, size, c);
            }
            cv
        }
        TextureStyle::Stripes => {
            let mut cv = Canvas::new(w, h, light(&mut rng));
            let mut y = 0.0;
            while y < h as f64 {
                let bh = rng.gen_range(3.0..14.0) * mm;
                if rng.gen_bool(0.5) {
                    let c = rand_color(&mut rng);
                    cv.fill_rect(0.0, y, w as f64, y + bh, c);
                } else {
                    let size = (bh * 0.6).max(1.2 * mm);
                    let c = dark(&mut rng);
                    cv.text_block(&mut rng, 2.0 * mm, y, w as f64, y + bh, size, c);
                }
                y += bh;
            }
            // Bar codes and marks across the bands.
            for _ in 0..(area_cm2 * 0.06).ceil() as usize + 2 {
                let (x0, y0) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let mut x = x0;
                let c = dark(&mut rng);
                let bar_h = rng.gen_range(6.0..12.0) * mm;
                for _ in 0..rng.gen_range(8..20) {
                    let bw = rng.gen_range(0.3..1.4) * mm;
                    cv.fill_rect(x, y0, x + bw, y0 + bar_h, c);
                    x += bw + rng.gen_range(0.3..1.2) * mm;
                }
            }
            for _ in 0..(area_cm2 * 0.3).ceil() as usize + 2 {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let s = rng.gen_range(1.5..6.0) * mm;
                let c = rand_color(&mut rng);
                cv.fill_circle(x, y, s, c);
            }
            cv
        }
        TextureStyle::Glyphs => {
            let mut cv = Canvas::new(w, h, light(&mut rng));
            let mut y = 1.5 * mm;
            while y < h as f64 {
                let size = rng.gen_range(1.8..4.5) * mm;
                let c = if rng.gen_bool(0.7) {
                    dark(&mut rng)
                } else {
                    rand_color(&mut rng)
                };
                cv.text_block(&mut rng, 1.5 * mm, y, w as f64, y + size * 1.5, size, c);
                y += size * 1.6;
            }
            for _ in 0..(area_cm2 * 0.05).ceil() as usize + 1 {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let s = rng.gen_range(3.0..8.0) * mm;
                let c = rand_color(&mut rng);
                cv.fill_ring(x, y, s, s * 0.6, c);
            }
            cv
        }
        TextureStyle::Photo => {
            let seed_n: u64 = rng.gen();
            // Alternate light and dark entries so the image has contrast at every seed.
            let palette: Vec<[f64; 3]> = (0..4)
                .map(|i| {
                    let c = if i % 2 == 0 {
                        light(&mut rng)
                    } else {
                        dark(&mut rng)
                    };
                    [c[0] as f64, c[1] as f64, c[2] as f64]
                })
                .collect();
            let mut rgb = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let (fx, fy) = (x as f64, y as f64);
                    let mut n = 0.0;
                    let mut amp = 0.45;
                    let mut cell = 20.0 * mm;
                    for o in 0..5 {
                        n += amp * value_noise(seed_n.wrapping_add(o), fx, fy, cell);
                        amp *= 0.65;
                        cell *= 0.5;
                    }
                    let t = (n / 1.2).clamp(0.0, 1.0) * 3.0;
                    let i = (t.floor() as usize).min(2);
                    let f = t - i as f64;
                    let (a, b) = (palette[i], palette[i + 1]);
                    rgb.push([
                        (a[0] + (b[0] - a[0]) * f) as u8,
                        (a[1] + (b[1] - a[1]) * f) as u8,
                        (a[2] + (b[2] - a[2]) * f) as u8,
                    ]);
                }
            }
            let mut cv = Canvas { w, h, rgb };
            for _ in 0..(area_cm2 * 0.9).ceil() as usize + 6 {
                let (x, y) = (rng.gen_range(0.0..w as f64), rng.gen_range(0.0..h as f64));
                let s = rng.gen_range(0.8..5.0) * mm;
                let c = rand_color(&mut rng);
                if rng.gen_bool(0.5) {
                    cv.fill_circle(x, y, s, c);
                } else {
                    let a: f64 = rng.gen_range(0.0..std::f64::consts::TAU);
                    cv.line(
                        x,
                        y,
                        x + a.cos() * s * 3.0,
                        y + a.sin() * s * 3.0,
                        s * 0.4,
                        c,
                    );
                }
            }
            cv
        }
        TextureStyle::Plain => {
            let base = [
                rng.gen_range(200..230) as f64,
                rng.gen_range(200..230) as f64,
                rng.gen_range(195..225) as f64,
            ];
            let seed_n: u64 = rng.gen();
            let mut rgb = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let n = value_noise(seed_n, x as f64, y as f64, 60.0 * mm) - 0.5;
                    rgb.push([
                        (base[0] + 6.0 * n) as u8,
                        (base[1] + 6.0 * n) as u8,
                        (base[2] + 6.0 * n) as u8,
                    ]);
                }
            }
            Canvas { w, h, rgb }
        }
        TextureStyle::Wood => {
            let seed_n: u64 = rng.gen();
            let mut rgb = Vec::with_capacity(w * h);
            for y in 0..h {
                for x in 0..w {
                    let warp = value_noise(seed_n, x as f64, y as f64, 80.0 * mm);
                    let grain = ((y as f64 / (6.0 * mm) + warp * 6.0).sin() * 0.5 + 0.5) * 0.6
                        + value_noise(seed_n ^ 7, x as f64, y as f64, 8.0 * mm) * 0.4;
                    rgb.push([
                        (125.0 + 30.0 * grain) as u8,
                        (95.0 + 24.0 * grain) as u8,
                        (70.0 + 18.0 * grain) as u8,
                    ]);
                }
            }
            Canvas { w, h, rgb }
        }
    };
    Texture::from_rgb(cv.w, cv.h, cv.rgb, texels_per_m)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn same_seed_same_texels_other_seed_differs() {
        let a = generate(TextureStyle::Print, 0.05, 0.04, 4000.0, 7);
        let b = generate(TextureStyle::Print, 0.05, 0.04, 4000.0, 7);
        let c = generate(TextureStyle::Print, 0.05, 0.04, 4000.0, 8);
        assert_eq!(a.levels[0].texels, b.levels[0].texels);
        assert_ne!(a.levels[0].texels, c.levels[0].texels);
    }

    #[test]
    fn mip_chain_preserves_mean() {
        let t = generate(TextureStyle::Photo, 0.032, 0.032, 4000.0, 3);
        let mean = |l: &Level| {
            let (sum, n) = l.rgb().fold((0.0, 0), |(s, n), p| (s + p[1] as f64, n + 1));
            sum / n as f64
        };
        let m0 = mean(&t.levels[0]);
        for l in &t.levels[1..] {
            assert!((mean(l) - m0).abs() < 2.0, "{} vs {m0}", mean(l));
        }
    }

    #[test]
    fn padded_levels_hold_the_texels_and_repeat_the_edges() {
        let rgb: Vec<[u8; 3]> = (0..6u8).map(|k| [k, 10 + k, 20 + k]).collect();
        let t = Texture::from_rgb(3, 2, rgb.clone(), 1000.0);
        assert_eq!(t.levels[0].rgb().collect::<Vec<_>>(), rgb);
        let l = &t.levels[0];
        for y in 0..3 {
            // The padding column repeats the last texel of its row; the padding row the last row.
            assert_eq!(l.texels[y * 4 + 3], l.texels[y * 4 + 2]);
        }
        assert_eq!(l.texels[8..12], l.texels[4..8]);
        // Sampling the last texel exactly reads it (the padding has zero weight).
        let last = t.sample_at(0.0025, 0.0015, MipLevel::BASE);
        assert_eq!(last, [5.0 / 255.0, 15.0 / 255.0, 25.0 / 255.0]);
    }

    #[test]
    fn vector_and_scalar_texel_blends_agree_bit_for_bit() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        for _ in 0..10_000 {
            let (top, bottom) = (rng.gen::<u64>(), rng.gen::<u64>());
            let (fx, fy) = (rng.gen::<f32>(), rng.gen::<f32>());
            let (a, b) = (
                lerp_texels(top, bottom, fx, fy),
                lerp_texels_scalar(top, bottom, fx, fy),
            );
            assert_eq!(
                a.map(f32::to_bits),
                b.map(f32::to_bits),
                "{top:x} {bottom:x} {fx} {fy}"
            );
        }
    }

    #[test]
    fn sample_reads_the_texel_under_the_coordinate() {
        // 2x1 texture: left black, right white; sampled at texel centres it returns them exactly.
        let t = Texture::from_rgb(2, 1, vec![[0, 0, 0], [255, 255, 255]], 1000.0);
        assert_eq!(t.sample(0.0005, 0.0005, 1e-4), [0.0, 0.0, 0.0]);
        assert_eq!(t.sample(0.0015, 0.0005, 1e-4), [1.0, 1.0, 1.0]);
        let mid = t.sample(0.001, 0.0005, 1e-4);
        assert!((mid[0] - 0.5).abs() < 1e-6);
    }
}

//! GG-CNN post-processing as the authors ran it: quality zeroed where depth was invalid,
//! Φ = atan2(sin, cos)/2, width in pixels = 150 × output, Gaussian smoothing (σ 2 on Q, 1 on
//! Φ and W, `skimage.filters.gaussian` semantics), Q clipped to [0, 1 − 10⁻³] — with one
//! change by default: Φ is smoothed as its doubled-angle vector (the cos and sin maps before
//! the atan2), see [`AngleSmoothing`].

use super::preprocess::{mat_view, Preprocessed};
use super::RawOutputs;
use super::{GraspError, GraspMaps};
use opencv::core::{Mat, Size, BORDER_REPLICATE};
use opencv::imgproc;
use opencv::prelude::{MatTraitConst, MatTraitConstManual};
use wide::f32x8;

/// How the angle map is smoothed.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum AngleSmoothing {
    /// The authors': Φ itself. Φ wraps at ±π/2, where one jaw direction is both ends of the
    /// range: a vertical jaw's pixels mix +π/2 and −π/2 into 0, the perpendicular grasp (a box
    /// aligned with the image rows came out 87° wrong).
    Angle,
    /// The cos 2Φ and sin 2Φ maps, then Φ = atan2(sin, cos)/2: no wrap.
    DoubledAngle,
}

/// Post-processing parameters; the defaults are the authors' but for the angle smoothing.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PostprocessConfig {
    /// Map pixels per unit of the width head (the training data divided widths by 150).
    pub width_scale_px: f32,
    pub sigma_quality_px: f64,
    pub sigma_angle_px: f64,
    pub sigma_width_px: f64,
    /// Upper clip of Q (so that downstream code never sees exactly 1).
    pub quality_max: f32,
    pub angle_smoothing: AngleSmoothing,
}

impl Default for PostprocessConfig {
    fn default() -> Self {
        Self {
            width_scale_px: 150.0,
            sigma_quality_px: 2.0,
            sigma_angle_px: 1.0,
            sigma_width_px: 1.0,
            quality_max: 1.0 - 1e-3,
            angle_smoothing: AngleSmoothing::DoubledAngle,
        }
    }
}

/// Q with the pixels under the invalid-depth mask set to 0 (the network saw inpainted guesses
/// there, not measurements).
pub fn mask_quality(pos: &[f32], invalid_mask: &[u8]) -> Vec<f32> {
    pos.iter()
        .zip(invalid_mask)
        .map(|(&q, &m)| if m != 0 { 0.0 } else { q })
        .collect()
}

/// Φ = atan2(sin 2Φ, cos 2Φ) / 2: the network regresses the doubled angle so that the
/// symmetric grasps Φ and Φ + π get one target. Result in [−π/2, π/2].
///
/// Eight lanes at a time with `wide`'s atan2 (Agner Fog's polynomial): libm's correctly
/// rounded `atan2f` one pixel at a time was over half of post-processing, and this stays
/// within 3 ulp of it (4.8·10⁻⁷ rad before the halving on 2·10⁶ random pairs; the test
/// checks 3·10⁻⁷ rad after it against f64).
pub fn angle_from_cos_sin(cos: &[f32], sin: &[f32]) -> Vec<f32> {
    let n = cos.len().min(sin.len());
    let halved_atan2 = |s8: [f32; 8], c8: [f32; 8]| {
        (f32x8::from(s8).atan2(f32x8::from(c8)) * f32x8::splat(0.5)).to_array()
    };
    let (cos, sin) = (&cos[..n], &sin[..n]);
    let mut out = Vec::with_capacity(n);
    let (c8s, s8s) = (cos.chunks_exact(8), sin.chunks_exact(8));
    let tail = (c8s.remainder(), s8s.remainder());
    for (c, s) in c8s.zip(s8s) {
        out.extend(halved_atan2(s.try_into().unwrap(), c.try_into().unwrap()));
    }
    let (mut c8, mut s8) = ([0f32; 8], [0f32; 8]);
    c8[..tail.0.len()].copy_from_slice(tail.0);
    s8[..tail.1.len()].copy_from_slice(tail.1);
    out.extend_from_slice(&halved_atan2(s8, c8)[..tail.0.len()]);
    out
}

/// W in map pixels: the width head's output × 150.
pub fn width_px_from_output(width: &[f32], scale_px: f32) -> Vec<f32> {
    width.iter().map(|&w| w * scale_px).collect()
}

/// Gaussian smoothing with `skimage.filters.gaussian`'s defaults as the authors called it:
/// kernel truncated at 4σ (radius `round(4σ)`), borders replicated (scipy mode 'nearest').
pub fn gaussian_smooth(map: &[f32], size: usize, sigma_px: f64) -> Result<Vec<f32>, GraspError> {
    if sigma_px <= 0.0 {
        return Ok(map.to_vec());
    }
    let radius = (4.0 * sigma_px + 0.5) as i32;
    // Read and written in place: no copies into and out of OpenCV.
    let src = mat_view(size, size, map)?;
    let mut out = vec![0.0f32; map.len()];
    let out_ptr = out.as_ptr();
    let mut dst = Mat::new_rows_cols_with_data_mut(size as i32, size as i32, &mut out)
        .map_err(GraspError::opencv("wrapping a map"))?;
    imgproc::gaussian_blur(
        &src,
        &mut dst,
        Size::new(2 * radius + 1, 2 * radius + 1),
        sigma_px,
        sigma_px,
        BORDER_REPLICATE,
    )
    .map_err(GraspError::opencv("GaussianBlur"))?;
    // OpenCV keeps a destination of the right size and type; if it ever reallocated, the
    // result is in its own buffer.
    if dst.data().cast::<f32>() != out_ptr {
        return Ok(dst
            .data_typed::<f32>()
            .map_err(GraspError::opencv("reading a map"))?
            .to_vec());
    }
    drop(dst);
    Ok(out)
}

/// Q clipped to [0, max].
pub fn clip_quality(q: &mut [f32], max: f32) {
    q.iter_mut().for_each(|v| *v = v.clamp(0.0, max));
}

/// All of post-processing: raw head outputs → grasp maps.
pub fn postprocess(
    raw: &RawOutputs,
    pre: &Preprocessed,
    cfg: &PostprocessConfig,
) -> Result<GraspMaps, GraspError> {
    let size = pre.crop.out_size_px as usize;
    let n = size * size;
    for (name, v) in [
        ("pos", &raw.pos),
        ("cos", &raw.cos),
        ("sin", &raw.sin),
        ("width", &raw.width),
    ] {
        if v.len() != n {
            return Err(GraspError::InvalidInput(format!(
                "raw output `{name}` has {} values, the {size}x{size} maps need {n}",
                v.len()
            )));
        }
    }
    if pre.invalid_mask.len() != n || pre.depth_m.len() != n {
        return Err(GraspError::InvalidInput(
            "pre-processed mask/depth size mismatch".into(),
        ));
    }
    let q = mask_quality(&raw.pos, &pre.invalid_mask);
    let angle_rad = match cfg.angle_smoothing {
        AngleSmoothing::Angle => gaussian_smooth(
            &angle_from_cos_sin(&raw.cos, &raw.sin),
            size,
            cfg.sigma_angle_px,
        )?,
        AngleSmoothing::DoubledAngle => angle_from_cos_sin(
            &gaussian_smooth(&raw.cos, size, cfg.sigma_angle_px)?,
            &gaussian_smooth(&raw.sin, size, cfg.sigma_angle_px)?,
        ),
    };
    let width = width_px_from_output(&raw.width, cfg.width_scale_px);
    let mut quality = gaussian_smooth(&q, size, cfg.sigma_quality_px)?;
    clip_quality(&mut quality, cfg.quality_max);
    Ok(GraspMaps {
        size,
        crop: pre.crop,
        quality,
        angle_rad,
        width_px: gaussian_smooth(&width, size, cfg.sigma_width_px)?,
        depth_m: pre.depth_m.clone(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angle_formula_recovers_the_encoded_angle() {
        for i in -44..=45 {
            let a = i as f32 * std::f32::consts::FRAC_PI_2 / 45.0; // (-π/2, π/2]
            let got = angle_from_cos_sin(&[(2.0 * a).cos()], &[(2.0 * a).sin()])[0];
            assert!(
                got > -std::f32::consts::FRAC_PI_2 - 1e-6 && got <= std::f32::consts::FRAC_PI_2
            );
            // Equal modulo π (at ±π/2 rounding may pick either end).
            let d = (got - a).rem_euclid(std::f32::consts::PI);
            assert!(d.min(std::f32::consts::PI - d) < 1e-5, "{a} -> {got}");
        }
        // Every quadrant, the axes and signed zeros against f64 (a length that is not a
        // multiple of the eight lanes).
        let mut cs: Vec<(f32, f32)> = (0..=720)
            .map(|k| {
                let a = (k as f64 - 360.0).to_radians();
                ((a.cos() * 0.7) as f32, (a.sin() * 0.7) as f32)
            })
            .collect();
        cs.extend([
            (1.0, 0.0),
            (1.0, -0.0),
            (-1.0, 0.0),
            (-1.0, -0.0),
            (0.0, 2.0),
            (3.0, 1e-30),
        ]);
        let (c, s): (Vec<f32>, Vec<f32>) = cs.iter().copied().unzip();
        let phi = angle_from_cos_sin(&c, &s);
        assert_eq!(phi.len(), c.len());
        for ((&c, &s), got) in c.iter().zip(&s).zip(phi) {
            let want = (s as f64).atan2(c as f64) / 2.0;
            assert!(
                (got as f64 - want).abs() < 3e-7,
                "atan2({s}, {c}) / 2: {got} vs {want}"
            );
        }
        // The network output need not be on the unit circle.
        assert!((angle_from_cos_sin(&[0.0], &[3.0])[0] - std::f32::consts::FRAC_PI_4).abs() < 1e-6);
    }

    #[test]
    fn mask_zeroes_quality_and_width_scales() {
        assert_eq!(
            mask_quality(&[0.3, 0.7, 0.9], &[0, 1, 0]),
            vec![0.3, 0.0, 0.9]
        );
        assert_eq!(width_px_from_output(&[0.2, 0.5], 150.0), vec![30.0, 75.0]);
        let mut q = vec![-0.2, 0.5, 1.2];
        clip_quality(&mut q, 0.999);
        assert_eq!(q, vec![0.0, 0.5, 0.999]);
    }

    /// Separable Gaussian with truncate 4σ and 'nearest' borders, written out in f64.
    fn reference_gaussian(map: &[f32], n: usize, sigma: f64) -> Vec<f32> {
        let r = (4.0 * sigma + 0.5) as i64;
        let mut k: Vec<f64> = (-r..=r)
            .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
            .collect();
        let s: f64 = k.iter().sum();
        k.iter_mut().for_each(|v| *v /= s);
        let clamp = |i: i64| i.clamp(0, n as i64 - 1) as usize;
        let mut tmp = vec![0.0f64; n * n];
        for y in 0..n {
            for x in 0..n {
                tmp[y * n + x] = (-r..=r)
                    .map(|d| k[(d + r) as usize] * map[y * n + clamp(x as i64 + d)] as f64)
                    .sum();
            }
        }
        let mut out = vec![0.0f32; n * n];
        for y in 0..n {
            for x in 0..n {
                out[y * n + x] = (-r..=r)
                    .map(|d| k[(d + r) as usize] * tmp[clamp(y as i64 + d) * n + x])
                    .sum::<f64>() as f32;
            }
        }
        out
    }

    #[test]
    fn gaussian_matches_skimage_semantics() {
        let n = 23;
        let map: Vec<f32> = (0..n * n)
            .map(|i| ((i * 7919) % 101) as f32 / 101.0)
            .collect();
        for sigma in [1.0, 2.0] {
            let got = gaussian_smooth(&map, n, sigma).unwrap();
            let want = reference_gaussian(&map, n, sigma);
            let d = got
                .iter()
                .zip(&want)
                .map(|(a, b)| (a - b).abs())
                .fold(0.0, f32::max);
            assert!(d < 1e-5, "sigma {sigma}: {d}");
        }
    }
}

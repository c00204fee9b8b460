//! Turning images and maps into PNG files a person can look at.

use hal::{DepthImage, RgbImage};
use std::path::Path;

/// Write an RGB8 image as PNG.
pub fn write_rgb_png(img: &RgbImage, path: &Path) -> Result<(), String> {
    image::save_buffer(
        path,
        &img.data,
        img.width,
        img.height,
        image::ColorType::Rgb8,
    )
    .map_err(|e| format!("cannot write {}: {e}", path.display()))
}

/// A perceptually ordered blue → green → yellow → red ramp for `t` in [0, 1].
pub fn false_colour(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [
        [48.0, 18.0, 59.0],
        [40.0, 130.0, 220.0],
        [60.0, 200.0, 100.0],
        [250.0, 200.0, 40.0],
        [180.0, 20.0, 10.0],
    ];
    let x = t.clamp(0.0, 1.0) * (STOPS.len() - 1) as f64;
    let i = (x.floor() as usize).min(STOPS.len() - 2);
    let f = x - i as f64;
    let mut out = [0u8; 3];
    for (k, o) in out.iter_mut().enumerate() {
        *o = (STOPS[i][k] + (STOPS[i + 1][k] - STOPS[i][k]) * f).round() as u8;
    }
    out
}

/// Map a scalar field to a false-colour image over `[lo, hi]`; non-finite values are black.
pub fn colourise(values: &[f32], width: u32, height: u32, lo: f64, hi: f64) -> RgbImage {
    let mut img = RgbImage::new(width, height);
    let span = (hi - lo).max(1e-12);
    for (px, v) in img.data.chunks_exact_mut(3).zip(values.iter()) {
        if v.is_finite() {
            px.copy_from_slice(&false_colour((*v as f64 - lo) / span));
        }
    }
    img
}

/// False-colour depth over its own valid range (near = blue), invalid = black.
pub fn depth_to_rgb(depth: &DepthImage) -> RgbImage {
    let valid = depth.data_m.iter().filter(|d| d.is_finite());
    let (lo, hi) = valid.fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), d| {
        (lo.min(*d as f64), hi.max(*d as f64))
    });
    colourise(&depth.data_m, depth.width, depth.height, lo, hi)
}

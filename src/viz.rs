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

/// Draw a filled square marker of half-size `r` px.
pub fn draw_marker(img: &mut RgbImage, x: f64, y: f64, r: i64, colour: [u8; 3]) {
    let (cx, cy) = (x.round() as i64, y.round() as i64);
    for v in (cy - r)..=(cy + r) {
        for u in (cx - r)..=(cx + r) {
            if u >= 0 && v >= 0 && (u as u32) < img.width && (v as u32) < img.height {
                let i = ((v as u32 * img.width + u as u32) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&colour);
            }
        }
    }
}

/// Draw a 1-px line.
pub fn draw_line(img: &mut RgbImage, a: (f64, f64), b: (f64, f64), colour: [u8; 3]) {
    let n = ((b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        draw_marker(img, a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t, 0, colour);
    }
}

/// Colour of each controller state in frame annotations.
pub fn state_colour(state: &str) -> [u8; 3] {
    match state {
        "approach" => [40, 130, 220],
        "open_loop" => [250, 200, 40],
        "servo" => [60, 200, 100],
        "close" => [230, 80, 30],
        "verify" => [180, 60, 200],
        _ => [200, 200, 200],
    }
}

/// A grasp in the image: a white line of the jaw opening along the jaw axis (θ, GG-CNN's
/// convention: image axis `(cos θ, −sin θ)`), black finger ticks at its ends.
pub fn draw_grasp(img: &mut RgbImage, uv_px: [f64; 2], theta_rad: f64, width_px: f64) {
    let (dx, dy) = (theta_rad.cos(), -theta_rad.sin());
    let half = (width_px / 2.0).max(3.0);
    let (u, v) = (uv_px[0], uv_px[1]);
    draw_line(
        img,
        (u - half * dx, v - half * dy),
        (u + half * dx, v + half * dy),
        [255, 255, 255],
    );
    for end in [-half, half] {
        let (cu, cv) = (u + end * dx, v + end * dy);
        draw_line(
            img,
            (cu - 8.0 * dy, cv + 8.0 * dx),
            (cu + 8.0 * dy, cv - 8.0 * dx),
            [0, 0, 0],
        );
    }
}

/// Every `every`-th camera frame, annotated (state name and time on a bar in the state's colour,
/// the tracked grasp, matched features green with a line to their goal in red), written as
/// `frame_NNNN_STATE.png`.
pub struct FrameStrip {
    dir: std::path::PathBuf,
    every: usize,
    count: usize,
}

impl FrameStrip {
    pub fn new(dir: &Path, every: usize) -> Result<Self, String> {
        std::fs::create_dir_all(dir)
            .map_err(|e| format!("cannot create {}: {e}", dir.display()))?;
        Ok(Self {
            dir: dir.to_path_buf(),
            every: every.max(1),
            count: 0,
        })
    }

    pub fn push(
        &mut self,
        frame: &hal::RgbdFrame,
        log: &controller::machine::FrameLog,
    ) -> Result<(), String> {
        self.count += 1;
        if !(self.count - 1).is_multiple_of(self.every) {
            return Ok(());
        }
        let mut img = frame.color.clone();
        let bar = state_colour(log.state);
        for v in 0..22.min(img.height) {
            for u in 0..img.width {
                let i = ((v * img.width + u) * 3) as usize;
                img.data[i..i + 3].copy_from_slice(&bar);
            }
        }
        if let (Some(g), Some(z)) = (&log.grasp, log.object_depth_m) {
            let width_px = g.width_m * frame.intrinsics.fx_px / z.max(1e-3);
            draw_grasp(&mut img, g.uv_px, g.theta_rad, width_px);
        }
        for (cur, goal) in &log.features {
            draw_line(&mut img, (cur.x, cur.y), (goal.x, goal.y), [255, 255, 0]);
            draw_marker(&mut img, goal.x, goal.y, 2, [230, 30, 30]);
            draw_marker(&mut img, cur.x, cur.y, 2, [30, 230, 30]);
        }
        let mut text = format!("{}  t = {:.2} s", log.state, log.t_s);
        if let Some(e) = log.mean_error_px {
            text += &format!("  error {e:.1} px, {} matches", log.n_matches);
        }
        crate::plot::caption(&mut img, &text)?;
        let path = self
            .dir
            .join(format!("frame_{:04}_{}.png", self.count - 1, log.state));
        write_rgb_png(&img, &path)
    }
}

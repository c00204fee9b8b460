//! A weight-free grasp synthesiser: classical antipodal grasps from the height above the table.
//!
//! For every pixel of the same square window GG-CNN sees:
//! 1. the table plane is taken from the caller or estimated from the frame (RANSAC on a pixel
//!    grid, a candidate scored by its inliers minus the points *behind* it, so the farthest
//!    large plane, the table, wins over an object's top face; then a least-squares refit);
//! 2. pixels more than `min_height_m` above it form the object mask, each connected region
//!    trimmed to its top surface (within `top_band_m` of its top height), so the side walls an
//!    oblique wrist camera sees do not widen the chords;
//! 3. for each of `num_angles` jaw angles θ, the chord of the mask through the pixel along the
//!    jaw axis gives the jaw width there and how far off-centre the pixel sits on it; the
//!    chords half a finger pad to either side tell how the object's faces at the chord ends are
//!    tilted against the jaw axis, i.e. whether the contacts are antipodal within a friction
//!    cone (a chord cutting a box corner is not);
//! 4. the angle with the narrowest antipodal chord that fits the hand (with finger clearance)
//!    is chosen; quality = centredness along the jaw × centredness along the perpendicular ×
//!    antipodality × flatness of the top surface.
//!
//! Limits, honestly: it assumes flat-topped objects (a sloped or rounded top loses the part
//! lower than `top_band_m` below its highest point), viewed from above, standing on one dominant
//! plane, each separated from its neighbours by a drop of at least `min_height_m` (touching
//! objects merge into one); it sees only the silhouette of the top surface (handles, lids,
//! overhangs and concavities in the side walls are not modelled) and does not check that the
//! fingers have room beside the object in clutter; holes in the depth on the object cut its
//! chords short; angles are quantised to 180°/`num_angles`; a chord or perpendicular that
//! leaves the window is treated as unknown (quality 0), so objects must lie fully inside it;
//! its quality is a geometric score, not a learned success probability.

use super::postprocess::{clip_quality, gaussian_smooth};
use super::preprocess::{crop_window, is_valid_depth, CropWindow, PreprocessConfig};
use super::{validate_frame, width_px_to_m, GraspError, GraspMaps, GraspSynthesizer};
use hal::{DepthImage, Intrinsics};
use nalgebra::{Matrix3, Point3, SymmetricEigen, Unit, Vector3};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// A plane in the camera frame: height of p above it is `normal · p + offset_m`, with the
/// normal oriented so the camera origin is above it (`offset_m > 0`).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Plane {
    pub cam_normal: Unit<Vector3<f64>>,
    pub offset_m: f64,
}

impl Plane {
    /// The plane through `point` with `normal`, oriented to have the camera above it.
    pub fn from_point_normal(point: &Point3<f64>, normal: &Vector3<f64>) -> Option<Self> {
        let n = Unit::try_new(*normal, 1e-12)?;
        let d = -n.dot(&point.coords);
        Some(if d < 0.0 {
            Plane {
                cam_normal: -n,
                offset_m: -d,
            }
        } else {
            Plane {
                cam_normal: n,
                offset_m: d,
            }
        })
    }

    /// Signed height of `p` above the plane (positive on the camera's side).
    pub fn height_m(&self, p: &Point3<f64>) -> f64 {
        self.cam_normal.dot(&p.coords) + self.offset_m
    }
}

/// Where the table plane comes from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum TablePlane {
    /// Estimated from each frame.
    Estimate,
    /// Known (e.g. from the arm's pose and a calibrated table height).
    Given(Plane),
}

/// Parameters of the antipodal synthesiser.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AntipodalConfig {
    /// Crop size and offset, as for GG-CNN (the maps cover the same window; no resizing).
    pub crop_size_px: u32,
    pub crop_offset_px: (i32, i32),
    pub table_plane: TablePlane,
    /// Pixels higher than this above the table belong to an object.
    pub min_height_m: f64,
    /// Of an object's pixels, those within this of its top height (90th percentile) form the
    /// top surface the fingers close on.
    pub top_band_m: f64,
    /// Jaw angles tried over 180° (even, so each has its perpendicular).
    pub num_angles: usize,
    /// The hand's maximum opening (Franka Hand: 80 mm).
    pub max_width_m: f64,
    /// Room each finger needs beside the object.
    pub finger_clearance_m: f64,
    /// Half the width of a finger pad (Franka Hand pads are about 18 mm wide).
    pub finger_half_width_m: f64,
    /// Friction coefficient μ bounding the contact-normal tilt (friction cone) for antipodality.
    pub friction_coefficient: f64,
    /// Top-surface slope (rise over run) at which flatness falls to e⁻¹.
    pub slope_scale: f64,
    /// Gaussian σ applied to Q.
    pub sigma_quality_px: f64,
    /// RANSAC iterations and inlier distance for the table estimate.
    pub ransac_iterations: usize,
    pub plane_tolerance_m: f64,
}

impl Default for AntipodalConfig {
    fn default() -> Self {
        let pre = PreprocessConfig::default();
        Self {
            crop_size_px: pre.crop_size_px,
            crop_offset_px: pre.crop_offset_px,
            table_plane: TablePlane::Estimate,
            min_height_m: 0.01,
            top_band_m: 0.015,
            num_angles: 12,
            max_width_m: hal::panda::HAND_MAX_WIDTH_M,
            finger_clearance_m: 0.005,
            finger_half_width_m: 0.009,
            friction_coefficient: 0.5,
            slope_scale: 0.5,
            sigma_quality_px: 1.0,
            ransac_iterations: 150,
            plane_tolerance_m: 0.004,
        }
    }
}

/// Nearest-neighbour index tables that rotate the window so that a jaw direction becomes the
/// row direction of a larger canvas, and back.
#[derive(Debug, Clone)]
struct Rotation {
    theta_rad: f64,
    /// Canvas pixel → window pixel, or `NONE` outside the window.
    to_window: Vec<u32>,
    /// Window pixel → canvas pixel.
    to_canvas: Vec<u32>,
}

const NONE: u32 = u32::MAX;

/// Canvas side for a window of side `size`, large enough for any rotation.
fn canvas_side(size: usize) -> usize {
    (size as f64 * std::f64::consts::SQRT_2).ceil() as usize + 2
}

/// Jaw direction for θ (GG-CNN convention) in (u, v) is (cos θ, −sin θ); rotating (u, v) by +θ
/// maps it onto +u, so a chord along the jaw becomes part of a canvas row.
fn rotation_tables(size: usize, theta_rad: f64) -> Rotation {
    let d = canvas_side(size);
    let (c, s) = (theta_rad.cos(), theta_rad.sin());
    let cw = (size as f64 - 1.0) / 2.0;
    let cc = (d as f64 - 1.0) / 2.0;
    let mut to_window = vec![NONE; d * d];
    for y in 0..d {
        for x in 0..d {
            let (xr, yr) = (x as f64 - cc, y as f64 - cc);
            // Inverse rotation (by −θ).
            let u = (c * xr + s * yr + cw).round();
            let v = (-s * xr + c * yr + cw).round();
            if u >= 0.0 && v >= 0.0 && u < size as f64 && v < size as f64 {
                to_window[y * d + x] = (v as usize * size + u as usize) as u32;
            }
        }
    }
    let mut to_canvas = vec![0; size * size];
    for v in 0..size {
        for u in 0..size {
            let (ur, vr) = (u as f64 - cw, v as f64 - cw);
            let x = (c * ur - s * vr + cc).round() as usize;
            let y = (s * ur + c * vr + cc).round() as usize;
            to_canvas[v * size + u] = (y * d + x) as u32;
        }
    }
    Rotation {
        theta_rad,
        to_window,
        to_canvas,
    }
}

/// Canvas cell states.
const BACKGROUND: u8 = 0;
const OBJECT: u8 = 1;
const OUTSIDE: u8 = 2;

/// Chords along canvas rows `rows`: for every object cell, the columns where its run of object
/// cells starts and ends (`first`, `last`); −1 for non-object cells and for runs that touch the
/// window's edge (their true length is unknown).
fn row_chords(
    state: &[u8],
    d: usize,
    rows: std::ops::Range<usize>,
    first: &mut [i16],
    last: &mut [i16],
) {
    for y in rows {
        let row = &state[y * d..(y + 1) * d];
        let (f, l) = (
            &mut first[y * d..(y + 1) * d],
            &mut last[y * d..(y + 1) * d],
        );
        let mut x = 0;
        while x < d {
            if row[x] != OBJECT {
                f[x] = -1;
                l[x] = -1;
                x += 1;
                continue;
            }
            let start = x;
            while x < d && row[x] == OBJECT {
                x += 1;
            }
            let open = start == 0 || row[start - 1] == OUTSIDE || x == d || row[x] == OUTSIDE;
            let (a, b) = if open {
                (-1, -1)
            } else {
                (start as i16, x as i16 - 1)
            };
            f[start..x].fill(a);
            l[start..x].fill(b);
        }
    }
}

/// Antipodality of the chord through canvas cell (x, y), from the chords `delta` rows either
/// side (where the finger pads, `delta` half a pad wide, also touch): the object's faces at the
/// chord ends are tilted by `t = |Δend| / 2δ` (tangent of the angle between the contact normal
/// and the jaw axis). A contact holds inside the friction cone, `t ≤ μ`; the score is
/// `1 − t/μ` for the worse end, 0 outside the cone or where a pad would hang over an edge.
fn antipodality(
    first: &[i16],
    last: &[i16],
    d: usize,
    x: usize,
    y: usize,
    delta: usize,
    mu: f64,
) -> f64 {
    let i = y * d + x;
    if first[i] < 0 || y < delta || y + delta >= d {
        return 0.0;
    }
    let (a, b) = (i - delta * d, i + delta * d);
    if first[a] < 0 || first[b] < 0 {
        return 0.0;
    }
    let tilt = |e: &[i16]| (e[b] - e[a]).unsigned_abs() as f64 / (2 * delta) as f64;
    let t = tilt(first).max(tilt(last));
    if t > mu {
        0.0
    } else {
        1.0 - t / mu
    }
}

/// Centredness of cell x on the chord [first, last]: 1 in the middle, falling linearly to
/// 1/(extent) at its ends; 0 for no chord.
fn centredness(x: i16, first: i16, last: i16) -> f64 {
    if first < 0 {
        return 0.0;
    }
    let extent = (last - first + 1) as f64;
    let offset = ((last - x) - (x - first)).unsigned_abs() as f64;
    1.0 - offset / extent
}

/// Flatness from the top-surface slope: `exp(−(slope / scale)²)`.
fn flatness(slope: f64, scale: f64) -> f64 {
    (-(slope / scale).powi(2)).exp()
}

/// Seed of RANSAC's sampling: fixed, so the plane repeats frame to frame and run to run.
const RANSAC_SEED: u64 = 0x9E37_79B9_7F4A_7C15;

/// Least-squares plane through points: the centroid and the direction of least variance.
pub fn fit_plane_least_squares(points: &[Point3<f64>]) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let centroid = points.iter().fold(Vector3::zeros(), |a, p| a + p.coords) / points.len() as f64;
    let mut cov = Matrix3::zeros();
    for p in points {
        let d = p.coords - centroid;
        cov += d * d.transpose();
    }
    let eig = SymmetricEigen::new(cov);
    let i = eig.eigenvalues.imin();
    Plane::from_point_normal(
        &Point3::from(centroid),
        &eig.eigenvectors.column(i).into_owned(),
    )
}

/// RANSAC estimate of the table: the plane with the most points within `tol_m` minus the
/// points more than `tol_m` behind it (nothing should be seen through the table), refit by
/// least squares on its inliers.
pub fn estimate_table_plane(
    points: &[Point3<f64>],
    iterations: usize,
    tol_m: f64,
) -> Option<Plane> {
    if points.len() < 3 {
        return None;
    }
    let mut rng = ChaCha8Rng::seed_from_u64(RANSAC_SEED);
    let mut best: Option<(i64, Plane)> = None;
    for _ in 0..iterations {
        let len = points.len();
        let (a, b, c) = (
            rng.gen_range(0..len),
            rng.gen_range(0..len),
            rng.gen_range(0..len),
        );
        let n = (points[b] - points[a]).cross(&(points[c] - points[a]));
        if n.norm() < 1e-9 {
            continue;
        }
        let Some(plane) = Plane::from_point_normal(&points[a], &n) else {
            continue;
        };
        let mut score = 0i64;
        for p in points {
            let h = plane.height_m(p);
            if h.abs() <= tol_m {
                score += 1;
            } else if h < -tol_m {
                score -= 1;
            }
        }
        if best.as_ref().is_none_or(|(s, _)| score > *s) {
            best = Some((score, plane));
        }
    }
    let (_, plane) = best?;
    let inliers: Vec<Point3<f64>> = points
        .iter()
        .copied()
        .filter(|p| plane.height_m(p).abs() <= tol_m)
        .collect();
    fit_plane_least_squares(&inliers).or(Some(plane))
}

/// The weight-free synthesiser (see the module doc).
#[derive(Debug, Clone)]
pub struct AntipodalSynthesizer {
    pub config: AntipodalConfig,
    rotations: Vec<Rotation>,
    rot_size: usize,
    /// The window's centre (image px) instead of the configured offset, see `focus`.
    focus_px: Option<(i32, i32)>,
}

impl AntipodalSynthesizer {
    pub fn new(config: AntipodalConfig) -> Self {
        Self {
            config,
            rotations: Vec::new(),
            rot_size: 0,
            focus_px: None,
        }
    }

    /// The table plane used for this frame's window (points in metres, camera frame).
    pub fn table_plane(&self, points: &[Option<Point3<f64>>]) -> Result<Plane, GraspError> {
        match self.config.table_plane {
            TablePlane::Given(p) => Ok(p),
            TablePlane::Estimate => {
                let n = (points.len() as f64).sqrt() as usize;
                let step = (n / 75).max(1);
                let mut sample = Vec::new();
                for r in (0..n).step_by(step) {
                    for c in (0..n).step_by(step) {
                        if let Some(p) = points[r * n + c] {
                            sample.push(p);
                        }
                    }
                }
                estimate_table_plane(
                    &sample,
                    self.config.ransac_iterations,
                    self.config.plane_tolerance_m,
                )
                .ok_or_else(|| {
                    GraspError::NoGrasp("too few valid depth pixels to find the table plane".into())
                })
            }
        }
    }

    fn ensure_rotations(&mut self, size: usize) {
        let n = self.config.num_angles;
        if self.rot_size == size && self.rotations.len() == n {
            return;
        }
        self.rotations = (0..n)
            .map(|k| {
                let t = k as f64 * std::f64::consts::PI / n as f64;
                let t = if t > std::f64::consts::FRAC_PI_2 {
                    t - std::f64::consts::PI
                } else {
                    t
                };
                rotation_tables(size, t)
            })
            .collect();
        self.rot_size = size;
    }
}

impl Default for AntipodalSynthesizer {
    fn default() -> Self {
        Self::new(AntipodalConfig::default())
    }
}

/// Stage 1 output: the window's depth and height above the table.
#[derive(Debug, Clone)]
pub struct HeightMap {
    pub crop: CropWindow,
    /// Window side in pixels.
    pub size: usize,
    pub depth_m: Vec<f32>,
    /// Height above the table plane, NaN without depth.
    pub height_m: Vec<f64>,
    pub plane: Plane,
    /// Window pixels higher than `min_height_m`, row-major indices.
    pub object_px: Vec<usize>,
}

/// The pixels of each object's top surface: connected regions (4-neighbours) higher than
/// `min_height_m`, each trimmed to the pixels within `top_band_m` of its 90th-percentile height.
/// A camera that is not straight overhead also sees the side walls, which would widen every
/// chord by their foreshortened height; the fingers close on the top's silhouette.
fn top_surface(height_m: &[f64], n: usize, min_height_m: f64, top_band_m: f64) -> Vec<usize> {
    let above = |i: usize| height_m[i] > min_height_m;
    let mut label = vec![u32::MAX; n * n];
    let mut keep = Vec::new();
    let mut stack = Vec::new();
    let mut region = Vec::new();
    for seed in 0..n * n {
        if !above(seed) || label[seed] != u32::MAX {
            continue;
        }
        region.clear();
        label[seed] = seed as u32;
        stack.push(seed);
        while let Some(i) = stack.pop() {
            region.push(i);
            let (r, c) = (i / n, i % n);
            let mut visit = |j: usize| {
                if above(j) && label[j] == u32::MAX {
                    label[j] = seed as u32;
                    stack.push(j);
                }
            };
            if r > 0 {
                visit(i - n);
            }
            if r + 1 < n {
                visit(i + n);
            }
            if c > 0 {
                visit(i - 1);
            }
            if c + 1 < n {
                visit(i + 1);
            }
        }
        let mut hs: Vec<f64> = region.iter().map(|&i| height_m[i]).collect();
        let k = ((hs.len() * 9) / 10).min(hs.len() - 1);
        let h90 = *hs.select_nth_unstable_by(k, f64::total_cmp).1;
        keep.extend(
            region
                .iter()
                .copied()
                .filter(|&i| height_m[i] >= h90 - top_band_m),
        );
    }
    keep.sort_unstable();
    keep
}

/// Stage 2 output: per angle k and object pixel j (index `k · object_px.len() + j`).
#[derive(Debug, Clone)]
pub struct Chords {
    /// Chord length in pixels, 0 for none.
    pub extent_px: Vec<u16>,
    pub centredness: Vec<f32>,
    pub antipodality: Vec<f32>,
}

impl AntipodalSynthesizer {
    /// Stage 1: window, 3D points, table plane, height map and object pixels.
    pub fn height_map(
        &self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<HeightMap, GraspError> {
        validate_frame(depth, intrinsics)?;
        let cfg = &self.config;
        if cfg.num_angles < 2 || !cfg.num_angles.is_multiple_of(2) || cfg.num_angles > 180 {
            return Err(GraspError::InvalidInput(format!(
                "num_angles must be even and in 2..=180, got {}",
                cfg.num_angles
            )));
        }
        // The offset from the image centre; `crop_window` keeps the window inside the image.
        let crop_offset_px = match self.focus_px {
            Some((u, v)) => (
                u.saturating_sub(depth.width as i32 / 2),
                v.saturating_sub(depth.height as i32 / 2),
            ),
            None => cfg.crop_offset_px,
        };
        let crop: CropWindow = crop_window(
            depth.width,
            depth.height,
            &PreprocessConfig {
                crop_size_px: cfg.crop_size_px,
                crop_offset_px,
                out_size_px: cfg.crop_size_px.min(depth.width).min(depth.height),
                ..PreprocessConfig::default()
            },
        );
        let n = crop.size_px as usize;
        if n < 3 {
            return Err(GraspError::InvalidInput(
                "window smaller than 3 pixels".into(),
            ));
        }
        let mut depth_m = vec![f32::NAN; n * n];
        let mut points = vec![None; n * n];
        for r in 0..n {
            for c in 0..n {
                let (u, v) = (crop.x0_px as usize + c, crop.y0_px as usize + r);
                let z = depth.data_m[v * depth.width as usize + u];
                if is_valid_depth(z) {
                    depth_m[r * n + c] = z;
                    points[r * n + c] = Some(Point3::from(
                        intrinsics.pixel_ray(u as f64, v as f64) * z as f64,
                    ));
                }
            }
        }
        if points.iter().all(Option::is_none) {
            return Err(GraspError::NoValidDepth);
        }
        let plane = self.table_plane(&points)?;
        let height_m: Vec<f64> = points
            .iter()
            .map(|p| p.map_or(f64::NAN, |p| plane.height_m(&p)))
            .collect();
        let object_px = top_surface(&height_m, n, cfg.min_height_m, cfg.top_band_m);
        Ok(HeightMap {
            crop,
            size: n,
            depth_m,
            height_m,
            plane,
            object_px,
        })
    }

    /// Stage 2: chords of the object mask at every angle, the pixel's centredness on each and
    /// each chord's antipodality.
    pub fn chords(&mut self, hm: &HeightMap, intrinsics: &Intrinsics) -> Chords {
        let n = hm.size;
        self.ensure_rotations(n);
        let cfg = &self.config;
        let d = canvas_side(n);
        let na = cfg.num_angles;
        let m = hm.object_px.len();
        let mut chords = Chords {
            extent_px: vec![0u16; na * m],
            centredness: vec![0f32; na * m],
            antipodality: vec![0f32; na * m],
        };
        if m == 0 {
            return chords;
        }
        let mut is_object = vec![false; n * n];
        hm.object_px.iter().for_each(|&i| is_object[i] = true);
        // Finger pad half-width in pixels at the objects' median depth.
        let mut zs: Vec<f32> = hm.object_px.iter().map(|&i| hm.depth_m[i]).collect();
        let z_med = *zs.select_nth_unstable_by(m / 2, f32::total_cmp).1 as f64;
        let delta = ((cfg.finger_half_width_m * intrinsics.fx_px / z_med).round() as usize).max(1);
        let mut state = vec![OUTSIDE; d * d];
        let mut first = vec![-1i16; d * d];
        let mut last = vec![-1i16; d * d];
        for (k, rot) in self.rotations.iter().enumerate() {
            // Only the canvas rows holding object cells, and `delta` either side, are needed.
            let (ymin, ymax) = hm.object_px.iter().fold((d, 0), |(lo, hi), &i| {
                let y = rot.to_canvas[i] as usize / d;
                (lo.min(y), hi.max(y))
            });
            let rows = ymin.saturating_sub(delta)..(ymax + delta + 1).min(d);
            let span = rows.start * d..rows.end * d;
            for (s, &w) in state[span.clone()].iter_mut().zip(&rot.to_window[span]) {
                *s = if w == NONE {
                    OUTSIDE
                } else if is_object[w as usize] {
                    OBJECT
                } else {
                    BACKGROUND
                };
            }
            row_chords(&state, d, rows, &mut first, &mut last);
            for (j, &i) in hm.object_px.iter().enumerate() {
                let ci = rot.to_canvas[i] as usize;
                let (x, y) = (ci % d, ci / d);
                if first[ci] < 0 {
                    continue;
                }
                chords.extent_px[k * m + j] = (last[ci] - first[ci] + 1) as u16;
                chords.centredness[k * m + j] = centredness(x as i16, first[ci], last[ci]) as f32;
                chords.antipodality[k * m + j] =
                    antipodality(&first, &last, d, x, y, delta, cfg.friction_coefficient) as f32;
            }
        }
        chords
    }

    /// Stage 3: per pixel the narrowest antipodal chord that fits the hand, its quality, and
    /// the smoothed, clipped maps.
    pub fn select(
        &self,
        hm: &HeightMap,
        chords: &Chords,
        intrinsics: &Intrinsics,
    ) -> Result<GraspMaps, GraspError> {
        let cfg = &self.config;
        let (n, na, m) = (hm.size, cfg.num_angles, hm.object_px.len());
        if self.rotations.len() != na || chords.extent_px.len() != na * m {
            return Err(GraspError::InvalidInput(
                "chords do not belong to this height map and configuration".into(),
            ));
        }
        let mut quality = vec![0.0f32; n * n];
        let mut angle_rad = vec![0.0f32; n * n];
        let mut width_px = vec![0.0f32; n * n];
        let limit_m = cfg.max_width_m - 2.0 * cfg.finger_clearance_m;
        for (j, &i) in hm.object_px.iter().enumerate() {
            let z = hm.depth_m[i] as f64;
            let mut best: Option<(usize, u16)> = None;
            for (k, rot) in self.rotations.iter().enumerate() {
                let e = chords.extent_px[k * m + j];
                if e == 0
                    || chords.antipodality[k * m + j] <= 0.0
                    || width_px_to_m(e as f64, rot.theta_rad, z, intrinsics) > limit_m
                {
                    continue;
                }
                if best.is_none_or(|(_, be)| e < be) {
                    best = Some((k, e));
                }
            }
            let Some((k, e)) = best else { continue };
            let kp = (k + na / 2) % na;
            let (r, c) = (i / n, i % n);
            let slope = surface_slope(&hm.height_m, n, r, c, z, intrinsics);
            let q = chords.centredness[k * m + j] as f64
                * chords.centredness[kp * m + j] as f64
                * chords.antipodality[k * m + j] as f64
                * flatness(slope, cfg.slope_scale);
            quality[i] = q as f32;
            angle_rad[i] = self.rotations[k].theta_rad as f32;
            width_px[i] = e as f32;
        }
        let mut quality = gaussian_smooth(&quality, n, cfg.sigma_quality_px)?;
        clip_quality(&mut quality, 1.0 - 1e-3);
        Ok(GraspMaps {
            size: n,
            crop: hm.crop,
            quality,
            angle_rad,
            width_px,
            depth_m: hm.depth_m.clone(),
        })
    }
}

impl GraspSynthesizer for AntipodalSynthesizer {
    fn focus(&mut self, focus: &super::Focus) {
        self.focus_px = focus
            .image_px
            .filter(|p| p.x.is_finite() && p.y.is_finite())
            .map(|p| (p.x.round() as i32, p.y.round() as i32)); // `as` saturates
    }

    fn grasp_maps(
        &mut self,
        depth: &DepthImage,
        intrinsics: &Intrinsics,
    ) -> Result<GraspMaps, GraspError> {
        let hm = self.height_map(depth, intrinsics)?;
        let chords = self.chords(&hm, intrinsics);
        self.select(&hm, &chords, intrinsics)
    }
}

/// Slope (rise over run) of the height map at (r, c) by central differences, the pixel pitch
/// at depth z being z / f; infinite where a neighbour has no depth.
fn surface_slope(height: &[f64], n: usize, r: usize, c: usize, z: f64, k: &Intrinsics) -> f64 {
    if r == 0 || c == 0 || r + 1 >= n || c + 1 >= n {
        return f64::INFINITY;
    }
    let h = |rr: usize, cc: usize| height[rr * n + cc];
    let du = (h(r, c + 1) - h(r, c - 1)) / (2.0 * z / k.fx_px);
    let dv = (h(r + 1, c) - h(r - 1, c)) / (2.0 * z / k.fy_px);
    let s = (du * du + dv * dv).sqrt();
    if s.is_finite() {
        s
    } else {
        f64::INFINITY
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::grasp::GraspSynthesizer;

    /// Depth of a camera looking straight down at a table `table_m` away with a box of
    /// `long × short × height` whose short side lies along camera-frame direction
    /// (cos β, sin β), centred at (x, y) in the camera frame.
    fn box_scene(
        k: &Intrinsics,
        table_m: f64,
        centre: (f64, f64),
        long_m: f64,
        short_m: f64,
        height_m: f64,
        beta: f64,
    ) -> DepthImage {
        let mut d = DepthImage::new(k.width_px, k.height_px);
        let top = table_m - height_m;
        for v in 0..k.height_px {
            for u in 0..k.width_px {
                let ray = k.pixel_ray(u as f64, v as f64);
                let (x, y) = (ray.x * top - centre.0, ray.y * top - centre.1);
                let a = x * beta.cos() + y * beta.sin(); // along the short side
                let b = -x * beta.sin() + y * beta.cos(); // along the long side
                let on_box = a.abs() <= short_m / 2.0 && b.abs() <= long_m / 2.0;
                d.data_m[(v * k.width_px + u) as usize] = if on_box { top } else { table_m } as f32;
            }
        }
        d
    }

    fn angle_diff_mod_pi(a: f64, b: f64) -> f64 {
        let d = (a - b).rem_euclid(std::f64::consts::PI);
        d.min(std::f64::consts::PI - d)
    }

    #[test]
    fn box_on_table_is_grasped_across_its_short_side() {
        let k = Intrinsics::d415_640x480();
        for (beta_deg, centre) in [
            (0.0, (0.02, -0.03)),
            (30.0, (-0.01, -0.02)),
            (-65.0, (0.0, 0.0)),
            (90.0, (0.03, 0.0)),
        ] {
            let beta = f64::to_radians(beta_deg);
            let depth = box_scene(&k, 0.5, centre, 0.09, 0.045, 0.05, beta);
            let mut syn = AntipodalSynthesizer::default();
            let (_, g) = syn.synthesize(&depth, &k).unwrap();
            // On the box, near its centre.
            assert!(
                (g.cam_P_s.z - 0.45).abs() < 1e-6,
                "{beta_deg}: z {}",
                g.cam_P_s.z
            );
            let off = ((g.cam_P_s.x - centre.0).powi(2) + (g.cam_P_s.y - centre.1).powi(2)).sqrt();
            assert!(off < 0.01, "{beta_deg}: {off} m off centre");
            // Jaw across the short side: camera-frame axis (cos β, sin β) ⇔ θ = −β (mod π),
            // to within half an angle step plus a pixel.
            let err = angle_diff_mod_pi(g.theta_rad, -beta);
            assert!(
                err <= f64::to_radians(7.5) + 1e-9,
                "{beta_deg}: θ {} err {err}",
                g.theta_rad
            );
            assert!(
                g.cam_jaw_axis()
                    .dot(&Vector3::new(beta.cos(), beta.sin(), 0.0))
                    .abs()
                    > 0.99
            );
            // Width ≈ short side (chord of a 7.5° tilted jaw at most 1/cos 7.5° longer).
            assert!(
                g.width_m > 0.045 - 0.002 && g.width_m < 0.045 / f64::to_radians(7.5).cos() + 0.002,
                "{beta_deg}: w {}",
                g.width_m
            );
            assert!(g.quality > 0.5, "{beta_deg}: q {}", g.quality);
        }
    }

    #[test]
    fn estimated_table_matches_the_scene_and_given_plane_agrees() {
        let k = Intrinsics::d415_640x480();
        let depth = box_scene(&k, 0.5, (0.0, 0.0), 0.12, 0.06, 0.05, 0.3);
        let syn = AntipodalSynthesizer::default();
        let crop = crop_window(640, 480, &PreprocessConfig::default());
        let mut pts = Vec::new();
        for r in 0..300 {
            for c in 0..300 {
                let (u, v) = ((crop.x0_px + c) as u32, (crop.y0_px + r) as u32);
                let z = depth.at(u, v) as f64;
                pts.push(Some(Point3::from(k.pixel_ray(u as f64, v as f64) * z)));
            }
        }
        let plane = syn.table_plane(&pts).unwrap();
        // The table is z = 0.5 (normal −z, offset 0.5), not the box top at 0.45.
        assert!(plane.cam_normal.z < -0.9999, "{:?}", plane);
        assert!((plane.offset_m - 0.5).abs() < 1e-6, "{:?}", plane);
        let mut given = AntipodalSynthesizer::new(AntipodalConfig {
            table_plane: TablePlane::Given(plane),
            ..AntipodalConfig::default()
        });
        let (_, a) = given.synthesize(&depth, &k).unwrap();
        let (_, b) = AntipodalSynthesizer::default()
            .synthesize(&depth, &k)
            .unwrap();
        assert_eq!(a.map_px, b.map_px);
    }

    #[test]
    fn focused_window_sees_an_object_the_centred_window_cuts() {
        // A 480 px window on a 640 px wide image: a box at the left border is half outside the
        // centred window (columns 80..560), wholly inside one focused on it (columns 0..480).
        let k = Intrinsics::d415_640x480();
        let cfg = AntipodalConfig {
            crop_size_px: 480,
            crop_offset_px: (0, 0),
            ..AntipodalConfig::default()
        };
        let centre = (-0.2, 0.0); // 0.45 m away: u = 320 − 615·0.2/0.45 ≈ 47 px
        let depth = box_scene(&k, 0.5, centre, 0.09, 0.045, 0.05, 0.0);
        let mut syn = AntipodalSynthesizer::new(cfg);
        let off_centre =
            |g: &crate::grasp::Grasp| (g.cam_P_s.x - centre.0).hypot(g.cam_P_s.y - centre.1);
        let centred = syn.synthesize(&depth, &k).map(|(_, g)| off_centre(&g));
        assert!(
            centred.as_ref().map_or(true, |off| *off > 0.01),
            "{centred:?}"
        );
        syn.focus(&crate::grasp::Focus {
            image_px: Some(nalgebra::Point2::new(47.0, 240.0)),
            range_m: None,
            ..crate::grasp::Focus::default()
        });
        let (maps, g) = syn.synthesize(&depth, &k).unwrap();
        assert_eq!(maps.crop.x0_px, 0);
        assert!(off_centre(&g) < 0.01, "{} m off centre", off_centre(&g));
        // Focus cleared: the configured window again.
        syn.focus(&crate::grasp::Focus::default());
        assert_eq!(syn.grasp_maps(&depth, &k).unwrap().crop.x0_px, 80);
    }

    #[test]
    fn box_too_wide_for_the_hand_gives_no_grasp() {
        let k = Intrinsics::d415_640x480();
        let depth = box_scene(&k, 0.5, (0.0, 0.0), 0.11, 0.09, 0.05, 0.0);
        let mut syn = AntipodalSynthesizer::default();
        let maps = syn.grasp_maps(&depth, &k).unwrap();
        assert!(maps.quality.iter().all(|&q| q == 0.0));
    }

    #[test]
    fn flat_table_only_and_bad_input_are_errors_or_empty() {
        let k = Intrinsics::d415_640x480();
        let mut table = DepthImage::new(640, 480);
        table.data_m.iter_mut().for_each(|d| *d = 0.5);
        let mut syn = AntipodalSynthesizer::default();
        let maps = syn.grasp_maps(&table, &k).unwrap();
        assert!(maps.quality.iter().all(|&q| q == 0.0));
        assert!(matches!(
            syn.grasp_maps(&DepthImage::new(640, 480), &k),
            Err(GraspError::NoValidDepth)
        ));
        assert!(matches!(
            syn.grasp_maps(&DepthImage::new(320, 240), &k),
            Err(GraspError::InvalidInput(_))
        ));
    }

    #[test]
    fn chords_measure_runs_and_flag_window_edges() {
        // One row: outside, bg, 3 object, bg, 2 object touching outside; padded to 9x9.
        let row = [
            OUTSIDE, BACKGROUND, OBJECT, OBJECT, OBJECT, BACKGROUND, OBJECT, OBJECT, OUTSIDE,
        ];
        let mut state = vec![OUTSIDE; 81];
        state[..9].copy_from_slice(&row);
        let (mut first, mut last) = (vec![0i16; 81], vec![0i16; 81]);
        row_chords(&state, 9, 0..9, &mut first, &mut last);
        assert_eq!(&first[..9], &[-1, -1, 2, 2, 2, -1, -1, -1, -1]);
        assert_eq!(&last[..9], &[-1, -1, 4, 4, 4, -1, -1, -1, -1]);
        assert_eq!(centredness(3, 2, 4), 1.0);
        assert!((centredness(2, 2, 4) - 1.0 / 3.0).abs() < 1e-12);
        assert!((flatness(0.5, 0.5) - (-1.0f64).exp()).abs() < 1e-12);
    }

    #[test]
    fn antipodality_from_face_tilt() {
        // A parallelogram: left face tilted by 1 column per 4 rows (t = 0.25), right face
        // vertical; and a triangle corner whose faces tilt by 1 per row (t = 1).
        let d = 20;
        let mut state = vec![BACKGROUND; d * d];
        for y in 0..d {
            for x in 4 + y / 4..15 {
                state[y * d + x] = OBJECT;
            }
        }
        let (mut first, mut last) = (vec![0i16; d * d], vec![0i16; d * d]);
        row_chords(&state, d, 0..d, &mut first, &mut last);
        let a = antipodality(&first, &last, d, 10, 10, 4, 0.5);
        assert!((a - (1.0 - 0.25 / 0.5)).abs() < 1e-12, "{a}");
        // Too close to the end of the faces for a pad: 0.
        assert_eq!(antipodality(&first, &last, d, 10, 1, 4, 0.5), 0.0);
        let mut corner = vec![BACKGROUND; d * d];
        for y in 0..d {
            for x in (10 - y.min(9))..=(10 + y.min(9)) {
                corner[y * d + x] = OBJECT;
            }
        }
        row_chords(&corner, d, 0..d, &mut first, &mut last);
        assert_eq!(antipodality(&first, &last, d, 10, 5, 2, 0.5), 0.0);
    }

    #[test]
    fn least_squares_plane_recovers_a_tilted_plane() {
        let n = Vector3::new(0.1, -0.2, -1.0).normalize();
        let p0 = Point3::new(0.0, 0.0, 0.6);
        let (e1, e2) = (
            n.cross(&Vector3::x()).normalize(),
            n.cross(&n.cross(&Vector3::x())).normalize(),
        );
        let pts: Vec<Point3<f64>> = (0..50)
            .map(|i| p0 + e1 * (i % 7) as f64 * 0.01 + e2 * (i / 7) as f64 * 0.01)
            .collect();
        let plane = fit_plane_least_squares(&pts).unwrap();
        assert!(plane.cam_normal.dot(&n) > 1.0 - 1e-9);
        assert!(plane.height_m(&p0).abs() < 1e-9);
        assert!(plane.offset_m > 0.0);
    }
}

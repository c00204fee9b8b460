//! Θ from one image: the object mask from depth, detection in a region of interest (optionally
//! down-scaled), the strongest features with the goal-view quota, and their depth.

use super::{Descriptors, DetectorConfig, Feature, FeatureDetector, FeatureSet};
use crate::{ms_since, PerceptionError};
use hal::{DepthImage, Intrinsics, RgbImage};
use nalgebra::{Point2, Unit, Vector3};
use opencv::core::{KeyPoint, Mat, Rect, Scalar, Size, CV_8U};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};
use std::time::Instant;

/// Which pixels belong to the object (built per frame from the current geometry).
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum MaskRule {
    /// Every pixel (of the region of interest).
    Everything,
    /// Pixels whose depth back-projects to a point more than `min_height_m` above the table
    /// plane `{P : n·P = offset_m}` (camera frame, `n` pointing away from the table, towards the
    /// camera). Pixels without valid depth are excluded.
    AboveTable {
        cam_normal: Unit<Vector3<f64>>,
        offset_m: f64,
        min_height_m: f64,
    },
    /// A disc around the current grasp point.
    AroundPixel {
        center_px: Point2<f64>,
        radius_px: f64,
    },
}

/// Extraction parameters (configuration).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct ExtractionConfig {
    /// `n`: how many of the strongest features to keep.
    pub n_features: usize,
    /// Of the `n`, at least this many (when available) are taken inside the goal-view footprint.
    pub min_in_goal_view: usize,
    /// Depth of a feature: median of the valid depths within this radius (pixels) of `pᵢ`.
    pub depth_radius_px: u32,
    /// No depth (`zᵢ = None`) when the valid depths in that window spread more than this: the
    /// feature straddles a depth edge (object silhouette, box edge) and its depth is ambiguous.
    pub max_depth_spread_m: Option<f64>,
    /// Discard keypoints whose diameter exceeds this, in pixels of the detection image (the
    /// detector's own size unit; SIFT: 2 × 1.6σ-ish blob diameter): the centre of a large-scale
    /// blob is poorly localised (on exact views, 2–5 px errors for diameters of 12–60 px), too
    /// coarse for the 2 px the servo needs.
    pub max_size_px: Option<f32>,
    pub detector: DetectorConfig,
}

impl Default for ExtractionConfig {
    fn default() -> Self {
        Self {
            n_features: 300,
            min_in_goal_view: 100,
            depth_radius_px: 1,
            max_depth_spread_m: Some(0.01),
            max_size_px: Some(12.0),
            detector: DetectorConfig::default(),
        }
    }
}

/// A rectangle in full-resolution pixels (`x`, `y` of the top-left pixel, size in pixels).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RoiPx {
    pub x: u32,
    pub y: u32,
    pub width: u32,
    pub height: u32,
}

impl RoiPx {
    pub fn full(width: u32, height: u32) -> Self {
        Self {
            x: 0,
            y: 0,
            width,
            height,
        }
    }

    /// Bounding box of `points` grown by `margin_px`, clipped to a `width × height` image; `None`
    /// when no finite point is given or the box misses the image.
    pub fn around(
        points: impl IntoIterator<Item = Point2<f64>>,
        margin_px: f64,
        width: u32,
        height: u32,
    ) -> Option<Self> {
        let (mut lo_x, mut lo_y, mut hi_x, mut hi_y) = (f64::MAX, f64::MAX, f64::MIN, f64::MIN);
        for p in points
            .into_iter()
            .filter(|p| p.x.is_finite() && p.y.is_finite())
        {
            lo_x = lo_x.min(p.x);
            lo_y = lo_y.min(p.y);
            hi_x = hi_x.max(p.x);
            hi_y = hi_y.max(p.y);
        }
        if lo_x > hi_x {
            return None;
        }
        let x0 = (lo_x - margin_px).floor().max(0.0);
        let y0 = (lo_y - margin_px).floor().max(0.0);
        let x1 = (hi_x + margin_px).ceil().min(width as f64 - 1.0);
        let y1 = (hi_y + margin_px).ceil().min(height as f64 - 1.0);
        if x1 < x0 || y1 < y0 {
            return None;
        }
        Some(Self {
            x: x0 as u32,
            y: y0 as u32,
            width: (x1 - x0) as u32 + 1,
            height: (y1 - y0) as u32 + 1,
        })
    }
}

/// Per-frame inputs besides the configuration.
#[derive(Debug, Clone, Copy)]
pub struct ExtractionInput<'a> {
    pub image: &'a RgbImage,
    /// Depth registered to `image`; features get `z_m` from it when present.
    pub depth: Option<&'a DepthImage>,
    pub intrinsics: &'a Intrinsics,
    pub mask: MaskRule,
    /// Detect only inside this rectangle (whole image when `None`).
    pub roi: Option<RoiPx>,
    /// Detection runs on the region resized by this factor (`1` full resolution, `0.5` one
    /// pyramid level down). Must be in `(0, 1]`.
    pub scale: f64,
    /// The goal view's footprint in this image (a convex polygon), for the selection quota.
    pub goal_footprint: Option<&'a [Point2<f64>]>,
}

/// Counts and per-stage times of one extraction.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ExtractionDiagnostics {
    /// Mask pixels (in the detection image).
    pub n_mask_px: usize,
    pub n_detected: usize,
    /// Detections discarded by `max_size_px`.
    pub n_too_large: usize,
    pub n_detected_in_goal_view: usize,
    pub n_selected: usize,
    pub n_selected_in_goal_view: usize,
    pub n_with_depth: usize,
    pub t_prepare_ms: f64,
    pub t_detect_ms: f64,
    pub t_select_ms: f64,
    pub t_total_ms: f64,
}

/// Extracts Θ (eq. (3)) from one image: detect on the masked (ROI, scaled) image, keep
/// the `n` strongest with the goal-view quota, attach depth. An empty Θ (with the reason visible
/// in the diagnostics counts) is a valid result, e.g. for a texture-less or fully masked image.
pub fn extract_features(
    detector: &mut dyn FeatureDetector,
    config: &ExtractionConfig,
    input: &ExtractionInput<'_>,
) -> Result<(FeatureSet, ExtractionDiagnostics), PerceptionError> {
    let t0 = Instant::now();
    let mut diag = ExtractionDiagnostics::default();
    let (w, h) = (input.image.width, input.image.height);
    if input.image.data.len() != (w * h * 3) as usize || w == 0 || h == 0 {
        return Err(PerceptionError::InvalidInput(format!(
            "RGB buffer of {} bytes does not match {w}x{h}",
            input.image.data.len()
        )));
    }
    if let Some(d) = input.depth {
        if d.width != w || d.height != h || d.data_m.len() != (w * h) as usize {
            return Err(PerceptionError::InvalidInput(format!(
                "depth image {}x{} does not match colour image {w}x{h}",
                d.width, d.height
            )));
        }
    }
    if !(input.scale > 0.0 && input.scale <= 1.0) {
        return Err(PerceptionError::InvalidInput(format!(
            "detection scale must be in (0, 1], got {}",
            input.scale
        )));
    }
    let roi = input.roi.unwrap_or(RoiPx::full(w, h));
    if roi.width == 0 || roi.height == 0 || roi.x + roi.width > w || roi.y + roi.height > h {
        return Err(PerceptionError::InvalidInput(format!(
            "ROI {roi:?} is empty or outside the {w}x{h} image"
        )));
    }
    let kind = detector.kind();
    let empty = |diag: ExtractionDiagnostics| {
        let theta = FeatureSet {
            kind,
            features: Vec::new(),
            descriptors: Descriptors::empty_like(kind),
            image_width_px: w,
            image_height_px: h,
        };
        (theta, diag)
    };

    // Grey image of the ROI, then the pyramid level.
    let gray_full = input.image.to_gray();
    let gray = Mat::new_rows_cols_with_data(h as i32, w as i32, &gray_full)?;
    let rect = Rect::new(
        roi.x as i32,
        roi.y as i32,
        roi.width as i32,
        roi.height as i32,
    );
    let gray_roi = Mat::roi(&gray, rect)?.try_clone()?;
    let (det_w, det_h) = (
        ((roi.width as f64 * input.scale).round() as i32).max(1),
        ((roi.height as f64 * input.scale).round() as i32).max(1),
    );
    let sx = det_w as f64 / roi.width as f64;
    let sy = det_h as f64 / roi.height as f64;
    let det_img = if det_w == roi.width as i32 && det_h == roi.height as i32 {
        gray_roi
    } else {
        let mut out = Mat::default();
        opencv::imgproc::resize(
            &gray_roi,
            &mut out,
            Size::new(det_w, det_h),
            0.0,
            0.0,
            opencv::imgproc::INTER_AREA,
        )?;
        out
    };
    // Detection-image pixel -> full-resolution pixel (pixel centres at integers).
    let to_full = |x: f64, y: f64| {
        Point2::new(
            roi.x as f64 + (x + 0.5) / sx - 0.5,
            roi.y as f64 + (y + 0.5) / sy - 0.5,
        )
    };
    let mask = build_mask(input, det_w, det_h, &to_full)?;
    diag.n_mask_px = match &mask {
        Some(m) => opencv::core::count_non_zero(m)? as usize,
        None => (det_w * det_h) as usize,
    };
    diag.t_prepare_ms = ms_since(t0);
    if diag.n_mask_px == 0 {
        diag.t_total_ms = ms_since(t0);
        return Ok(empty(diag));
    }

    let t1 = Instant::now();
    let no_mask = Mat::default();
    // Without a mask or a goal-view quota the strongest keypoints are all that is kept, so only
    // those need descriptors ("lazy" descriptors): ask for half as many again to leave room for
    // the size cap.
    let limit = (mask.is_none() && input.goal_footprint.is_none())
        .then_some(config.n_features + config.n_features / 2);
    let (keypoints, descriptors) =
        detector.detect_and_compute(&det_img, mask.as_ref().unwrap_or(&no_mask), limit)?;
    diag.t_detect_ms = ms_since(t1);
    diag.n_detected = keypoints.len();

    let t2 = Instant::now();
    let candidates: Vec<(usize, KeyPoint, Point2<f64>)> = keypoints
        .iter()
        .enumerate()
        .filter(|(_, kp)| config.max_size_px.is_none_or(|m| kp.size() <= m))
        .map(|(i, kp)| {
            let p = to_full(kp.pt().x as f64, kp.pt().y as f64);
            (i, kp, p)
        })
        .collect();
    diag.n_too_large = diag.n_detected - candidates.len();
    let in_view: Vec<bool> = candidates
        .iter()
        .map(|(_, _, p)| {
            input
                .goal_footprint
                .is_some_and(|poly| point_in_convex(poly, p))
        })
        .collect();
    diag.n_detected_in_goal_view = in_view.iter().filter(|b| **b).count();
    let responses: Vec<f32> = candidates.iter().map(|(_, kp, _)| kp.response()).collect();
    let chosen = select_strongest(
        &responses,
        &in_view,
        config.n_features,
        config.min_in_goal_view,
    );
    let mut features = Vec::with_capacity(chosen.len());
    for &c in &chosen {
        let (_, kp, p) = &candidates[c];
        let z_m = input
            .depth
            .and_then(|d| depth_at(d, p, config.depth_radius_px, config.max_depth_spread_m));
        features.push(Feature {
            p_px: *p,
            z_m,
            response: kp.response(),
            size_px: (kp.size() as f64 / sx) as f32,
            angle_deg: kp.angle(),
        });
    }
    diag.n_selected = features.len();
    diag.n_selected_in_goal_view = chosen.iter().filter(|&&c| in_view[c]).count();
    diag.n_with_depth = features.iter().filter(|f| f.z_m.is_some()).count();
    let rows: Vec<usize> = chosen.iter().map(|&c| candidates[c].0).collect();
    let descriptors = if rows.is_empty() {
        Descriptors::empty_like(detector.kind())
    } else {
        Descriptors::from_mat(&descriptors, &rows)?
    };
    diag.t_select_ms = ms_since(t2);
    diag.t_total_ms = ms_since(t0);
    Ok((
        FeatureSet {
            kind: detector.kind(),
            features,
            descriptors,
            image_width_px: w,
            image_height_px: h,
        },
        diag,
    ))
}

/// Indices of the `n` strongest candidates (by `responses`, descending; ties by index), of which
/// at least `min_in_view` (when that many exist) have `in_view` set. Returned strongest first.
pub fn select_strongest(
    responses: &[f32],
    in_view: &[bool],
    n: usize,
    min_in_view: usize,
) -> Vec<usize> {
    let mut order: Vec<usize> = (0..responses.len()).collect();
    order.sort_by(|&a, &b| responses[b].total_cmp(&responses[a]).then(a.cmp(&b)));
    let mut taken = vec![false; responses.len()];
    let mut chosen = Vec::with_capacity(n.min(responses.len()));
    for &i in order
        .iter()
        .filter(|&&i| in_view[i])
        .take(min_in_view.min(n))
    {
        taken[i] = true;
        chosen.push(i);
    }
    for &i in &order {
        if chosen.len() >= n {
            break;
        }
        if !taken[i] {
            taken[i] = true;
            chosen.push(i);
        }
    }
    chosen.sort_by(|&a, &b| responses[b].total_cmp(&responses[a]).then(a.cmp(&b)));
    chosen
}

/// Depth at sub-pixel `p`: inverse depth interpolated bilinearly from the four surrounding
/// pixels (exact on a plane, where 1/Z is affine in the image) when all four are valid, else the
/// median of the valid depths within `radius_px` of the nearest pixel. `None` if no depth is
/// valid there or the valid depths within `radius_px` spread more than `max_spread_m`.
pub fn depth_at(
    depth: &DepthImage,
    p: &Point2<f64>,
    radius_px: u32,
    max_spread_m: Option<f64>,
) -> Option<f64> {
    if !(p.x.is_finite() && p.y.is_finite()) {
        return None;
    }
    let valid = |u: i64, v: i64| -> Option<f32> {
        if u < 0 || v < 0 || u >= depth.width as i64 || v >= depth.height as i64 {
            return None;
        }
        let d = depth.at(u as u32, v as u32);
        (d.is_finite() && d > 0.0).then_some(d)
    };
    let (cu, cv) = (p.x.round() as i64, p.y.round() as i64);
    let r = radius_px as i64;
    let mut vals: Vec<f32> = Vec::with_capacity(((2 * r + 1) * (2 * r + 1)) as usize);
    for v in (cv - r)..=(cv + r) {
        for u in (cu - r)..=(cu + r) {
            vals.extend(valid(u, v));
        }
    }
    if vals.is_empty() {
        return None;
    }
    vals.sort_by(f32::total_cmp);
    let spread = (vals[vals.len() - 1] - vals[0]) as f64;
    if max_spread_m.is_some_and(|m| spread > m) {
        return None;
    }
    let (u0, v0) = (p.x.floor() as i64, p.y.floor() as i64);
    let (fu, fv) = (p.x - u0 as f64, p.y - v0 as f64);
    let corners = [
        (valid(u0, v0), (1.0 - fu) * (1.0 - fv)),
        (valid(u0 + 1, v0), fu * (1.0 - fv)),
        (valid(u0, v0 + 1), (1.0 - fu) * fv),
        (valid(u0 + 1, v0 + 1), fu * fv),
    ];
    if corners.iter().all(|(d, _)| d.is_some()) {
        let inv: f64 = corners
            .iter()
            .map(|(d, w)| w / d.map_or(1.0, |d| d as f64))
            .sum();
        return Some(1.0 / inv);
    }
    Some(vals[vals.len() / 2] as f64)
}

/// Whether `p` is inside (or on) the convex polygon `poly` (either winding).
pub fn point_in_convex(poly: &[Point2<f64>], p: &Point2<f64>) -> bool {
    if poly.len() < 3 {
        return false;
    }
    let mut sign = 0.0f64;
    for i in 0..poly.len() {
        let a = poly[i];
        let b = poly[(i + 1) % poly.len()];
        let cross = (b - a).perp(&(p - a));
        if cross.abs() < 1e-12 {
            continue;
        }
        if sign == 0.0 {
            sign = cross.signum();
        } else if cross.signum() != sign {
            return false;
        }
    }
    true
}

/// The object mask in detection-image pixels, `None` for "everything".
fn build_mask(
    input: &ExtractionInput<'_>,
    det_w: i32,
    det_h: i32,
    to_full: &dyn Fn(f64, f64) -> Point2<f64>,
) -> Result<Option<Mat>, PerceptionError> {
    let mut mask = Mat::new_rows_cols_with_default(det_h, det_w, CV_8U, Scalar::all(0.0))?;
    match input.mask {
        MaskRule::Everything => return Ok(None),
        MaskRule::AroundPixel {
            center_px,
            radius_px,
        } => {
            if !(center_px.x.is_finite() && center_px.y.is_finite() && radius_px.is_finite()) {
                return Err(PerceptionError::InvalidInput(
                    "mask centre or radius is not finite".into(),
                ));
            }
            for y in 0..det_h {
                let row = mask.at_row_mut::<u8>(y)?;
                for (x, m) in row.iter_mut().enumerate() {
                    let p = to_full(x as f64, y as f64);
                    if (p - center_px).norm() <= radius_px {
                        *m = 255;
                    }
                }
            }
        }
        MaskRule::AboveTable {
            cam_normal,
            offset_m,
            min_height_m,
        } => {
            let depth = input.depth.ok_or_else(|| {
                PerceptionError::InvalidInput("the above-table mask needs a depth image".into())
            })?;
            if !(offset_m.is_finite() && min_height_m.is_finite()) {
                return Err(PerceptionError::InvalidInput(
                    "table plane is not finite".into(),
                ));
            }
            for y in 0..det_h {
                let row = mask.at_row_mut::<u8>(y)?;
                for (x, m) in row.iter_mut().enumerate() {
                    let p = to_full(x as f64, y as f64);
                    let (u, v) = (p.x.round(), p.y.round());
                    if u < 0.0 || v < 0.0 || u >= depth.width as f64 || v >= depth.height as f64 {
                        continue;
                    }
                    let z = depth.at(u as u32, v as u32);
                    if !(z.is_finite() && z > 0.0) {
                        continue;
                    }
                    let cam_p = input.intrinsics.pixel_ray(p.x, p.y) * z as f64;
                    if cam_normal.dot(&cam_p) - offset_m > min_height_m {
                        *m = 255;
                    }
                }
            }
        }
    }
    Ok(Some(mask))
}

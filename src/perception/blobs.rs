//! Binary blob features for Experiment 1: a printed target of dark blobs of distinct sizes and
//! shapes on white paper, analysed with classical binary vision (threshold, connected components,
//! moments). No descriptors: blobs are corresponded by identity, i.e. by their relative size and
//! their shape, both invariant to the scale change between the Handover view and later views.

use std::time::Instant;

use hal::RgbImage;
use nalgebra::Point2;
use opencv::core::{Mat, Point, Rect, Scalar, Vector, CV_32S};
use opencv::imgproc;
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::Feature;
use super::PerceptionError;

/// How the grey image is binarised (dark pixels become foreground).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub enum BlobThreshold {
    /// Otsu's threshold, chosen per image.
    Otsu,
    /// Pixels with grey level `<= t` are foreground.
    Fixed(u8),
}

#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BlobConfig {
    pub threshold: BlobThreshold,
    /// Smaller components are noise.
    pub min_area_px: f64,
    /// Larger components (as a share of the image) are background, e.g. the table.
    pub max_area_fraction: f64,
    /// Drop components touching the image border (cut blobs have wrong area and shape).
    pub reject_border: bool,
}

impl Default for BlobConfig {
    fn default() -> Self {
        Self {
            threshold: BlobThreshold::Otsu,
            min_area_px: 30.0,
            max_area_fraction: 0.25,
            reject_border: true,
        }
    }
}

/// One dark connected component.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Blob {
    /// Centroid (first moments), full-resolution pixels.
    pub centroid_px: Point2<f64>,
    pub area_px: f64,
    /// Length of the outer contour.
    pub perimeter_px: f64,
    /// `4π A / P²`: 1 for a disc, ≈0.785 for a square, ≈0.6 for an equilateral triangle (digital
    /// contours read a few percent higher).
    pub circularity: f64,
    /// Hu's seven moment invariants of the component.
    pub hu: [f64; 7],
}

impl Blob {
    /// The blob as a point feature of Θ (no descriptor), e.g. for goal prediction; depth from
    /// the caller.
    pub fn as_feature(&self, z_m: Option<f64>) -> Feature {
        Feature {
            p_px: self.centroid_px,
            z_m,
            response: self.area_px as f32,
            size_px: (self.area_px.sqrt() * 2.0 / std::f64::consts::PI.sqrt()) as f32,
            angle_deg: 0.0,
        }
    }

    /// Scale- and rotation-invariant shape signature: circularity, Hu's first invariant (spread:
    /// 1/2π for a disc, 1/6 for a square, 0.19 for an equilateral triangle) and the square root of
    /// the second (elongation; 0 for shapes with 3- or 4-fold symmetry). Used linearly: the log of
    /// the second invariant is unstable for the near-zero values of symmetric shapes.
    pub fn shape_signature(&self) -> [f64; 3] {
        [self.circularity, self.hu[0], self.hu[1].max(0.0).sqrt()]
    }
}

/// Counts and times of one call of [`detect_blobs`].
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct BlobDiagnostics {
    pub threshold_used: f64,
    /// Components other than the background label.
    pub n_components: usize,
    pub n_too_small: usize,
    pub n_too_large: usize,
    pub n_on_border: usize,
    pub n_blobs: usize,
    pub t_threshold_ms: f64,
    pub t_components_ms: f64,
    pub t_shape_ms: f64,
    pub t_total_ms: f64,
}

fn ms_since(t: Instant) -> f64 {
    t.elapsed().as_secs_f64() * 1e3
}

/// Threshold, connected components (8-connected), and per component centroid, area, perimeter,
/// circularity and Hu moments. Blobs are returned largest first.
pub fn detect_blobs(
    image: &RgbImage,
    config: &BlobConfig,
) -> Result<(Vec<Blob>, BlobDiagnostics), PerceptionError> {
    let t0 = Instant::now();
    let (w, h) = (image.width as i32, image.height as i32);
    if image.data.len() != (image.width * image.height * 3) as usize || w == 0 || h == 0 {
        return Err(PerceptionError::InvalidInput(format!(
            "RGB buffer of {} bytes does not match {w}x{h}",
            image.data.len()
        )));
    }
    let mut d = BlobDiagnostics::default();
    let gray_data = image.to_gray();
    let gray = Mat::new_rows_cols_with_data(h, w, &gray_data)?;
    let mut binary = Mat::default();
    d.threshold_used = match config.threshold {
        BlobThreshold::Otsu => imgproc::threshold(
            &gray,
            &mut binary,
            0.0,
            255.0,
            imgproc::THRESH_BINARY_INV | imgproc::THRESH_OTSU,
        )?,
        BlobThreshold::Fixed(t) => imgproc::threshold(
            &gray,
            &mut binary,
            t as f64,
            255.0,
            imgproc::THRESH_BINARY_INV,
        )?,
    };
    d.t_threshold_ms = ms_since(t0);

    let t1 = Instant::now();
    let mut labels = Mat::default();
    let mut stats = Mat::default();
    let mut centroids = Mat::default();
    let n_labels = imgproc::connected_components_with_stats(
        &binary,
        &mut labels,
        &mut stats,
        &mut centroids,
        8,
        CV_32S,
    )?;
    d.n_components = (n_labels - 1).max(0) as usize;
    d.t_components_ms = ms_since(t1);

    let t2 = Instant::now();
    let max_area = config.max_area_fraction * (w as f64) * (h as f64);
    let mut blobs = Vec::new();
    for label in 1..n_labels {
        let stat = |c: i32| -> Result<i32, PerceptionError> { Ok(*stats.at_2d::<i32>(label, c)?) };
        let (x, y, bw, bh) = (
            stat(imgproc::CC_STAT_LEFT)?,
            stat(imgproc::CC_STAT_TOP)?,
            stat(imgproc::CC_STAT_WIDTH)?,
            stat(imgproc::CC_STAT_HEIGHT)?,
        );
        let area = stat(imgproc::CC_STAT_AREA)? as f64;
        if area < config.min_area_px {
            d.n_too_small += 1;
            continue;
        }
        if area > max_area {
            d.n_too_large += 1;
            continue;
        }
        if config.reject_border && (x == 0 || y == 0 || x + bw >= w || y + bh >= h) {
            d.n_on_border += 1;
            continue;
        }
        // The component alone, in its bounding box padded by one pixel so contours close.
        let rect = Rect::new(x, y, bw, bh);
        let lab_roi = Mat::roi(&labels, rect)?;
        let mut comp = Mat::default();
        opencv::core::compare(
            &lab_roi,
            &Scalar::all(label as f64),
            &mut comp,
            opencv::core::CMP_EQ,
        )?;
        let mut padded = Mat::default();
        opencv::core::copy_make_border(
            &comp,
            &mut padded,
            1,
            1,
            1,
            1,
            opencv::core::BORDER_CONSTANT,
            Scalar::all(0.0),
        )?;
        let m = imgproc::moments(&padded, true)?;
        if m.m00 <= 0.0 {
            continue;
        }
        let mut hu = [0.0f64; 7];
        imgproc::hu_moments(m, &mut hu)?;
        let mut contours = Vector::<Vector<Point>>::new();
        imgproc::find_contours(
            &padded,
            &mut contours,
            imgproc::RETR_EXTERNAL,
            imgproc::CHAIN_APPROX_NONE,
            Point::new(0, 0),
        )?;
        let mut perimeter = 0.0f64;
        for c in contours.iter() {
            perimeter = perimeter.max(imgproc::arc_length(&c, true)?);
        }
        let circularity = if perimeter > 0.0 {
            4.0 * std::f64::consts::PI * m.m00 / (perimeter * perimeter)
        } else {
            0.0
        };
        // Centroid of pixel centres: padded coordinate q maps to image coordinate x + q - 1.
        blobs.push(Blob {
            centroid_px: Point2::new(
                x as f64 + m.m10 / m.m00 - 1.0,
                y as f64 + m.m01 / m.m00 - 1.0,
            ),
            area_px: m.m00,
            perimeter_px: perimeter,
            circularity,
            hu,
        });
    }
    blobs.sort_by(|a, b| b.area_px.total_cmp(&a.area_px));
    d.n_blobs = blobs.len();
    d.t_shape_ms = ms_since(t2);
    d.t_total_ms = ms_since(t0);
    Ok((blobs, d))
}

/// Weights and gate of the identity cost used by [`correspond_blobs`].
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct BlobMatchConfig {
    /// Weight of `|ln(a_cur / a_ref) − s|`, `s` the common log-scale between the two views.
    pub area_weight: f64,
    /// Weight of the circularity difference.
    pub circularity_weight: f64,
    /// Weight of the Hu-invariant differences (see [`Blob::shape_signature`]).
    pub hu_weight: f64,
    /// Pairs costlier than this are not matched.
    pub max_cost: f64,
}

impl Default for BlobMatchConfig {
    fn default() -> Self {
        Self {
            area_weight: 1.0,
            circularity_weight: 4.0,
            hu_weight: 5.0,
            max_cost: 1.0,
        }
    }
}

/// A correspondence between `reference[ref_index]` and `current[cur_index]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BlobMatch {
    pub ref_index: usize,
    pub cur_index: usize,
    pub cost: f64,
}

/// Identity cost of pairing `a` (reference) with `b` (current) given the log-scale `s` between
/// the views.
pub fn blob_identity_cost(a: &Blob, b: &Blob, log_scale: f64, config: &BlobMatchConfig) -> f64 {
    let sa = a.shape_signature();
    let sb = b.shape_signature();
    config.area_weight * ((b.area_px / a.area_px).ln() - log_scale).abs()
        + config.circularity_weight * (sa[0] - sb[0]).abs()
        + config.hu_weight * ((sa[1] - sb[1]).abs() + (sa[2] - sb[2]).abs())
}

fn median(mut v: Vec<f64>) -> Option<f64> {
    if v.is_empty() {
        return None;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    })
}

/// Corresponds blobs by identity: relative size and shape, no positions. The common scale
/// between the views (`s = ln(area ratio)`) starts as the ratio of the median areas, then is
/// re-estimated from the matched pairs; pairs are assigned greedily by increasing cost, each
/// blob at most once, and pairs above `max_cost` are left unmatched. Sorted by `ref_index`.
pub fn correspond_blobs(
    reference: &[Blob],
    current: &[Blob],
    config: &BlobMatchConfig,
) -> Vec<BlobMatch> {
    let ok = |b: &Blob| b.area_px > 0.0 && b.area_px.is_finite() && b.circularity.is_finite();
    let (Some(mr), Some(mc)) = (
        median(
            reference
                .iter()
                .filter(|b| ok(b))
                .map(|b| b.area_px.ln())
                .collect(),
        ),
        median(
            current
                .iter()
                .filter(|b| ok(b))
                .map(|b| b.area_px.ln())
                .collect(),
        ),
    ) else {
        return Vec::new();
    };
    let mut log_scale = mc - mr;
    let mut result = Vec::new();
    for _ in 0..3 {
        let mut pairs: Vec<BlobMatch> = Vec::new();
        for (i, a) in reference.iter().enumerate().filter(|(_, b)| ok(b)) {
            for (j, b) in current.iter().enumerate().filter(|(_, b)| ok(b)) {
                let cost = blob_identity_cost(a, b, log_scale, config);
                if cost <= config.max_cost {
                    pairs.push(BlobMatch {
                        ref_index: i,
                        cur_index: j,
                        cost,
                    });
                }
            }
        }
        pairs.sort_by(|p, q| p.cost.total_cmp(&q.cost));
        let mut used_r = vec![false; reference.len()];
        let mut used_c = vec![false; current.len()];
        result.clear();
        for p in pairs {
            if !used_r[p.ref_index] && !used_c[p.cur_index] {
                used_r[p.ref_index] = true;
                used_c[p.cur_index] = true;
                result.push(p);
            }
        }
        match median(
            result
                .iter()
                .map(|p| (current[p.cur_index].area_px / reference[p.ref_index].area_px).ln())
                .collect(),
        ) {
            Some(s) => log_scale = s,
            None => break,
        }
    }
    result.sort_by_key(|p| p.ref_index);
    result
}

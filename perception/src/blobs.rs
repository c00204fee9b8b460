//! Binary blob features for Experiment 1: a printed target of dark blobs of distinct sizes and
//! shapes on white paper, analysed with classical binary vision (threshold, connected components,
//! moments). No descriptors: blobs are corresponded by identity, i.e. by their relative size and
//! their shape, both invariant to the scale change between the Handover view and later views.

use crate::median;
use crate::ms_since;
use std::time::Instant;

use hal::{Intrinsics, RgbImage};
use nalgebra::{Point2, Unit, Vector3};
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
    /// Area on the target's plane, when the plane is known (see [`Blob::on_plane`]).
    pub plane_area_m2: Option<f64>,
}

impl Blob {
    /// The blob with its area measured on the plane `{P : n·P = offset_m}` (camera frame), e.g.
    /// the table from the arm's odometry: an image area element at a plane point `P` is
    /// `f_x f_y |n·P| / Z³` times the plane's, so `A = area_px · Z³ / (f_x f_y |offset|)` with `P`
    /// where the centroid's ray meets the plane. This removes the perspective scale change
    /// across the view that makes a near small blob look as large as a far bigger one.
    /// `plane_area_m2` stays `None` if the ray does not meet the plane in front of the camera.
    pub fn on_plane(
        mut self,
        intrinsics: &Intrinsics,
        cam_normal: &Unit<Vector3<f64>>,
        offset_m: f64,
    ) -> Self {
        let r = intrinsics.pixel_ray(self.centroid_px.x, self.centroid_px.y);
        let nr = cam_normal.dot(&r);
        self.plane_area_m2 = None;
        if nr.abs() > 1e-12 && offset_m.is_finite() && offset_m != 0.0 {
            let z = offset_m / nr;
            if z > 0.0 {
                self.plane_area_m2 = Some(
                    self.area_px * z.powi(3)
                        / (intrinsics.fx_px * intrinsics.fy_px * offset_m.abs()),
                );
            }
        }
        self
    }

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
            plane_area_m2: None,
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

/// The size compared by [`correspond_blobs`]: plane area when known, else image area.
fn blob_size(b: &Blob, use_plane: bool) -> f64 {
    match (use_plane, b.plane_area_m2) {
        (true, Some(a)) => a,
        _ => b.area_px,
    }
}

/// Identity cost of pairing `a` (reference) with `b` (current) given the log-scale `s` between
/// their sizes (plane areas when `use_plane`, else image areas).
pub fn blob_identity_cost(
    a: &Blob,
    b: &Blob,
    log_scale: f64,
    use_plane: bool,
    config: &BlobMatchConfig,
) -> f64 {
    let sa = a.shape_signature();
    let sb = b.shape_signature();
    config.area_weight
        * ((blob_size(b, use_plane) / blob_size(a, use_plane)).ln() - log_scale).abs()
        + config.circularity_weight * (sa[0] - sb[0]).abs()
        + config.hu_weight * ((sa[1] - sb[1]).abs() + (sa[2] - sb[2]).abs())
}

/// Minimum-total-cost assignment of each row to a distinct column (requires rows ≤ columns and
/// finite costs): the Hungarian algorithm with row/column potentials, O(n² m). Returns the
/// column of each row.
pub fn min_cost_assignment(cost: &[Vec<f64>]) -> Vec<usize> {
    let n = cost.len();
    let m = cost.first().map_or(0, |r| r.len());
    if n == 0 || n > m {
        return Vec::new();
    }
    let (mut u, mut v) = (vec![0.0f64; n + 1], vec![0.0f64; m + 1]);
    // p[j]: row (1-based) assigned to column j; column 0 is a virtual start.
    let (mut p, mut way) = (vec![0usize; m + 1], vec![0usize; m + 1]);
    for i in 1..=n {
        p[0] = i;
        let mut j0 = 0;
        let mut minv = vec![f64::INFINITY; m + 1];
        let mut used = vec![false; m + 1];
        loop {
            used[j0] = true;
            let i0 = p[j0];
            let (mut delta, mut j1) = (f64::INFINITY, 0);
            for j in 1..=m {
                if !used[j] {
                    let cur = cost[i0 - 1][j - 1] - u[i0] - v[j];
                    if cur < minv[j] {
                        minv[j] = cur;
                        way[j] = j0;
                    }
                    if minv[j] < delta {
                        delta = minv[j];
                        j1 = j;
                    }
                }
            }
            for j in 0..=m {
                if used[j] {
                    u[p[j]] += delta;
                    v[j] -= delta;
                } else {
                    minv[j] -= delta;
                }
            }
            j0 = j1;
            if p[j0] == 0 {
                break;
            }
        }
        loop {
            let j1 = way[j0];
            p[j0] = p[j1];
            j0 = j1;
            if j0 == 0 {
                break;
            }
        }
    }
    let mut col_of_row = vec![0usize; n];
    for j in 1..=m {
        if p[j] != 0 {
            col_of_row[p[j] - 1] = j - 1;
        }
    }
    col_of_row
}

/// Corresponds blobs by identity: relative size and shape, no positions. Sizes are plane areas
/// when every blob has one ([`Blob::on_plane`]), else image areas. The common scale
/// between the views (`s = ln(area ratio)`) starts as the ratio of the median areas and is then
/// re-estimated from the matched pairs; each round solves the minimum-total-cost assignment
/// (so one blob that perspective makes look like another's size cannot steal its partner, as a
/// greedy choice would), and pairs above `max_cost` are left unmatched. Sorted by `ref_index`.
pub fn correspond_blobs(
    reference: &[Blob],
    current: &[Blob],
    config: &BlobMatchConfig,
) -> Vec<BlobMatch> {
    let use_plane = reference
        .iter()
        .chain(current)
        .all(|b| b.plane_area_m2.is_some());
    let size = |b: &Blob| blob_size(b, use_plane);
    let ok = |b: &Blob| size(b) > 0.0 && size(b).is_finite() && b.circularity.is_finite();
    let refs: Vec<usize> = (0..reference.len())
        .filter(|&i| ok(&reference[i]))
        .collect();
    let curs: Vec<usize> = (0..current.len()).filter(|&j| ok(&current[j])).collect();
    let (Some(mr), Some(mc)) = (
        median(refs.iter().map(|&i| size(&reference[i]).ln()).collect()),
        median(curs.iter().map(|&j| size(&current[j]).ln()).collect()),
    ) else {
        return Vec::new();
    };
    let mut log_scale = mc - mr;
    let mut result: Vec<BlobMatch> = Vec::new();
    for _ in 0..3 {
        let cost = |i: usize, j: usize| {
            blob_identity_cost(
                &reference[refs[i]],
                &current[curs[j]],
                log_scale,
                use_plane,
                config,
            )
        };
        let pairs: Vec<(usize, usize)> = if refs.len() <= curs.len() {
            let c: Vec<Vec<f64>> = (0..refs.len())
                .map(|i| (0..curs.len()).map(|j| cost(i, j)).collect())
                .collect();
            min_cost_assignment(&c).into_iter().enumerate().collect()
        } else {
            let c: Vec<Vec<f64>> = (0..curs.len())
                .map(|j| (0..refs.len()).map(|i| cost(i, j)).collect())
                .collect();
            min_cost_assignment(&c)
                .into_iter()
                .enumerate()
                .map(|(j, i)| (i, j))
                .collect()
        };
        result = pairs
            .into_iter()
            .map(|(i, j)| BlobMatch {
                ref_index: refs[i],
                cur_index: curs[j],
                cost: cost(i, j),
            })
            .filter(|p| p.cost <= config.max_cost)
            .collect();
        match median(
            result
                .iter()
                .map(|p| (size(&current[p.cur_index]) / size(&reference[p.ref_index])).ln())
                .collect(),
        ) {
            Some(s) => log_scale = s,
            None => break,
        }
    }
    result.sort_by_key(|p| p.ref_index);
    result
}

#[cfg(test)]
mod tests {
    use super::*;

    fn brute_force(cost: &[Vec<f64>]) -> f64 {
        fn go(cost: &[Vec<f64>], row: usize, used: &mut Vec<bool>) -> f64 {
            if row == cost.len() {
                return 0.0;
            }
            let mut best = f64::INFINITY;
            for j in 0..cost[0].len() {
                if !used[j] {
                    used[j] = true;
                    best = best.min(cost[row][j] + go(cost, row + 1, used));
                    used[j] = false;
                }
            }
            best
        }
        go(cost, 0, &mut vec![false; cost[0].len()])
    }

    #[test]
    fn assignment_is_optimal() {
        let mut state = 99u64;
        let mut rnd = || {
            state = state
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (state >> 33) as f64 / (1u64 << 31) as f64
        };
        for (n, m) in [(1, 1), (3, 3), (4, 6), (6, 6), (5, 7)] {
            for _ in 0..20 {
                let cost: Vec<Vec<f64>> = (0..n).map(|_| (0..m).map(|_| rnd()).collect()).collect();
                let a = min_cost_assignment(&cost);
                let mut cols = a.clone();
                cols.sort();
                cols.dedup();
                assert_eq!(cols.len(), n, "columns must be distinct");
                let total: f64 = a.iter().enumerate().map(|(i, &j)| cost[i][j]).sum();
                assert!((total - brute_force(&cost)).abs() < 1e-9);
            }
        }
        assert!(min_cost_assignment(&[vec![1.0], vec![2.0]]).is_empty());
    }

    fn image_with(draw: impl Fn(&mut Mat) -> opencv::Result<()>) -> RgbImage {
        let mut m =
            Mat::new_rows_cols_with_default(240, 320, opencv::core::CV_8UC1, Scalar::all(240.0))
                .unwrap();
        draw(&mut m).unwrap();
        let mut img = RgbImage::new(320, 240);
        for v in 0..240 {
            for (u, g) in m.at_row::<u8>(v).unwrap().iter().enumerate() {
                let i = (v as usize * 320 + u) * 3;
                img.data[i..i + 3].copy_from_slice(&[*g; 3]);
            }
        }
        img
    }

    #[test]
    fn blobs_have_area_centroid_and_shape() {
        let img = image_with(|m| {
            imgproc::circle(
                m,
                Point::new(80, 100),
                30,
                Scalar::all(10.0),
                -1,
                imgproc::LINE_8,
                0,
            )?;
            imgproc::rectangle(
                m,
                Rect::new(180, 60, 60, 60),
                Scalar::all(10.0),
                -1,
                imgproc::LINE_8,
                0,
            )?;
            // Touches the border: rejected.
            imgproc::circle(
                m,
                Point::new(0, 230),
                20,
                Scalar::all(10.0),
                -1,
                imgproc::LINE_8,
                0,
            )
        });
        let (blobs, d) = detect_blobs(&img, &BlobConfig::default()).unwrap();
        assert_eq!(d.n_on_border, 1);
        assert_eq!(blobs.len(), 2);
        let (sq, disc) = (&blobs[0], &blobs[1]);
        assert_eq!(sq.area_px, 3600.0);
        assert!((sq.centroid_px - Point2::new(209.5, 89.5)).norm() < 1e-9);
        assert!((disc.area_px - std::f64::consts::PI * 900.0).abs() < 60.0);
        assert!((disc.centroid_px - Point2::new(80.0, 100.0)).norm() < 0.05);
        assert!(disc.circularity > 0.85 && sq.circularity < 0.82);
        assert!((sq.hu[0] - 1.0 / 6.0).abs() < 0.01);
        let (none, _) = detect_blobs(&RgbImage::new(64, 48), &BlobConfig::default()).unwrap();
        assert!(none.is_empty());
        assert!(detect_blobs(
            &RgbImage {
                width: 4,
                height: 4,
                data: vec![0; 5]
            },
            &BlobConfig::default()
        )
        .is_err());
    }

    #[test]
    fn plane_area_of_a_fronto_parallel_plane() {
        let k = Intrinsics::d415_640x480();
        let blob = Blob {
            centroid_px: Point2::new(k.cx_px, k.cy_px),
            area_px: 1000.0,
            perimeter_px: 100.0,
            circularity: 1.0,
            hu: [0.0; 7],
            plane_area_m2: None,
        };
        // Plane Z = 0.4 with n towards the camera: n = -z, n·P = -0.4.
        let b = blob.on_plane(&k, &(-Vector3::z_axis()), -0.4);
        let expected = 1000.0 * 0.4 * 0.4 / (k.fx_px * k.fy_px);
        assert!((b.plane_area_m2.unwrap() - expected).abs() < 1e-15);
        // The plane behind the camera.
        assert_eq!(
            blob.on_plane(&k, &Vector3::z_axis(), -0.4).plane_area_m2,
            None
        );
    }

    /// One blob missing from the current view: the others still pair up by identity.
    #[test]
    fn correspondence_survives_a_missing_blob() {
        let mk = |area: f64, circ: f64, hu0: f64, hu1: f64| Blob {
            centroid_px: Point2::origin(),
            area_px: area,
            perimeter_px: 0.0,
            circularity: circ,
            hu: [hu0, hu1, 0.0, 0.0, 0.0, 0.0, 0.0],
            plane_area_m2: None,
        };
        let reference = vec![
            mk(1000.0, 0.9, 0.159, 0.0),
            mk(500.0, 0.9, 0.159, 0.0),
            mk(800.0, 0.78, 0.167, 0.0),
            mk(600.0, 0.6, 0.19, 0.0),
            mk(700.0, 0.55, 0.30, 0.06),
        ];
        // 2.5x closer in area, blob 1 missing, order shuffled.
        let current = vec![
            mk(1750.0, 0.6, 0.19, 0.0),
            mk(2500.0, 0.9, 0.159, 0.0),
            mk(2000.0, 0.78, 0.167, 0.0),
            mk(1750.0, 0.55, 0.30, 0.06),
        ];
        let c = correspond_blobs(&reference, &current, &BlobMatchConfig::default());
        let pairs: Vec<(usize, usize)> = c.iter().map(|m| (m.ref_index, m.cur_index)).collect();
        assert_eq!(pairs, vec![(0, 1), (2, 2), (3, 0), (4, 3)]);
        assert!(correspond_blobs(&[], &current, &BlobMatchConfig::default()).is_empty());
    }
}

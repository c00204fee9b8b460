//! Robust feature matching, paper §III-B.3: a hierarchy of checks between the stored features
//! `Θᶠ` (reference) and the features of the current image.
//!
//! 1. [`ratio_test`]: Lowe's distance-ratio test on the two nearest neighbours;
//! 2. [`remove_duplicates`]: of matches within 5 px of each other, keep the better;
//! 3. [`loop_constraint`]: the forward match must also be the backward nearest neighbour;
//! 4. [`fundamental_ransac`]: inliers of a fundamental matrix fitted by RANSAC (with a guard for
//!    the dominant-plane degeneracy of F);
//! 5. [`grid_filter`]: a 20 × 20 grid over the image, at most one (the best) match per cell.
//!
//! Each step is its own function and can be switched off in [`MatcherConfig`] for ablation.

use crate::ms_since;
use std::time::Instant;

use nalgebra::Matrix3;
use opencv::core::{Mat, Point2f, Vector, CV_32F, CV_32S, NORM_HAMMING, NORM_L2};
use opencv::prelude::*;
use serde::{Deserialize, Serialize};

use super::features::{Descriptors, FeatureSet};
use super::PerceptionError;

/// A correspondence between reference feature `ref_index` and current feature `cur_index`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Match {
    pub ref_index: usize,
    pub cur_index: usize,
    /// Descriptor distance (L2 for float descriptors, Hamming bits for binary ones).
    pub distance: f32,
    /// Distance to the second-nearest current feature (`INFINITY` when there is none).
    pub second_distance: f32,
}

/// RANSAC parameters of step 4.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct RansacConfig {
    /// Maximum distance from a point to its epipolar line, pixels.
    pub threshold_px: f64,
    pub confidence: f64,
    pub max_iters: i32,
    /// Planar-degeneracy guard (see [`fundamental_ransac`]); `None` is plain RANSAC on F.
    pub planar_guard: Option<PlanarGuard>,
}

/// When the F-inliers are (nearly) all explained by one homography, the scene is a dominant
/// plane, F is not determined by them (any `F = [e']ₓ H` fits) and wrong matches lying along the
/// arbitrary epipolar lines survive. Then only the homography's inliers are kept.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct PlanarGuard {
    /// Homography transfer-error threshold, pixels (generous: objects are only nearly planar).
    pub threshold_px: f64,
    /// The scene counts as planar when at least this share of the F-inliers fits the homography.
    pub min_share: f64,
}

impl Default for PlanarGuard {
    fn default() -> Self {
        Self {
            threshold_px: 3.0,
            min_share: 0.8,
        }
    }
}

impl Default for RansacConfig {
    fn default() -> Self {
        Self {
            threshold_px: 1.0,
            confidence: 0.999,
            max_iters: 2000,
            planar_guard: Some(PlanarGuard::default()),
        }
    }
}

/// The matching hierarchy; `None` / `false` switches a step off.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct MatcherConfig {
    /// Step 1: keep a match when `d₁ < ratio · d₂` (Lowe: 0.8).
    pub ratio: Option<f32>,
    /// Step 2: radius within which two matches are duplicates (paper: 5 px), in either image.
    pub duplicate_radius_px: Option<f64>,
    /// Step 3: forward and backward nearest neighbours must agree.
    pub loop_constraint: bool,
    /// Step 4: fundamental-matrix RANSAC.
    pub ransac: Option<RansacConfig>,
    /// Step 5: `(columns, rows)` of the grid (paper: 20 × 20).
    pub grid_cells: Option<(u32, u32)>,
}

impl Default for MatcherConfig {
    fn default() -> Self {
        Self {
            ratio: Some(0.8),
            duplicate_radius_px: Some(5.0),
            loop_constraint: true,
            ransac: Some(RansacConfig::default()),
            grid_cells: Some((20, 20)),
        }
    }
}

/// Counts after each step and the time of each stage, for one call of [`match_features`].
/// A disabled step passes its input through (its count equals the previous one, time 0).
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct MatchDiagnostics {
    pub n_reference: usize,
    pub n_current: usize,
    /// Reference features that have a nearest neighbour (before step 1).
    pub n_candidates: usize,
    pub after_ratio: usize,
    pub after_duplicates: usize,
    pub after_loop: usize,
    pub after_ransac: usize,
    pub after_grid: usize,
    /// Why RANSAC did not run although enabled (too few matches, no model found).
    pub ransac_skipped: Option<&'static str>,
    /// Step 4 found a dominant plane and kept only the homography inliers.
    pub ransac_planar: bool,
    pub t_distance_ms: f64,
    pub t_ratio_ms: f64,
    pub t_duplicates_ms: f64,
    pub t_loop_ms: f64,
    pub t_ransac_ms: f64,
    pub t_grid_ms: f64,
    pub t_total_ms: f64,
}

/// All pairwise descriptor distances, `rows = reference`, `cols = current`, row-major.
#[derive(Debug, Clone, PartialEq)]
pub struct DistanceMatrix {
    pub rows: usize,
    pub cols: usize,
    pub data: Vec<f32>,
}

impl DistanceMatrix {
    pub fn at(&self, r: usize, c: usize) -> f32 {
        self.data[r * self.cols + c]
    }
}

/// Pairwise distances between two descriptor sets of the same kind (OpenCV `batchDistance`,
/// L2 or Hamming).
pub fn distance_matrix(
    reference: &Descriptors,
    current: &Descriptors,
) -> Result<DistanceMatrix, PerceptionError> {
    let (rows, cols) = (reference.len(), current.len());
    let same_kind = matches!(
        (reference, current),
        (Descriptors::Float { .. }, Descriptors::Float { .. })
            | (Descriptors::Binary { .. }, Descriptors::Binary { .. })
    );
    if !same_kind || reference.width() != current.width() {
        return Err(PerceptionError::InvalidInput(
            "descriptor sets of different kinds cannot be matched".into(),
        ));
    }
    if rows == 0 || cols == 0 {
        return Ok(DistanceMatrix {
            rows,
            cols,
            data: Vec::new(),
        });
    }
    let a = reference.to_mat()?;
    let b = current.to_mat()?;
    let (norm, dtype) = match reference {
        Descriptors::Float { .. } => (NORM_L2, CV_32F),
        Descriptors::Binary { .. } => (NORM_HAMMING, CV_32S),
    };
    let mut dist = Mat::default();
    opencv::core::batch_distance(
        &a,
        &b,
        &mut dist,
        dtype,
        &mut opencv::core::no_array(),
        norm,
        0,
        &opencv::core::no_array(),
        0,
        false,
    )?;
    let mut data = Vec::with_capacity(rows * cols);
    for r in 0..rows as i32 {
        if dtype == CV_32F {
            data.extend_from_slice(dist.at_row::<f32>(r)?);
        } else {
            data.extend(dist.at_row::<i32>(r)?.iter().map(|&d| d as f32));
        }
    }
    Ok(DistanceMatrix { rows, cols, data })
}

/// For each reference feature, its nearest current feature and the two smallest distances.
pub fn nearest_neighbours(dm: &DistanceMatrix) -> Vec<Match> {
    if dm.cols == 0 {
        return Vec::new();
    }
    (0..dm.rows)
        .filter_map(|r| {
            let row = &dm.data[r * dm.cols..(r + 1) * dm.cols];
            let (mut best, mut d1, mut d2) = (usize::MAX, f32::INFINITY, f32::INFINITY);
            for (c, &d) in row.iter().enumerate() {
                if d < d1 {
                    d2 = d1;
                    d1 = d;
                    best = c;
                } else if d < d2 {
                    d2 = d;
                }
            }
            (best != usize::MAX).then_some(Match {
                ref_index: r,
                cur_index: best,
                distance: d1,
                second_distance: d2,
            })
        })
        .collect()
}

/// Step 1, Lowe's distance-ratio test: keep matches with `distance < ratio · second_distance`.
/// A match without a second neighbour is kept only if the first is finite.
pub fn ratio_test(matches: &[Match], ratio: f32) -> Vec<Match> {
    matches
        .iter()
        .filter(|m| m.distance.is_finite() && m.distance < ratio * m.second_distance)
        .copied()
        .collect()
}

/// Step 2, duplicate removal: matches are visited best (smallest distance) first and one is
/// dropped when its reference or its current point lies within `radius_px` of an already kept
/// match (SIFT reports one location at several orientations/scales; two references can also
/// claim the same current point).
pub fn remove_duplicates(
    matches: &[Match],
    reference: &FeatureSet,
    current: &FeatureSet,
    radius_px: f64,
) -> Vec<Match> {
    let mut order: Vec<&Match> = matches.iter().collect();
    order.sort_by(|a, b| {
        a.distance
            .total_cmp(&b.distance)
            .then(a.ref_index.cmp(&b.ref_index))
    });
    let r2 = radius_px * radius_px;
    let mut kept: Vec<Match> = Vec::with_capacity(matches.len());
    for m in order {
        let pr = reference.features[m.ref_index].p_px;
        let pc = current.features[m.cur_index].p_px;
        let clash = kept.iter().any(|k| {
            (reference.features[k.ref_index].p_px - pr).norm_squared() <= r2
                || (current.features[k.cur_index].p_px - pc).norm_squared() <= r2
        });
        if !clash {
            kept.push(*m);
        }
    }
    kept
}

/// Step 3, loop constraint: keep `i → j` only if the nearest reference feature of current
/// feature `j` (over all reference features) is `i`.
pub fn loop_constraint(matches: &[Match], dm: &DistanceMatrix) -> Vec<Match> {
    matches
        .iter()
        .filter(|m| {
            let col_best = (0..dm.rows)
                .min_by(|&a, &b| dm.at(a, m.cur_index).total_cmp(&dm.at(b, m.cur_index)));
            col_best == Some(m.ref_index)
        })
        .copied()
        .collect()
}

/// Result of step 4.
#[derive(Debug, Clone, PartialEq)]
pub struct RansacOutcome {
    pub inliers: Vec<Match>,
    /// The fitted fundamental matrix (`x_curᵀ F x_ref = 0`), when one was found.
    pub fundamental: Option<Matrix3<f64>>,
    /// Why no model was fitted (then all input matches are passed through).
    pub skipped: Option<&'static str>,
    /// The planar guard found a dominant plane and kept only its homography inliers.
    pub planar: bool,
}

/// The matched pixel pairs as OpenCV point lists (reference, current), for RANSAC fits.
fn matched_points_cv(
    matches: &[Match],
    reference: &FeatureSet,
    current: &FeatureSet,
) -> (Vector<Point2f>, Vector<Point2f>) {
    let to_cv = |p: nalgebra::Point2<f64>| Point2f::new(p.x as f32, p.y as f32);
    let pts_ref = matches
        .iter()
        .map(|m| to_cv(reference.features[m.ref_index].p_px))
        .collect();
    let pts_cur = matches
        .iter()
        .map(|m| to_cv(current.features[m.cur_index].p_px))
        .collect();
    (pts_ref, pts_cur)
}

/// Step 4: fit a fundamental matrix by RANSAC (OpenCV `findFundamentalMat`, `FM_RANSAC`) and keep
/// its inliers. With fewer than 8 matches there is nothing to verify against, so the matches are
/// passed through with the reason in `skipped`.
///
/// With `planar_guard`, the inliers are tested for the dominant-plane degeneracy: if a homography
/// explains at least `min_share` of them, only its inliers are kept (on an exact plane, plain
/// F-RANSAC kept a wrong match 730 px off in one of five test views; OpenCV's USAC variants kept
/// more).
pub fn fundamental_ransac(
    matches: &[Match],
    reference: &FeatureSet,
    current: &FeatureSet,
    config: &RansacConfig,
) -> Result<RansacOutcome, PerceptionError> {
    if matches.len() < 8 {
        return Ok(RansacOutcome {
            inliers: matches.to_vec(),
            fundamental: None,
            skipped: Some("fewer than 8 matches"),
            planar: false,
        });
    }
    let (pts_ref, pts_cur) = matched_points_cv(matches, reference, current);
    let mut mask = Mat::default();
    let f = opencv::calib3d::find_fundamental_mat(
        &pts_ref,
        &pts_cur,
        opencv::calib3d::FM_RANSAC,
        config.threshold_px,
        config.confidence,
        config.max_iters,
        &mut mask,
    )?;
    if f.rows() < 3 || f.cols() != 3 || mask.rows() as usize != matches.len() {
        return Ok(RansacOutcome {
            inliers: matches.to_vec(),
            fundamental: None,
            skipped: Some("RANSAC found no fundamental matrix"),
            planar: false,
        });
    }
    let mut fm = Matrix3::zeros();
    for r in 0..3 {
        for c in 0..3 {
            fm[(r, c)] = *f.at_2d::<f64>(r as i32, c as i32)?;
        }
    }
    let mut inliers = Vec::with_capacity(matches.len());
    for (i, m) in matches.iter().enumerate() {
        if *mask.at::<u8>(i as i32)? != 0 {
            inliers.push(*m);
        }
    }
    let mut planar = false;
    if let Some(guard) = &config.planar_guard {
        if inliers.len() >= 8 {
            let on_plane = homography_inliers(&inliers, reference, current, guard.threshold_px)?;
            if on_plane.len() as f64 >= guard.min_share * inliers.len() as f64 {
                planar = true;
                inliers = on_plane;
            }
        }
    }
    Ok(RansacOutcome {
        inliers,
        fundamental: Some(fm),
        skipped: None,
        planar,
    })
}

/// The matches consistent with one homography fitted by RANSAC (OpenCV `findHomography`).
fn homography_inliers(
    matches: &[Match],
    reference: &FeatureSet,
    current: &FeatureSet,
    threshold_px: f64,
) -> Result<Vec<Match>, PerceptionError> {
    let (pts_ref, pts_cur) = matched_points_cv(matches, reference, current);
    let mut mask = Mat::default();
    let h = opencv::calib3d::find_homography(
        &pts_ref,
        &pts_cur,
        &mut mask,
        opencv::calib3d::RANSAC,
        threshold_px,
    )?;
    if h.rows() != 3 || mask.rows() as usize != matches.len() {
        return Ok(Vec::new());
    }
    let mut kept = Vec::with_capacity(matches.len());
    for (i, m) in matches.iter().enumerate() {
        if *mask.at::<u8>(i as i32)? != 0 {
            kept.push(*m);
        }
    }
    Ok(kept)
}

/// Step 5: a `cols × rows` grid over the `width × height` current image; in each cell only the
/// match with the smallest descriptor distance survives. Output in ascending cell order.
pub fn grid_filter(
    matches: &[Match],
    current: &FeatureSet,
    (cols, rows): (u32, u32),
    width_px: u32,
    height_px: u32,
) -> Vec<Match> {
    if cols == 0 || rows == 0 || width_px == 0 || height_px == 0 {
        return Vec::new();
    }
    let mut best: Vec<Option<Match>> = vec![None; (cols * rows) as usize];
    for m in matches {
        let p = current.features[m.cur_index].p_px;
        // Pixel centres at integers: pixel u covers [u - 0.5, u + 0.5).
        let cx = (((p.x + 0.5) / width_px as f64) * cols as f64).floor();
        let cy = (((p.y + 0.5) / height_px as f64) * rows as f64).floor();
        if !(cx >= 0.0 && cy >= 0.0 && cx < cols as f64 && cy < rows as f64) {
            continue;
        }
        let cell = &mut best[(cy as u32 * cols + cx as u32) as usize];
        let better = match cell {
            None => true,
            Some(b) => (m.distance, m.ref_index) < (b.distance, b.ref_index),
        };
        if better {
            *cell = Some(*m);
        }
    }
    best.into_iter().flatten().collect()
}

/// The whole hierarchy: distances, nearest neighbours, then steps 1–5 as configured. An empty
/// result is valid (counts in the diagnostics say where matches were lost).
pub fn match_features(
    reference: &FeatureSet,
    current: &FeatureSet,
    config: &MatcherConfig,
) -> Result<(Vec<Match>, MatchDiagnostics), PerceptionError> {
    let t0 = Instant::now();
    if reference.kind != current.kind {
        return Err(PerceptionError::InvalidInput(format!(
            "cannot match {:?} features against {:?} features",
            reference.kind, current.kind
        )));
    }
    let mut d = MatchDiagnostics {
        n_reference: reference.len(),
        n_current: current.len(),
        ..Default::default()
    };
    let dm = distance_matrix(&reference.descriptors, &current.descriptors)?;
    let mut m = nearest_neighbours(&dm);
    d.n_candidates = m.len();
    d.t_distance_ms = ms_since(t0);

    let t = Instant::now();
    if let Some(ratio) = config.ratio {
        m = ratio_test(&m, ratio);
        d.t_ratio_ms = ms_since(t);
    }
    d.after_ratio = m.len();

    let t = Instant::now();
    if let Some(radius) = config.duplicate_radius_px {
        m = remove_duplicates(&m, reference, current, radius);
        d.t_duplicates_ms = ms_since(t);
    }
    d.after_duplicates = m.len();

    let t = Instant::now();
    if config.loop_constraint {
        m = loop_constraint(&m, &dm);
        d.t_loop_ms = ms_since(t);
    }
    d.after_loop = m.len();

    let t = Instant::now();
    if let Some(rc) = &config.ransac {
        let out = fundamental_ransac(&m, reference, current, rc)?;
        d.ransac_skipped = out.skipped;
        d.ransac_planar = out.planar;
        m = out.inliers;
        d.t_ransac_ms = ms_since(t);
    }
    d.after_ransac = m.len();

    let t = Instant::now();
    if let Some(cells) = config.grid_cells {
        m = grid_filter(
            &m,
            current,
            cells,
            current.image_width_px,
            current.image_height_px,
        );
        d.t_grid_ms = ms_since(t);
    }
    d.after_grid = m.len();
    d.t_total_ms = ms_since(t0);
    Ok((m, d))
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::features::{DetectorKind, Feature};
    use nalgebra::Point2;

    fn theta(points: &[(f64, f64)], desc: &[[f32; 4]]) -> FeatureSet {
        FeatureSet {
            kind: DetectorKind::Sift,
            features: points
                .iter()
                .map(|&(x, y)| Feature {
                    p_px: Point2::new(x, y),
                    z_m: None,
                    response: 1.0,
                    size_px: 3.0,
                    angle_deg: 0.0,
                })
                .collect(),
            descriptors: Descriptors::Float {
                dim: 4,
                data: desc.iter().flatten().copied().collect(),
            },
            image_width_px: 640,
            image_height_px: 480,
        }
    }

    fn m(r: usize, c: usize, d: f32, d2: f32) -> Match {
        Match {
            ref_index: r,
            cur_index: c,
            distance: d,
            second_distance: d2,
        }
    }

    #[test]
    fn distance_matrix_is_l2_and_hamming() {
        let x = [[0.0, 0.0, 0.0, 0.0], [1.0, 2.0, 3.0, 4.0]];
        let y = [[1.0; 4], [0.0, 2.0, 3.0, 4.0], [3.0, 0.0, 0.0, 0.0]];
        let a = theta(&[(0.0, 0.0); 2], &x);
        let b = theta(&[(0.0, 0.0); 3], &y);
        let dm = distance_matrix(&a.descriptors, &b.descriptors).unwrap();
        for (r, xr) in x.iter().enumerate() {
            for (c, yc) in y.iter().enumerate() {
                let l2: f32 = xr
                    .iter()
                    .zip(yc)
                    .map(|(p, q)| (p - q).powi(2))
                    .sum::<f32>()
                    .sqrt();
                assert!((dm.at(r, c) - l2).abs() < 1e-5);
            }
        }
        let ha = Descriptors::Binary {
            bytes: 2,
            data: vec![0b1111_0000, 0x00, 0xff, 0xff],
        };
        let hb = Descriptors::Binary {
            bytes: 2,
            data: vec![0b1111_0001, 0x01],
        };
        let dm = distance_matrix(&ha, &hb).unwrap();
        // Row 0: 1 + 1 differing bits; row 1: 0xff^0xf1 has 3, 0xff^0x01 has 7.
        assert_eq!(dm.data, vec![2.0, 10.0]);
        assert!(distance_matrix(&ha, &a.descriptors).is_err());
    }

    #[test]
    fn nearest_neighbours_and_ratio_test() {
        let dm = DistanceMatrix {
            rows: 3,
            cols: 3,
            data: vec![1.0, 5.0, 9.0, 4.0, 4.5, 8.0, 7.0, 6.0, 0.5],
        };
        let nn = nearest_neighbours(&dm);
        assert_eq!(nn[0], m(0, 0, 1.0, 5.0));
        assert_eq!(nn[1], m(1, 0, 4.0, 4.5));
        assert_eq!(nn[2], m(2, 2, 0.5, 6.0));
        // Row 1 is ambiguous (4.0 vs 4.5) and fails a 0.8 ratio.
        let kept: Vec<usize> = ratio_test(&nn, 0.8).iter().map(|m| m.ref_index).collect();
        assert_eq!(kept, vec![0, 2]);
        assert!(nearest_neighbours(&DistanceMatrix {
            rows: 2,
            cols: 0,
            data: vec![]
        })
        .is_empty());
    }

    #[test]
    fn duplicates_within_radius_keep_the_better_in_either_image() {
        let r = theta(
            &[(10.0, 10.0), (13.0, 10.0), (100.0, 100.0), (200.0, 200.0)],
            &[[0.0; 4]; 4],
        );
        let c = theta(
            &[(50.0, 50.0), (300.0, 300.0), (400.0, 400.0), (403.0, 403.0)],
            &[[0.0; 4]; 4],
        );
        let ms = [
            m(0, 0, 2.0, 9.0), // ref points 0 and 1 are 3 px apart: keep the better (this one)
            m(1, 1, 3.0, 9.0),
            m(2, 2, 5.0, 9.0), // current points 2 and 3 are 4.2 px apart: keep the better
            m(3, 3, 1.0, 9.0),
        ];
        let kept = remove_duplicates(&ms, &r, &c, 5.0);
        let mut idx: Vec<usize> = kept.iter().map(|m| m.ref_index).collect();
        idx.sort();
        assert_eq!(idx, vec![0, 3]);
        assert_eq!(remove_duplicates(&ms, &r, &c, 2.0).len(), 4);
    }

    /// Reference 0's nearest current feature is 0, but current 0's nearest reference is 1: the
    /// loop is not closed and the match goes.
    #[test]
    fn loop_constraint_needs_agreeing_directions() {
        let dm = DistanceMatrix {
            rows: 2,
            cols: 2,
            data: vec![2.0, 9.0, 1.0, 3.0],
        };
        let fwd = vec![m(0, 0, 2.0, 9.0), m(1, 0, 1.0, 3.0)];
        let kept = loop_constraint(&fwd, &dm);
        assert_eq!(kept, vec![m(1, 0, 1.0, 3.0)]);
    }

    #[test]
    fn grid_keeps_the_best_match_per_cell() {
        // 640 x 480 with 20 x 20 cells: 32 x 24 px each.
        let c = theta(
            &[
                (1.0, 1.0),
                (30.0, 22.0),
                (32.0, 1.0),
                (639.0, 479.0),
                (700.0, 10.0),
            ],
            &[[0.0; 4]; 5],
        );
        let ms = [
            m(0, 0, 3.0, 9.0),
            m(1, 1, 2.0, 9.0), // same cell as 0, better
            m(2, 2, 5.0, 9.0), // next cell
            m(3, 3, 5.0, 9.0), // last cell
            m(4, 4, 1.0, 9.0), // outside the image
        ];
        let kept = grid_filter(&ms, &c, (20, 20), 640, 480);
        let idx: Vec<usize> = kept.iter().map(|m| m.cur_index).collect();
        assert_eq!(idx, vec![1, 2, 3]);
        assert!(grid_filter(&ms, &c, (0, 20), 640, 480).is_empty());
    }

    #[test]
    fn hierarchy_handles_empty_and_mismatched_inputs() {
        let a = theta(&[], &[]);
        let b = theta(&[(5.0, 5.0)], &[[1.0; 4]]);
        let (ms, d) = match_features(&a, &b, &MatcherConfig::default()).unwrap();
        assert!(ms.is_empty());
        assert_eq!((d.n_reference, d.n_current, d.after_grid), (0, 1, 0));
        let (ms, d) = match_features(&b, &b, &MatcherConfig::default()).unwrap();
        assert_eq!(ms.len(), 1);
        assert_eq!(d.ransac_skipped, Some("fewer than 8 matches"));
        let mut orb = b.clone();
        orb.kind = DetectorKind::Orb;
        assert!(match_features(&b, &orb, &MatcherConfig::default()).is_err());
    }

    /// Steps switched off pass their input through, so ablations compare like with like.
    #[test]
    fn disabled_steps_pass_through() {
        let pts: Vec<(f64, f64)> = (0..4).map(|i| (10.0 + i as f64, 10.0)).collect();
        let desc = [
            [0.0, 0.0, 0.0, 0.0],
            [1.0, 0.0, 0.0, 0.0],
            [0.0, 1.0, 0.0, 0.0],
            [0.0, 0.0, 1.0, 0.0],
        ];
        let r = theta(&pts, &desc);
        let off = MatcherConfig {
            ratio: None,
            duplicate_radius_px: None,
            loop_constraint: false,
            ransac: None,
            grid_cells: None,
        };
        let (ms, d) = match_features(&r, &r, &off).unwrap();
        assert_eq!(ms.len(), 4);
        assert_eq!(
            [
                d.after_ratio,
                d.after_duplicates,
                d.after_loop,
                d.after_ransac,
                d.after_grid
            ],
            [4; 5]
        );
        // With duplicates on, the four points 1 px apart collapse to one.
        let dup = MatcherConfig {
            duplicate_radius_px: Some(5.0),
            ..off
        };
        assert_eq!(match_features(&r, &r, &dup).unwrap().0.len(), 1);
    }
}

//! The printed chessboard: its geometry, corner detection in an image (OpenCV
//! `findChessboardCorners` + `cornerSubPix`) and its pose in the camera frame (`solvePnP`).
//!
//! Target frame: origin at the board centre on the printed surface, x along the rows of inner
//! corners, y across them, z out of the print (towards a camera that can see it).

use crate::cv;
use crate::CalibrationError;
use hal::{Intrinsics, RgbImage};
use nalgebra::{Isometry3, Point2, Point3, Vector2};
use opencv::core::{Mat, Point2f, Size, TermCriteria, TermCriteria_Type, Vector};
use opencv::{calib3d, imgproc};
use serde::{Deserialize, Serialize};

/// A chessboard of `inner_cols` × `inner_rows` inner corners and squares of `square_m`.
///
/// One count must be odd and the other even: only then is the board's print not symmetric under
/// a half turn, so every view names the same corner first (see [`orient_corners`]). It must be
/// printed with a black square beyond the first corner (at −x, +y), as OpenCV's pattern
/// generator and the simulator do.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ChessboardTarget {
    pub inner_cols: u32,
    pub inner_rows: u32,
    pub square_m: f64,
}

impl Default for ChessboardTarget {
    /// The simulator's board: 9 × 6 inner corners, 20 mm squares.
    fn default() -> Self {
        Self {
            inner_cols: 9,
            inner_rows: 6,
            square_m: 0.02,
        }
    }
}

/// Corners found in one image, in the order of [`ChessboardTarget::corners_m`].
#[derive(Debug, Clone, PartialEq)]
pub struct CornerDetection {
    pub corners_px: Vec<Point2<f64>>,
}

/// The board's pose in the camera frame from one image.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TargetPose {
    pub cam_T_target: Isometry3<f64>,
    /// RMS distance between detected corners and the corners reprojected with `cam_T_target`.
    pub reprojection_rms_px: f64,
    pub reprojection_max_px: f64,
}

impl ChessboardTarget {
    /// Rejects boards detection cannot orient or sizes that are clearly not metres.
    pub fn validate(&self) -> Result<(), CalibrationError> {
        let bad = |m: String| Err(CalibrationError::InvalidConfig(m));
        if self.inner_cols < 3 || self.inner_rows < 3 {
            return bad(format!(
                "chessboard needs at least 3 × 3 inner corners, got {} × {}",
                self.inner_cols, self.inner_rows
            ));
        }
        if (self.inner_cols + self.inner_rows) % 2 != 1 {
            return bad(format!(
                "chessboard {} × {} inner corners looks the same after a half turn, so views \
                 cannot agree which corner is first; use one odd and one even count (e.g. 9 × 6)",
                self.inner_cols, self.inner_rows
            ));
        }
        if !(self.square_m.is_finite() && self.square_m > 0.002 && self.square_m < 0.2) {
            return bad(format!(
                "chessboard square_m = {} is not a square side in metres (expected 0.002–0.2, \
                 e.g. 0.02 for 20 mm squares)",
                self.square_m
            ));
        }
        Ok(())
    }

    pub fn corner_count(&self) -> usize {
        (self.inner_cols * self.inner_rows) as usize
    }

    /// Inner corners in the target frame, row-major: the first row at +y, each row from −x to +x.
    pub fn corners_m(&self) -> Vec<Point3<f64>> {
        let (c, r, s) = (
            self.inner_cols as f64,
            self.inner_rows as f64,
            self.square_m,
        );
        (0..self.inner_rows)
            .flat_map(|j| {
                (0..self.inner_cols).map(move |i| {
                    Point3::new(
                        (i as f64 - (c - 1.0) * 0.5) * s,
                        ((r - 1.0) * 0.5 - j as f64) * s,
                        0.0,
                    )
                })
            })
            .collect()
    }

    /// Centres of the black square beyond the first corner and the white one beyond the last,
    /// in the target frame: the points [`orient_corners`] samples (and views must see).
    pub fn orientation_squares_m(&self) -> [Point3<f64>; 2] {
        let corners = self.corners_m();
        let h = 0.5 * self.square_m;
        let first = corners[0];
        let last = corners[corners.len() - 1];
        [
            Point3::new(first.x - h, first.y + h, 0.0),
            Point3::new(last.x + h, last.y - h, 0.0),
        ]
    }
}

/// Find the inner corners with sub-pixel accuracy and put them in the target's order. `None`
/// when the whole board is not visible.
///
/// `findChessboardCorners` (adaptive threshold, normalised image) finds the grid;
/// `cornerSubPix` moves each corner to the saddle point of the intensity within a window of
/// about a third of the smallest corner spacing, so it never reaches a neighbouring corner.
pub fn detect_corners(
    image: &RgbImage,
    target: &ChessboardTarget,
) -> Result<Option<CornerDetection>, CalibrationError> {
    target.validate()?;
    let (w, h) = (image.width as usize, image.height as usize);
    if w == 0 || h == 0 || image.data.len() != w * h * 3 {
        return Err(CalibrationError::InvalidInput(format!(
            "RGB image buffer of {} bytes does not match its {}x{} size",
            image.data.len(),
            image.width,
            image.height
        )));
    }
    let gray = image.to_gray();
    let gray_mat = cv::gray_mat(&gray, image.width, image.height)?;
    let pattern = Size::new(target.inner_cols as i32, target.inner_rows as i32);
    let mut found_corners = Vector::<Point2f>::new();
    let found = calib3d::find_chessboard_corners(
        &gray_mat,
        pattern,
        &mut found_corners,
        calib3d::CALIB_CB_ADAPTIVE_THRESH | calib3d::CALIB_CB_NORMALIZE_IMAGE,
    )
    .map_err(|e| CalibrationError::opencv("findChessboardCorners", e))?;
    if !found || found_corners.len() != target.corner_count() {
        return Ok(None);
    }
    let rough: Vec<Point2<f64>> = found_corners
        .iter()
        .map(|p| Point2::new(p.x as f64, p.y as f64))
        .collect();
    let half_window = (min_corner_spacing_px(&rough, target.inner_cols as usize) / 3.0)
        .floor()
        .clamp(2.0, 8.0) as i32;
    let criteria = TermCriteria::new(
        TermCriteria_Type::COUNT as i32 | TermCriteria_Type::EPS as i32,
        100,
        1e-4,
    )
    .map_err(|e| CalibrationError::opencv("TermCriteria", e))?;
    imgproc::corner_sub_pix(
        &gray_mat,
        &mut found_corners,
        Size::new(half_window, half_window),
        Size::new(-1, -1),
        criteria,
    )
    .map_err(|e| CalibrationError::opencv("cornerSubPix", e))?;
    let refined: Vec<Point2<f64>> = found_corners
        .iter()
        .map(|p| Point2::new(p.x as f64, p.y as f64))
        .collect();
    Ok(
        orient_corners(refined, target, &gray, image.width, image.height)
            .map(|corners_px| CornerDetection { corners_px }),
    )
}

/// Smallest distance between neighbouring corners along rows and columns (px).
fn min_corner_spacing_px(corners: &[Point2<f64>], cols: usize) -> f64 {
    let mut best = f64::INFINITY;
    for (k, p) in corners.iter().enumerate() {
        if (k + 1) % cols != 0 {
            best = best.min((corners[k + 1] - p).norm());
        }
        if k + cols < corners.len() {
            best = best.min((corners[k + cols] - p).norm());
        }
    }
    best
}

/// Put detected corners in the order of [`ChessboardTarget::corners_m`], whatever order OpenCV
/// returned them in. `None` if the squares needed to decide are outside the image.
///
/// Two ambiguities remain after detection. (1) Handedness: seen from the printed side, a step
/// along a row (+x) turned towards a step to the next row (−y) is clockwise in the image
/// (v points down), i.e. their cross product is positive; if not, the rows are reversed. (2) A
/// half turn: on a board with odd + even corner counts the square beyond the first corner is
/// black and the one beyond the last white, so if the first is the brighter one the order is
/// reversed.
pub fn orient_corners(
    mut corners: Vec<Point2<f64>>,
    target: &ChessboardTarget,
    gray: &[u8],
    width: u32,
    height: u32,
) -> Option<Vec<Point2<f64>>> {
    let cols = target.inner_cols as usize;
    let n = corners.len();
    if n != target.corner_count() || n < cols + 2 {
        return None;
    }
    let along: Vector2<f64> = corners[1] - corners[0];
    let next_row: Vector2<f64> = corners[cols] - corners[0];
    if along.perp(&next_row) < 0.0 {
        for row in corners.chunks_exact_mut(cols) {
            row.reverse();
        }
    }
    let outside_first =
        corners[0] - 0.5 * (corners[1] - corners[0]) - 0.5 * (corners[cols] - corners[0]);
    let outside_last = corners[n - 1]
        + 0.5 * (corners[n - 1] - corners[n - 2])
        + 0.5 * (corners[n - 1] - corners[n - 1 - cols]);
    let first = mean_gray(gray, width, height, &outside_first)?;
    let last = mean_gray(gray, width, height, &outside_last)?;
    if first > last {
        corners.reverse();
    }
    Some(corners)
}

/// Mean grey level of the 5 × 5 pixels around `p`; `None` if they are not all inside the image.
fn mean_gray(gray: &[u8], width: u32, height: u32, p: &Point2<f64>) -> Option<f64> {
    let (u, v) = (p.x.round() as i64, p.y.round() as i64);
    if u < 2 || v < 2 || u + 2 >= width as i64 || v + 2 >= height as i64 {
        return None;
    }
    let mut sum = 0.0;
    for dv in -2..=2 {
        for du in -2..=2 {
            sum += gray[((v + dv) * width as i64 + u + du) as usize] as f64;
        }
    }
    Some(sum / 25.0)
}

/// Pose of the board in the camera frame from its ordered corners, and how well it reprojects.
///
/// `solvePnP` with IPPE (the exact solution for a planar target), then Levenberg–Marquardt from
/// it on the reprojection error. A board can only be seen from its printed side, so a pose
/// whose z axis points away from the camera means the corners were mis-ordered and is refused.
/// Pixels are taken as undistorted (the D415 colour stream and the simulator have no lens
/// distortion; `hal::Intrinsics` carries none).
pub fn estimate_pose(
    corners_px: &[Point2<f64>],
    target: &ChessboardTarget,
    intrinsics: &Intrinsics,
) -> Result<TargetPose, CalibrationError> {
    intrinsics
        .validate()
        .map_err(|e| CalibrationError::InvalidInput(format!("camera intrinsics: {e}")))?;
    let object = target.corners_m();
    if corners_px.len() != object.len() {
        return Err(CalibrationError::InvalidInput(format!(
            "{} corners for a board of {}",
            corners_px.len(),
            object.len()
        )));
    }
    let object_cv = cv::points3(&object);
    let image_cv = cv::points2(corners_px);
    let k = cv::mat3(&intrinsics.k_matrix())?;
    let no_distortion = Mat::default();
    let mut rvec = Mat::default();
    let mut tvec = Mat::default();
    for (flags, guess) in [
        (calib3d::SOLVEPNP_IPPE, false),
        (calib3d::SOLVEPNP_ITERATIVE, true),
    ] {
        let ok = calib3d::solve_pnp(
            &object_cv,
            &image_cv,
            &k,
            &no_distortion,
            &mut rvec,
            &mut tvec,
            guess,
            flags,
        )
        .map_err(|e| CalibrationError::opencv("solvePnP", e))?;
        if !ok {
            return Err(CalibrationError::Target(
                "solvePnP found no pose for the detected corners".into(),
            ));
        }
    }
    let cam_T_target = cv::isometry_from_rvec_tvec(&rvec, &tvec)?;
    if (cam_T_target.rotation * nalgebra::Vector3::z()).z >= 0.0 {
        return Err(CalibrationError::Target(
            "the board's pose faces away from the camera (corners mis-ordered); check the board \
             has one odd and one even corner count and a black square beyond the first corner"
                .into(),
        ));
    }
    let (reprojection_rms_px, reprojection_max_px) =
        reprojection_error_px(&cam_T_target, &object, corners_px, intrinsics);
    Ok(TargetPose {
        cam_T_target,
        reprojection_rms_px,
        reprojection_max_px,
    })
}

/// RMS and maximum distance (px) between `corners_px` and the target corners projected through
/// `cam_T_target` with the pinhole model of `intrinsics`. A point behind the camera counts as
/// infinitely far.
pub fn reprojection_error_px(
    cam_T_target: &Isometry3<f64>,
    corners_m: &[Point3<f64>],
    corners_px: &[Point2<f64>],
    intrinsics: &Intrinsics,
) -> (f64, f64) {
    let mut sum_sq = 0.0;
    let mut max = 0.0f64;
    for (p, uv) in corners_m.iter().zip(corners_px) {
        let d = intrinsics
            .project(&(cam_T_target * p))
            .map_or(f64::INFINITY, |q| (q - uv).norm());
        sum_sq += d * d;
        max = max.max(d);
    }
    ((sum_sq / corners_m.len().max(1) as f64).sqrt(), max)
}

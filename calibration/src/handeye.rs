//! AX = XB: the camera mount `ee_T_cam` from pairs (`base_T_ee`, `cam_T_target`), by each of
//! OpenCV's five `calibrateHandEye` methods, each scored by how consistently it places the fixed
//! target in the base frame.

use crate::cv;
use crate::target::ChessboardTarget;
use crate::CalibrationError;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, UnitQuaternion, Vector3};
use opencv::calib3d::{self, HandEyeCalibrationMethod};
use opencv::core::{Mat, Vector};
use serde::{Deserialize, Serialize};

/// One view: where the arm was and where the camera saw the board.
#[derive(Debug, Clone, PartialEq)]
pub struct View {
    pub q_rad: [f64; hal::arm::DOF],
    pub base_T_ee: Isometry3<f64>,
    pub cam_T_target: Isometry3<f64>,
    /// Detected corners, in the target's order.
    pub corners_px: Vec<nalgebra::Point2<f64>>,
    /// How well `cam_T_target` reprojects onto `corners_px`.
    pub reprojection_rms_px: f64,
}

/// OpenCV's hand-eye methods.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Method {
    Tsai,
    Park,
    Horaud,
    Andreff,
    Daniilidis,
    /// The best of the five, refined on the reprojection error of every corner (see `refine`).
    Refined,
}

impl Method {
    /// The five closed-form methods, in OpenCV's order.
    pub const OPENCV: [Method; 5] = [
        Method::Tsai,
        Method::Park,
        Method::Horaud,
        Method::Andreff,
        Method::Daniilidis,
    ];

    pub fn name(&self) -> &'static str {
        match self {
            Method::Tsai => "tsai",
            Method::Park => "park",
            Method::Horaud => "horaud",
            Method::Andreff => "andreff",
            Method::Daniilidis => "daniilidis",
            Method::Refined => "refined",
        }
    }

    fn opencv(&self) -> Option<HandEyeCalibrationMethod> {
        Some(match self {
            Method::Tsai => HandEyeCalibrationMethod::CALIB_HAND_EYE_TSAI,
            Method::Park => HandEyeCalibrationMethod::CALIB_HAND_EYE_PARK,
            Method::Horaud => HandEyeCalibrationMethod::CALIB_HAND_EYE_HORAUD,
            Method::Andreff => HandEyeCalibrationMethod::CALIB_HAND_EYE_ANDREFF,
            Method::Daniilidis => HandEyeCalibrationMethod::CALIB_HAND_EYE_DANIILIDIS,
            Method::Refined => return None,
        })
    }
}

impl std::fmt::Display for Method {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// How consistently a candidate `ee_T_cam` places the (fixed) target in the base frame:
/// `base_T_target_i = base_T_ee_i · ee_T_cam · cam_T_target_i` should be the same for every
/// view.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Consistency {
    /// RMS over views and corners of each corner's distance from its mean base-frame position:
    /// rotation and translation disagreement in one length, the score methods are ranked by.
    pub corner_rms_mm: f64,
    /// Per-view distance of the target origin from its mean, RMS and maximum.
    pub translation_rms_mm: f64,
    pub translation_max_mm: f64,
    /// Per-view angle of the target orientation from the mean orientation, RMS and maximum.
    pub rotation_rms_deg: f64,
    pub rotation_max_deg: f64,
}

/// One method's answer and its scores.
#[derive(Debug, Clone, PartialEq)]
pub struct MethodResult {
    pub method: Method,
    pub ee_T_cam: Isometry3<f64>,
    pub consistency: Consistency,
    /// The mean target pose this answer implies.
    pub base_T_target: Isometry3<f64>,
    /// Corners reprojected through `ee_T_cam` and the mean target pose, against the detected
    /// ones: RMS over all views (px).
    pub reprojection_rms_px: f64,
}

/// Solve AX = XB with one of OpenCV's methods. OpenCV's naming: gripper = ee,
/// `R_gripper2base` = rotation of `base_T_ee`, `R_target2cam` = of `cam_T_target`, and the
/// answer `cam2gripper` = `ee_T_cam`.
pub fn solve_opencv(views: &[View], method: Method) -> Result<Isometry3<f64>, CalibrationError> {
    let Some(cv_method) = method.opencv() else {
        return Err(CalibrationError::Solve(format!(
            "{method} is not an OpenCV method"
        )));
    };
    if views.len() < 3 {
        return Err(CalibrationError::Solve(format!(
            "AX = XB needs at least 3 views, got {}",
            views.len()
        )));
    }
    let mut r_ee = Vector::<Mat>::new();
    let mut t_ee = Vector::<Mat>::new();
    let mut r_cam = Vector::<Mat>::new();
    let mut t_cam = Vector::<Mat>::new();
    for v in views {
        r_ee.push(cv::mat3(
            v.base_T_ee.rotation.to_rotation_matrix().matrix(),
        )?);
        t_ee.push(cv::col3(&v.base_T_ee.translation.vector)?);
        r_cam.push(cv::mat3(
            v.cam_T_target.rotation.to_rotation_matrix().matrix(),
        )?);
        t_cam.push(cv::col3(&v.cam_T_target.translation.vector)?);
    }
    let mut r = Mat::default();
    let mut t = Mat::default();
    calib3d::calibrate_hand_eye(&r_ee, &t_ee, &r_cam, &t_cam, &mut r, &mut t, cv_method)
        .map_err(|e| CalibrationError::opencv("calibrateHandEye", e))?;
    let r = cv::read_mat3(&r)?;
    let t = cv::read_vec3(&t)?;
    let det = r.determinant();
    if (det - 1.0).abs() > 1e-3 {
        return Err(CalibrationError::Solve(format!(
            "{method} returned a matrix that is not a rotation (det = {det:.4})"
        )));
    }
    Ok(cv::isometry(&r, &t))
}

/// The target pose each view implies for a candidate mount.
pub fn target_poses(views: &[View], ee_T_cam: &Isometry3<f64>) -> Vec<Isometry3<f64>> {
    views
        .iter()
        .map(|v| v.base_T_ee * ee_T_cam * v.cam_T_target)
        .collect()
}

/// Mean of poses: mean translation, and the rotation nearest (Frobenius) to the mean rotation
/// matrix — the chordal L2 mean, which needs no iteration and equals the geodesic mean to
/// second order for the small spreads met here.
pub fn mean_pose(poses: &[Isometry3<f64>]) -> Isometry3<f64> {
    let n = poses.len().max(1) as f64;
    let t: Vector3<f64> = poses
        .iter()
        .map(|p| p.translation.vector)
        .sum::<Vector3<f64>>()
        / n;
    let m: Matrix3<f64> = poses
        .iter()
        .map(|p| *p.rotation.to_rotation_matrix().matrix())
        .sum::<Matrix3<f64>>()
        / n;
    cv::isometry(&nearest_rotation(&m), &t)
}

/// The rotation matrix nearest to `m` in the Frobenius norm: U diag(1, 1, det(U Vᵀ)) Vᵀ.
pub fn nearest_rotation(m: &Matrix3<f64>) -> Matrix3<f64> {
    let svd = m.svd(true, true);
    let (u, v_t) = (svd.u.expect("requested"), svd.v_t.expect("requested"));
    let d = (u * v_t).determinant().signum();
    u * Matrix3::from_diagonal(&Vector3::new(1.0, 1.0, d)) * v_t
}

/// Score a candidate mount by the spread of the target poses it implies (see [`Consistency`]).
pub fn consistency(
    views: &[View],
    ee_T_cam: &Isometry3<f64>,
    target: &ChessboardTarget,
) -> (Consistency, Isometry3<f64>) {
    let poses = target_poses(views, ee_T_cam);
    let mean = mean_pose(&poses);
    let n = poses.len().max(1) as f64;
    let corners = target.corners_m();
    let mut corner_sq = 0.0;
    for c in &corners {
        let pts: Vec<Point3<f64>> = poses.iter().map(|p| p * c).collect();
        let centroid = pts.iter().map(|p| p.coords).sum::<Vector3<f64>>() / n;
        corner_sq += pts
            .iter()
            .map(|p| (p.coords - centroid).norm_squared())
            .sum::<f64>();
    }
    let (mut t_sq, mut t_max, mut r_sq, mut r_max) = (0.0, 0.0f64, 0.0, 0.0f64);
    for p in &poses {
        let dt = (p.translation.vector - mean.translation.vector).norm();
        let dr = mean.rotation.angle_to(&p.rotation);
        t_sq += dt * dt;
        t_max = t_max.max(dt);
        r_sq += dr * dr;
        r_max = r_max.max(dr);
    }
    (
        Consistency {
            corner_rms_mm: (corner_sq / (n * corners.len() as f64)).sqrt() * 1000.0,
            translation_rms_mm: (t_sq / n).sqrt() * 1000.0,
            translation_max_mm: t_max * 1000.0,
            rotation_rms_deg: (r_sq / n).sqrt().to_degrees(),
            rotation_max_deg: r_max.to_degrees(),
        },
        mean,
    )
}

/// RMS reprojection error (px) of every detected corner through the closed chain
/// `cam_T_target = (base_T_ee · ee_T_cam)⁻¹ · base_T_target`.
pub fn chain_reprojection_rms_px(
    views: &[View],
    ee_T_cam: &Isometry3<f64>,
    base_T_target: &Isometry3<f64>,
    target: &ChessboardTarget,
    intrinsics: &hal::Intrinsics,
) -> f64 {
    let corners = target.corners_m();
    let mut sum_sq = 0.0;
    let mut n = 0usize;
    for v in views {
        let cam_T_target = (v.base_T_ee * ee_T_cam).inverse() * base_T_target;
        let (rms, _) = crate::target::reprojection_error_px(
            &cam_T_target,
            &corners,
            &v.corners_px,
            intrinsics,
        );
        sum_sq += rms * rms * corners.len() as f64;
        n += corners.len();
    }
    (sum_sq / n.max(1) as f64).sqrt()
}

/// Run all five OpenCV methods and score each. A method that fails is reported in the second
/// list with its error rather than aborting the others.
pub fn solve_all(
    views: &[View],
    target: &ChessboardTarget,
    intrinsics: &hal::Intrinsics,
) -> (Vec<MethodResult>, Vec<(Method, String)>) {
    let mut ok = Vec::new();
    let mut failed = Vec::new();
    for method in Method::OPENCV {
        match solve_opencv(views, method) {
            Ok(ee_T_cam) => ok.push(score(method, ee_T_cam, views, target, intrinsics)),
            Err(e) => failed.push((method, e.to_string())),
        }
    }
    (ok, failed)
}

/// Scores of one candidate mount.
pub fn score(
    method: Method,
    ee_T_cam: Isometry3<f64>,
    views: &[View],
    target: &ChessboardTarget,
    intrinsics: &hal::Intrinsics,
) -> MethodResult {
    let (consistency, base_T_target) = consistency(views, &ee_T_cam, target);
    MethodResult {
        method,
        ee_T_cam,
        consistency,
        base_T_target,
        reprojection_rms_px: chain_reprojection_rms_px(
            views,
            &ee_T_cam,
            &base_T_target,
            target,
            intrinsics,
        ),
    }
}

/// The candidate with the smallest corner consistency residual.
pub fn best(results: &[MethodResult]) -> Option<&MethodResult> {
    results.iter().min_by(|a, b| {
        a.consistency
            .corner_rms_mm
            .total_cmp(&b.consistency.corner_rms_mm)
    })
}

/// A rotation matrix's deviation from orthonormality, max |RᵀR − I|, and its determinant.
pub fn orthonormality(r: &Matrix3<f64>) -> (f64, f64) {
    (
        (r.transpose() * r - Matrix3::identity()).amax(),
        r.determinant(),
    )
}

/// `UnitQuaternion` from a matrix already checked to be a rotation.
pub fn rotation_from_matrix(r: &Matrix3<f64>) -> UnitQuaternion<f64> {
    UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix(&nearest_rotation(r)))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, Vector3};

    fn pose(t: [f64; 3], axis: [f64; 3], angle_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(
                Vector3::from(axis).normalize() * angle_deg.to_radians(),
            ),
        )
    }

    /// Exact synthetic views: arm poses varied about all axes, `cam_T_target` built from a known
    /// mount and target pose.
    fn synthetic(ee_T_cam: &Isometry3<f64>, base_T_target: &Isometry3<f64>) -> Vec<View> {
        let arm = [
            pose([0.40, 0.00, 0.45], [1.0, 0.0, 0.0], 180.0),
            pose([0.45, 0.10, 0.40], [1.0, 0.3, 0.0], 160.0),
            pose([0.35, -0.10, 0.42], [1.0, -0.2, 0.3], 200.0),
            pose([0.50, 0.05, 0.38], [0.8, 0.5, -0.2], 170.0),
            pose([0.38, 0.08, 0.47], [0.9, -0.4, 0.4], 185.0),
            pose([0.42, -0.06, 0.36], [1.0, 0.1, -0.5], 150.0),
        ];
        arm.iter()
            .map(|base_T_ee| View {
                q_rad: [0.0; 7],
                base_T_ee: *base_T_ee,
                cam_T_target: (base_T_ee * ee_T_cam).inverse() * base_T_target,
                corners_px: Vec::new(),
                reprojection_rms_px: 0.0,
            })
            .collect()
    }

    #[test]
    fn every_opencv_method_recovers_an_exact_mount() {
        let ee_T_cam = pose([0.045, 0.01, -0.085], [0.1, 1.0, 0.05], -25.0);
        let base_T_target = pose([0.45, 0.02, 0.0], [0.0, 0.0, 1.0], 30.0);
        let views = synthetic(&ee_T_cam, &base_T_target);
        for m in Method::OPENCV {
            let x = solve_opencv(&views, m).unwrap();
            let d = x.inverse() * ee_T_cam;
            assert!(
                d.translation.vector.norm() < 1e-6 && d.rotation.angle() < 1e-6,
                "{m}: {d:?}"
            );
        }
    }

    #[test]
    fn refined_is_not_an_opencv_method_and_too_few_views_are_refused() {
        let x = pose([0.0, 0.0, 0.0], [0.0, 0.0, 1.0], 0.0);
        let views = synthetic(&x, &x);
        assert!(solve_opencv(&views, Method::Refined).is_err());
        let msg = solve_opencv(&views[..2], Method::Tsai)
            .unwrap_err()
            .to_string();
        assert!(msg.contains("at least 3 views"), "{msg}");
    }

    /// The exact mount is perfectly consistent; a mount shifted by 2 mm along x moves every
    /// implied target pose by base_R_ee · (2 mm x), whose spread over views is computed here
    /// directly from the arm rotations.
    #[test]
    fn consistency_is_zero_for_the_truth_and_matches_a_direct_computation_otherwise() {
        let ee_T_cam = pose([0.045, 0.0, -0.085], [0.0, 1.0, 0.0], -25.0);
        let base_T_target = pose([0.45, 0.0, 0.0], [0.0, 0.0, 1.0], 10.0);
        let views = synthetic(&ee_T_cam, &base_T_target);
        let target = ChessboardTarget::default();
        let (c, mean) = consistency(&views, &ee_T_cam, &target);
        assert!(c.corner_rms_mm < 1e-9 && c.rotation_max_deg < 1e-9, "{c:?}");
        assert!((mean.translation.vector - base_T_target.translation.vector).norm() < 1e-12);

        let shift = Vector3::new(0.002, 0.0, 0.0);
        let wrong = Isometry3::translation(shift.x, shift.y, shift.z) * ee_T_cam;
        let (c, _) = consistency(&views, &wrong, &target);
        let offsets: Vec<Vector3<f64>> =
            views.iter().map(|v| v.base_T_ee.rotation * shift).collect();
        let centroid = offsets.iter().sum::<Vector3<f64>>() / offsets.len() as f64;
        let rms = (offsets
            .iter()
            .map(|o| (o - centroid).norm_squared())
            .sum::<f64>()
            / offsets.len() as f64)
            .sqrt()
            * 1000.0;
        // A pure translation error moves every corner alike: corner and origin spreads agree.
        assert!(
            (c.corner_rms_mm - rms).abs() < 1e-9,
            "{} vs {rms}",
            c.corner_rms_mm
        );
        assert!((c.translation_rms_mm - rms).abs() < 1e-9);
        assert!(c.rotation_max_deg < 1e-9);
    }

    #[test]
    fn best_picks_the_smallest_corner_residual() {
        let x = pose([0.045, 0.0, -0.085], [0.0, 1.0, 0.0], -25.0);
        let y = pose([0.45, 0.0, 0.0], [0.0, 0.0, 1.0], 10.0);
        let views = synthetic(&x, &y);
        let target = ChessboardTarget::default();
        let intr = hal::Intrinsics::d415_640x480();
        let off = Isometry3::translation(0.003, 0.0, 0.0) * x;
        let results = vec![
            score(Method::Tsai, off, &views, &target, &intr),
            score(Method::Park, x, &views, &target, &intr),
        ];
        assert_eq!(best(&results).unwrap().method, Method::Park);
    }

    #[test]
    fn nearest_rotation_of_a_scaled_rotation_is_the_rotation() {
        let r = *pose([0.0; 3], [0.3, -0.5, 1.0], 70.0)
            .rotation
            .to_rotation_matrix()
            .matrix();
        let got = nearest_rotation(&(r * 0.7));
        assert!((got - r).amax() < 1e-12);
        let (dev, det) = orthonormality(&got);
        assert!(dev < 1e-12 && (det - 1.0).abs() < 1e-12);
    }
}

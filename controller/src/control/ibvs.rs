//! Image-based visual servoing on point features (paper §III-B.1) and the conversion of the
//! camera twist to the end-effector's.

use crate::geometry::camera::interaction_matrix;
use hal::{Intrinsics, Twist};
use nalgebra::{DMatrix, DVector, Isometry3, Point2, Vector6};
use thiserror::Error;

#[derive(Debug, Clone, PartialEq, Error)]
pub enum IbvsError {
    #[error("only {got} matched features, IBVS needs at least {need}")]
    TooFewFeatures { got: usize, need: usize },
    #[error("stacked image Jacobian is ill-conditioned (condition number {condition:.3e}): features nearly collinear or coincident")]
    IllConditioned { condition: f64 },
    #[error("non-finite feature or depth: {0}")]
    NonFinite(String),
}

/// One feature pair for the control law.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct FeaturePair {
    pub current_px: Point2<f64>,
    pub goal_px: Point2<f64>,
    /// Depth used in the interaction matrix (the paper fixes it at 5 cm).
    pub depth_m: f64,
}

/// Result of one IBVS step.
#[derive(Debug, Clone, PartialEq)]
pub struct IbvsStep {
    /// Camera velocity in the camera frame.
    pub cam_twist: Twist,
    /// Mean feature error |f − f*| (px).
    pub mean_error_px: f64,
    /// Condition number of the stacked Jacobian.
    pub condition: f64,
}

/// Feature error, paper eq. (4): `e = f − f*`, stacked `(u₁, v₁, u₂, v₂, …)`, pixels.
pub fn feature_error(pairs: &[FeaturePair]) -> Result<DVector<f64>, IbvsError> {
    let mut e = DVector::zeros(2 * pairs.len());
    for (i, p) in pairs.iter().enumerate() {
        let d = p.current_px - p.goal_px;
        if !(d.x.is_finite() && d.y.is_finite()) {
            return Err(IbvsError::NonFinite(format!("feature {i}")));
        }
        e[2 * i] = d.x;
        e[2 * i + 1] = d.y;
    }
    Ok(e)
}

/// Paper eqs. (5)–(6) stacked over the features: `J ∈ R^{2n×6}`.
pub fn stacked_interaction_matrix(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
) -> Result<DMatrix<f64>, IbvsError> {
    let mut j = DMatrix::zeros(2 * pairs.len(), 6);
    for (i, p) in pairs.iter().enumerate() {
        let ji = interaction_matrix(intr, &p.current_px, p.depth_m)
            .map_err(|e| IbvsError::NonFinite(e.to_string()))?;
        j.fixed_view_mut::<2, 6>(2 * i, 0).copy_from(&ji);
    }
    Ok(j)
}

/// Far more than a 2n×6 SVD of finite entries ever needs.
const SVD_MAX_ITERATIONS: usize = 10_000;

/// Paper eq. (7), §III-B.1: `ν_c = −λ_i J⁺ e` with `e = f − f*` (eq. (4)) and `J⁺` the Moore–Penrose
/// pseudo-inverse of the stacked Jacobian. Refuses fewer than `min_features` pairs (≥ 3: six
/// unknowns need six equations) and a Jacobian whose condition number exceeds `max_condition`,
/// instead of dividing by a near-singular matrix.
pub fn ibvs_velocity(
    intr: &Intrinsics,
    pairs: &[FeaturePair],
    gain_per_s: f64,
    min_features: usize,
    max_condition: f64,
) -> Result<IbvsStep, IbvsError> {
    let need = min_features.max(3);
    if pairs.len() < need {
        return Err(IbvsError::TooFewFeatures {
            got: pairs.len(),
            need,
        });
    }
    let e = feature_error(pairs)?;
    let err_sum: f64 = (0..pairs.len()).map(|i| e[2 * i].hypot(e[2 * i + 1])).sum();
    let j = stacked_interaction_matrix(intr, pairs)?;
    // Absurd pixels (far outside any image) overflow the Jacobian; nalgebra's SVD would iterate
    // forever on inf/NaN, and is given an iteration bound for the same reason.
    if !j.iter().all(|x| x.is_finite()) {
        return Err(IbvsError::NonFinite("image Jacobian overflows".into()));
    }
    let svd = j
        .try_svd(true, true, f64::EPSILON, SVD_MAX_ITERATIONS)
        .ok_or_else(|| IbvsError::NonFinite("image Jacobian SVD did not converge".into()))?;
    let s_max = svd.singular_values.max();
    let s_min = svd.singular_values.min();
    let condition = if s_min > 0.0 {
        s_max / s_min
    } else {
        f64::INFINITY
    };
    if !(condition.is_finite() && condition <= max_condition) {
        return Err(IbvsError::IllConditioned { condition });
    }
    let j_pinv = svd
        .pseudo_inverse(0.0)
        .map_err(|e| IbvsError::NonFinite(e.to_string()))?;
    let nu: DVector<f64> = -(j_pinv * e) * gain_per_s;
    let nu6 = Vector6::from_column_slice(nu.as_slice());
    Ok(IbvsStep {
        cam_twist: Twist::from_vector(&nu6),
        mean_error_px: err_sum / pairs.len() as f64,
        condition,
    })
}

/// The paper's `ᵉJ_c`: the end-effector twist (base frame, about the TCP) that moves the rigidly
/// attached camera with `cam_twist` (camera frame, about the camera origin).
pub fn cam_twist_to_base_ee_twist(
    cam_twist: &Twist,
    base_T_cam: &Isometry3<f64>,
    base_T_ee: &Isometry3<f64>,
) -> Twist {
    let w = base_T_cam.rotation * cam_twist.angular_rad_s;
    let v_cam = base_T_cam.rotation * cam_twist.linear_m_s;
    let r = base_T_ee.translation.vector - base_T_cam.translation.vector;
    Twist::new(v_cam + w.cross(&r), w)
}

/// Velocity continuity at the PBVS → IBVS switch (ViSP-style continuous sequencing): the IBVS
/// command plus the jump it would cause, decaying as `e^{−μ t}`:
/// `ν(t) = ν_ibvs(t) + (ν_pbvs(t₀) − ν_ibvs(t₀)) e^{−μ (t − t₀)}`. At `t₀` the output equals the
/// last PBVS command; it converges to pure IBVS with time constant 1/μ.
pub fn blend_at_switch(
    ibvs_now: &Twist,
    jump_at_switch: &Twist,
    since_switch_s: f64,
    mu_per_s: f64,
) -> Twist {
    let k = (-mu_per_s * since_switch_s.max(0.0)).exp();
    Twist::new(
        ibvs_now.linear_m_s + jump_at_switch.linear_m_s * k,
        ibvs_now.angular_rad_s + jump_at_switch.angular_rad_s * k,
    )
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point3, Translation3, UnitQuaternion, Vector3};

    fn intr() -> Intrinsics {
        Intrinsics::d415_640x480()
    }

    /// A static square of points in front of the camera at `z`, projected from `world_T_cam`.
    fn project_all(pts: &[Point3<f64>], world_T_cam: &Isometry3<f64>) -> Vec<Point2<f64>> {
        pts.iter()
            .map(|p| intr().project(&(world_T_cam.inverse() * p)).unwrap())
            .collect()
    }

    #[test]
    fn ibvs_converges_along_straight_image_paths_with_exact_depth() {
        let pts: Vec<Point3<f64>> = [(-0.03, -0.02), (0.03, -0.025), (0.025, 0.03), (-0.02, 0.02)]
            .iter()
            .map(|(x, y)| Point3::new(*x, *y, 0.3))
            .collect();
        let goal_cam = Isometry3::translation(0.0, 0.0, 0.2);
        let goal = project_all(&pts, &goal_cam);
        let mut cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.015, 0.12),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.2),
        );
        let start = project_all(&pts, &cam);
        let dt = 0.002;
        let mut max_dev: f64 = 0.0;
        for _ in 0..6000 {
            let cur = project_all(&pts, &cam);
            // Straightness: distance of each feature from the start→goal segment.
            for ((c, s), g) in cur.iter().zip(&start).zip(&goal) {
                let d = g - s;
                let t = ((c - s).dot(&d) / d.norm_squared()).clamp(0.0, 1.0);
                max_dev = max_dev.max((c - (s + d * t)).norm());
            }
            let pairs: Vec<FeaturePair> = cur
                .iter()
                .zip(&goal)
                .zip(&pts)
                .map(|((c, g), p)| FeaturePair {
                    current_px: *c,
                    goal_px: *g,
                    depth_m: (cam.inverse() * p).z,
                })
                .collect();
            let step = ibvs_velocity(&intr(), &pairs, 1.0, 3, 1e6).unwrap();
            // Integrate the camera twist expressed in the camera frame.
            let tw = step.cam_twist;
            cam *= Isometry3::from_parts(
                Translation3::from(tw.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(tw.angular_rad_s * dt),
            );
        }
        let err: f64 = project_all(&pts, &cam)
            .iter()
            .zip(&goal)
            .map(|(a, b)| (a - b).norm())
            .sum::<f64>()
            / 4.0;
        assert!(err < 0.05, "final error {err} px");
        assert!((cam.translation.vector - goal_cam.translation.vector).norm() < 1e-3);
        // With exact depth, the exponential decay of e makes the paths straight (up to Euler
        // integration of the rotation).
        assert!(
            max_dev < 1.0,
            "paths deviate {max_dev} px from straight lines"
        );
    }

    /// Integrating `ν_c` at the camera rate (33 ms steps) moves the camera so that four points
    /// seen from the start reach their image positions at the goal, and the camera ends there.
    #[test]
    fn ibvs_at_camera_rate_drives_the_camera_to_the_goal_pose() {
        let k = intr();
        let world_pts = [
            Point3::new(-0.03, -0.03, 0.0),
            Point3::new(0.03, -0.03, 0.0),
            Point3::new(0.03, 0.03, 0.0),
            Point3::new(-0.04, 0.02, 0.0),
        ];
        let world_T_goal = Isometry3::translation(0.0, 0.0, -0.10);
        let mut world_T_cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, -0.16),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.3),
        );
        let goal = project_all(&world_pts, &world_T_goal);
        for _ in 0..400 {
            let pairs: Vec<FeaturePair> = world_pts
                .iter()
                .zip(&goal)
                .map(|(p, g)| {
                    let c = world_T_cam.inverse() * p;
                    FeaturePair {
                        current_px: k.project(&c).unwrap(),
                        goal_px: *g,
                        depth_m: c.z,
                    }
                })
                .collect();
            let tw = ibvs_velocity(&k, &pairs, 1.0, 3, 1e6).unwrap().cam_twist;
            world_T_cam *= Isometry3::new(tw.linear_m_s * 0.033, tw.angular_rad_s * 0.033);
        }
        let dp = (world_T_cam.translation.vector - world_T_goal.translation.vector).norm();
        assert!(dp < 1e-5, "camera ends {dp} m from the goal");
    }

    #[test]
    fn too_few_and_collinear_features_are_refused() {
        let p = |u, v| FeaturePair {
            current_px: Point2::new(u, v),
            goal_px: Point2::new(u + 1.0, v),
            depth_m: 0.05,
        };
        assert_eq!(
            ibvs_velocity(&intr(), &[p(100.0, 100.0), p(200.0, 100.0)], 1.0, 3, 1e4),
            Err(IbvsError::TooFewFeatures { got: 2, need: 3 })
        );
        let same = [
            p(100.0, 100.0),
            p(100.0, 100.0),
            p(100.0, 100.0),
            p(100.0, 100.0),
        ];
        assert!(matches!(
            ibvs_velocity(&intr(), &same, 1.0, 3, 1e4),
            Err(IbvsError::IllConditioned { .. })
        ));
        let mut nan = [p(100.0, 100.0), p(200.0, 100.0), p(150.0, 200.0)];
        nan[1].current_px.x = f64::NAN;
        assert!(matches!(
            ibvs_velocity(&intr(), &nan, 1.0, 3, 1e4),
            Err(IbvsError::NonFinite(_))
        ));
    }

    #[test]
    fn camera_twist_maps_to_the_same_rigid_motion_of_the_tcp() {
        let base_T_ee = Isometry3::from_parts(
            Translation3::new(0.4, 0.1, 0.3),
            UnitQuaternion::from_euler_angles(3.1, 0.1, -0.3),
        );
        let ee_T_cam = Isometry3::from_parts(
            Translation3::new(0.045, 0.0, -0.085),
            UnitQuaternion::from_euler_angles(0.0, -0.44, 0.0),
        );
        let base_T_cam = base_T_ee * ee_T_cam;
        let cam_twist = Twist::new(
            Vector3::new(0.01, -0.02, 0.03),
            Vector3::new(0.2, -0.1, 0.3),
        );
        let ee_tw = cam_twist_to_base_ee_twist(&cam_twist, &base_T_cam, &base_T_ee);
        // Move the camera by the twist for a small dt; the TCP must move as ee_tw says.
        let dt = 1e-6;
        let cam_next = base_T_cam
            * Isometry3::from_parts(
                Translation3::from(cam_twist.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(cam_twist.angular_rad_s * dt),
            );
        let ee_next = cam_next * ee_T_cam.inverse();
        let v = (ee_next.translation.vector - base_T_ee.translation.vector) / dt;
        let w = (ee_next.rotation * base_T_ee.rotation.inverse()).scaled_axis() / dt;
        assert!(
            (v - ee_tw.linear_m_s).norm() < 1e-6,
            "{v} vs {}",
            ee_tw.linear_m_s
        );
        assert!((w - ee_tw.angular_rad_s).norm() < 1e-6);
    }

    #[test]
    fn blend_starts_at_the_last_pbvs_command_and_decays_to_ibvs() {
        let pbvs = Twist::new(Vector3::new(0.1, 0.0, -0.05), Vector3::zeros());
        let ibvs0 = Twist::new(Vector3::new(0.0, 0.02, -0.01), Vector3::new(0.0, 0.0, 0.1));
        let jump = Twist::new(
            pbvs.linear_m_s - ibvs0.linear_m_s,
            pbvs.angular_rad_s - ibvs0.angular_rad_s,
        );
        let at0 = blend_at_switch(&ibvs0, &jump, 0.0, 5.0);
        assert!((at0.linear_m_s - pbvs.linear_m_s).norm() < 1e-15);
        let late = blend_at_switch(&ibvs0, &jump, 2.0, 5.0);
        assert!((late.linear_m_s - ibvs0.linear_m_s).norm() < 1e-5);
    }
}

//! Franka Emika Panda (FER) kinematics and limits, from Franka's published modified-DH table and
//! limit sheet. Pure functions shared by the simulator, the command path and the real backend's
//! checks, so there is one source of truth for the geometry.

use crate::arm::DOF;
use nalgebra::{Isometry3, Matrix6, SMatrix, SVector, Translation3, UnitQuaternion, Vector3};

/// Joint position limits (rad).
pub const Q_MIN_RAD: [f64; DOF] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
pub const Q_MAX_RAD: [f64; DOF] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits (rad/s).
pub const DQ_MAX_RAD_S: [f64; DOF] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];
/// Joint acceleration limits (rad/s²).
pub const DDQ_MAX_RAD_S2: [f64; DOF] = [15.0, 7.5, 10.0, 12.5, 15.0, 20.0, 20.0];
/// Joint jerk limits (rad/s³).
pub const DDDQ_MAX_RAD_S3: [f64; DOF] = [7500.0, 3750.0, 5000.0, 6250.0, 7500.0, 10000.0, 10000.0];
/// The stricter of the Panda's sheet above and libfranka ≥ 0.10's uniform
/// `kMaxJointAcceleration` (10 rad/s²) / `kMaxJointJerk` (5000 rad/s³), which an FCI v10
/// control box (and franka-sim, whatever protocol it speaks) checks a joint-velocity stream
/// `dq_c` with. A command shaped inside these passes either robot generation.
pub const DDQ_STREAM_MAX_RAD_S2: [f64; DOF] = [10.0, 7.5, 10.0, 10.0, 10.0, 10.0, 10.0];
pub const DDDQ_STREAM_MAX_RAD_S3: [f64; DOF] =
    [5000.0, 3750.0, 5000.0, 5000.0, 5000.0, 5000.0, 5000.0];

/// Franka's "ready" configuration: flange pointing straight down above the table.
pub const Q_READY_RAD: [f64; DOF] = [
    0.0,
    -std::f64::consts::FRAC_PI_4,
    0.0,
    -3.0 * std::f64::consts::FRAC_PI_4,
    0.0,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_4,
];

/// Cartesian limits of the end-effector (Franka's FCI limit sheet).
pub const EE_LINEAR_VEL_MAX_M_S: f64 = 1.7;
pub const EE_LINEAR_ACC_MAX_M_S2: f64 = 13.0;
pub const EE_LINEAR_JERK_MAX_M_S3: f64 = 6500.0;
pub const EE_ANGULAR_VEL_MAX_RAD_S: f64 = 2.5;
pub const EE_ANGULAR_ACC_MAX_RAD_S2: f64 = 25.0;
pub const EE_ANGULAR_JERK_MAX_RAD_S3: f64 = 12500.0;

/// Franka Hand stroke.
pub const HAND_MAX_WIDTH_M: f64 = 0.08;
/// A Franka Hand finger: 20 mm across the jaw (the hand's x), 8 mm thick outward from its pad
/// (along the jaw), 45 mm from the fingertip up to the hand body.
pub const FINGER_WIDTH_M: f64 = 0.020;
pub const FINGER_THICKNESS_M: f64 = 0.008;
pub const FINGER_LENGTH_M: f64 = 0.045;
/// The hand body above the fingers: across the jaw (x), along it (y), height (z).
pub const HAND_BODY_SIZE_M: [f64; 3] = [0.063, 0.204, 0.0584];
/// Flange to TCP (between the fingertips) along the flange z axis.
pub const FLANGE_TO_TCP_M: f64 = 0.1034;

/// Modified (Craig) DH parameters per joint: (a_{i-1}, d_i, α_{i-1}).
const DH: [(f64, f64, f64); DOF] = [
    (0.0, 0.333, 0.0),
    (0.0, 0.0, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.316, std::f64::consts::FRAC_PI_2),
    (0.0825, 0.0, std::f64::consts::FRAC_PI_2),
    (-0.0825, 0.384, -std::f64::consts::FRAC_PI_2),
    (0.0, 0.0, std::f64::consts::FRAC_PI_2),
    (0.088, 0.0, std::f64::consts::FRAC_PI_2),
];
const FLANGE_D_M: f64 = 0.107;

/// One modified-DH link transform: RotX(α) · TransX(a) · RotZ(θ) · TransZ(d). RotX leaves the x
/// translation unchanged and RotZ the z translation, so it is two rigid motions.
fn mdh(a_m: f64, d_m: f64, alpha_rad: f64, theta_rad: f64) -> Isometry3<f64> {
    let rot_x = UnitQuaternion::from_axis_angle(&Vector3::x_axis(), alpha_rad);
    let rot_z = UnitQuaternion::from_axis_angle(&Vector3::z_axis(), theta_rad);
    Isometry3::from_parts(Translation3::new(a_m, 0.0, 0.0), rot_x)
        * Isometry3::from_parts(Translation3::new(0.0, 0.0, d_m), rot_z)
}

/// Frames of joints 1..7 (z = joint axis) followed by the flange, all in the base frame.
pub fn joint_frames(q_rad: &[f64; DOF]) -> [Isometry3<f64>; DOF + 1] {
    let mut frames = [Isometry3::identity(); DOF + 1];
    let mut base_T_i = Isometry3::identity();
    for (i, (&(a, d, alpha), &q)) in DH.iter().zip(q_rad.iter()).enumerate() {
        base_T_i *= mdh(a, d, alpha, q);
        frames[i] = base_T_i;
    }
    frames[DOF] = base_T_i * mdh(0.0, FLANGE_D_M, 0.0, 0.0);
    frames
}

/// Pose of the flange (before the hand) in the base frame.
pub fn base_T_flange(q_rad: &[f64; DOF]) -> Isometry3<f64> {
    joint_frames(q_rad)[DOF]
}

/// Pose of the TCP relative to the flange: the Franka Hand is rotated −π/4 about z and its TCP is
/// 0.1034 m further along z.
pub fn flange_T_ee() -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(0.0, 0.0, FLANGE_TO_TCP_M),
        UnitQuaternion::from_axis_angle(&Vector3::z_axis(), -std::f64::consts::FRAC_PI_4),
    )
}

/// Pose of the TCP (end-effector) in the base frame.
pub fn base_T_ee(q_rad: &[f64; DOF]) -> Isometry3<f64> {
    base_T_flange(q_rad) * flange_T_ee()
}

/// Geometric Jacobian of the TCP in the base frame: rows (v, ω), columns joints.
pub fn geometric_jacobian(q_rad: &[f64; DOF]) -> SMatrix<f64, 6, DOF> {
    let frames = joint_frames(q_rad);
    let p_ee = (frames[DOF] * flange_T_ee()).translation.vector;
    let mut jac = SMatrix::<f64, 6, DOF>::zeros();
    for (i, f) in frames.iter().take(DOF).enumerate() {
        let z = f.rotation * Vector3::z();
        let lin = z.cross(&(p_ee - f.translation.vector));
        jac.fixed_view_mut::<3, 1>(0, i).copy_from(&lin);
        jac.fixed_view_mut::<3, 1>(3, i).copy_from(&z);
    }
    jac
}

/// Joint velocities that realise an end-effector twist (base frame, TCP origin), by damped least
/// squares: dq = Jᵀ (J Jᵀ + λ² I)⁻¹ ν. The damping keeps the solution bounded near singularities
/// at the cost of a small tracking error there.
pub fn resolve_twist_dls(
    q_rad: &[f64; DOF],
    base_twist: &SVector<f64, 6>,
    damping: f64,
) -> [f64; DOF] {
    let jac = geometric_jacobian(q_rad);
    let jjt: Matrix6<f64> = jac * jac.transpose() + Matrix6::identity() * (damping * damping);
    let mut dq = [0.0; DOF];
    if let Some(chol) = jjt.cholesky() {
        let y = chol.solve(base_twist);
        let v = jac.transpose() * y;
        dq.copy_from_slice(v.as_slice());
    }
    dq
}

/// Pose error `e` of `current` towards `target`, both in the base frame: the translation and
/// the rotation vector (axis × angle) of `R_target · R_currentᵀ`. PBVS (paper §III-A.2) drives
/// it to zero; the inverse kinematics below too.
pub fn pose_error(
    current: &Isometry3<f64>,
    target: &Isometry3<f64>,
) -> (Vector3<f64>, Vector3<f64>) {
    let dp = target.translation.vector - current.translation.vector;
    let dr = (target.rotation * current.rotation.inverse()).scaled_axis();
    (dp, dr)
}

/// Joint positions placing the TCP at `base_T_ee_target`, by damped Newton iterations from
/// `q_seed`, kept inside the joint limits. `None` if it does not converge to 0.1 mm / 0.01° —
/// the pose is out of reach or the seed is on the wrong side of a singularity.
pub fn inverse_kinematics(
    base_T_ee_target: &Isometry3<f64>,
    q_seed: &[f64; DOF],
) -> Option<[f64; DOF]> {
    let mut q = *q_seed;
    for _ in 0..500 {
        let (dp, dr) = pose_error(&base_T_ee(&q), base_T_ee_target);
        if dp.norm() < 1e-4 && dr.norm() < 1.7e-4 {
            return within_joint_limits(&q, 0.0).then_some(q);
        }
        let e = SVector::<f64, 6>::from([dp.x, dp.y, dp.z, dr.x, dr.y, dr.z]);
        let dq = resolve_twist_dls(&q, &e, 0.05);
        for i in 0..DOF {
            q[i] = (q[i] + dq[i]).clamp(Q_MIN_RAD[i], Q_MAX_RAD[i]);
        }
    }
    None
}

/// Manipulability sqrt(det(J Jᵀ)); near zero at singular configurations.
pub fn manipulability(q_rad: &[f64; DOF]) -> f64 {
    let jac = geometric_jacobian(q_rad);
    (jac * jac.transpose()).determinant().max(0.0).sqrt()
}

/// Whether every joint is inside its limits by at least `margin_rad`.
pub fn within_joint_limits(q_rad: &[f64; DOF], margin_rad: f64) -> bool {
    q_rad
        .iter()
        .zip(Q_MIN_RAD.iter().zip(Q_MAX_RAD.iter()))
        .all(|(q, (lo, hi))| *q >= lo + margin_rad && *q <= hi - margin_rad)
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::f64::consts::PI;

    const READY: [f64; DOF] = [
        0.0,
        -PI / 4.0,
        0.0,
        -3.0 * PI / 4.0,
        0.0,
        PI / 2.0,
        PI / 4.0,
    ];

    #[test]
    fn flange_at_ready_pose_matches_reference() {
        let t = base_T_flange(&READY);
        let p = t.translation.vector;
        assert!(
            (p - Vector3::new(0.306891, 0.0, 0.590282)).norm() < 1e-6,
            "{p}"
        );
        let z = t.rotation * Vector3::z();
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-9, "{z}");
    }

    #[test]
    fn flange_at_zero_matches_reference() {
        let p = base_T_flange(&[0.0; DOF]).translation.vector;
        assert!((p - Vector3::new(0.088, 0.0, 0.926)).norm() < 1e-9, "{p}");
    }

    #[test]
    fn tcp_is_offset_along_flange_z() {
        let f = base_T_flange(&READY);
        let e = base_T_ee(&READY);
        let along = f.rotation * Vector3::z() * FLANGE_TO_TCP_M;
        assert!((e.translation.vector - f.translation.vector - along).norm() < 1e-12);
        // Hand rotated −π/4 about the flange z axis.
        let rel = f.inverse() * e;
        assert!((rel.rotation.angle() - PI / 4.0).abs() < 1e-12);
    }

    /// Central differences of FK: linear part from TCP position, angular from the rotation log.
    fn numeric_jacobian(q: &[f64; DOF]) -> SMatrix<f64, 6, DOF> {
        let h = 1e-6;
        let mut jac = SMatrix::<f64, 6, DOF>::zeros();
        for i in 0..DOF {
            let mut qp = *q;
            let mut qm = *q;
            qp[i] += h;
            qm[i] -= h;
            let tp = base_T_ee(&qp);
            let tm = base_T_ee(&qm);
            let dp = (tp.translation.vector - tm.translation.vector) / (2.0 * h);
            let dr = (tp.rotation * tm.rotation.inverse()).scaled_axis() / (2.0 * h);
            jac.fixed_view_mut::<3, 1>(0, i).copy_from(&dp);
            jac.fixed_view_mut::<3, 1>(3, i).copy_from(&dr);
        }
        jac
    }

    #[test]
    fn jacobian_matches_finite_differences() {
        let configs = [
            READY,
            [0.3, -0.5, 0.2, -2.0, 0.4, 1.8, -0.3],
            [-1.0, 0.7, -0.8, -1.2, 1.5, 0.9, 2.0],
            [0.0; DOF],
        ];
        for q in configs {
            let diff = geometric_jacobian(&q) - numeric_jacobian(&q);
            assert!(diff.amax() < 1e-6, "max diff {} at {q:?}", diff.amax());
        }
    }

    #[test]
    fn dls_realises_twist_away_from_singularities() {
        let nu = SVector::<f64, 6>::from([0.05, -0.02, 0.03, 0.1, -0.05, 0.2]);
        let dq = resolve_twist_dls(&READY, &nu, 1e-3);
        let achieved = geometric_jacobian(&READY) * SVector::<f64, DOF>::from(dq);
        assert!((achieved - nu).norm() < 1e-4, "{achieved}");
    }

    #[test]
    fn ik_recovers_a_reachable_pose() {
        let q_true = [0.2, -0.5, 0.1, -2.2, 0.1, 1.8, 0.9];
        let target = base_T_ee(&q_true);
        let q = inverse_kinematics(&target, &READY).expect("reachable");
        let (dp, dr) = pose_error(&base_T_ee(&q), &target);
        assert!(
            (dp.norm_squared() + dr.norm_squared()).sqrt() < 2e-4,
            "{dp} {dr}"
        );
        let far = Isometry3::translation(2.0, 0.0, 0.5);
        assert!(inverse_kinematics(&far, &READY).is_none());
    }

    #[test]
    fn ready_pose_inside_limits() {
        assert!(within_joint_limits(&READY, 0.05));
        assert!(!within_joint_limits(&[0.0; DOF], 0.0)); // joint 4 max is −0.0698
    }
}

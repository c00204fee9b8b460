//! Position-based visual servoing towards the synthesised grasp (paper §III-A.2).

use crate::control::ibvs::cam_twist_to_base_ee_twist;
use hal::panda::pose_error;
use hal::Twist;
use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use serde::{Deserialize, Serialize};

/// The diagonal of the paper's 6×6 gain λ_p (1/s per axis), and the speeds the approach may not
/// exceed (the command path's limits are for safety; these shape the approach).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PbvsGains {
    pub linear_per_s: [f64; 3],
    pub angular_per_s: [f64; 3],
    pub max_linear_m_s: f64,
    pub max_angular_rad_s: f64,
}

impl Default for PbvsGains {
    fn default() -> Self {
        Self {
            linear_per_s: [1.0, 1.0, 1.0],
            angular_per_s: [1.5, 1.5, 1.5],
            max_linear_m_s: 0.25,
            max_angular_rad_s: 0.8,
        }
    }
}

/// Paper §III-A.2: `ν = λ_p e`, the spatial velocity in the world (base) frame of a frame at
/// `base_T_frame` (its origin's velocity and its angular velocity) that drives the pose error `e`
/// towards `base_T_goal` to zero exponentially, axis by axis, scaled down as a whole when it
/// would exceed the approach speeds (so the path stays straight).
pub fn pbvs_velocity(
    base_T_frame: &Isometry3<f64>,
    base_T_goal: &Isometry3<f64>,
    gains: &PbvsGains,
) -> Twist {
    let (dp, dr) = pose_error(base_T_frame, base_T_goal);
    let v = Vector3::from(gains.linear_per_s).component_mul(&dp);
    let w = Vector3::from(gains.angular_per_s).component_mul(&dr);
    Twist::new(v, w).capped(gains.max_linear_m_s, gains.max_angular_rad_s)
}

/// PBVS of the camera (the paper's `e = ᶜξ_c*`), in the variant that keeps the grasp point in
/// view: the camera turns towards its goal orientation (`ω = λ_ω θu`) while its translation
/// cancels the sweep that turning about its own centre would cause, so the grasp point moves on
/// a straight line in the camera frame (`ᶜṖ = −λ_v (ᶜP − ᶜ*P)`, Chaumette & Hutchinson's
/// PBVS with the target centre kept straight). Turning a tilted wrist camera about itself would
/// otherwise swing an object 10–20 cm off its axis out of the image. Returned as the
/// end-effector twist (base frame, about the TCP).
pub fn pbvs_camera_velocity(
    base_T_ee: &Isometry3<f64>,
    ee_T_cam: &Isometry3<f64>,
    base_T_grasp: &Isometry3<f64>,
    base_P_target: &Point3<f64>,
    gains: &PbvsGains,
) -> Twist {
    let base_T_cam = base_T_ee * ee_T_cam;
    let base_T_cam_goal = base_T_grasp * ee_T_cam;
    let cam_T_goal = base_T_cam.inverse() * base_T_cam_goal;
    let rotation_vector = cam_T_goal.rotation.scaled_axis();
    let cam_p = base_T_cam.inverse() * base_P_target;
    let goal_p = base_T_cam_goal.inverse() * base_P_target;
    let w = Vector3::from(gains.angular_per_s).component_mul(&rotation_vector);
    let v =
        Vector3::from(gains.linear_per_s).component_mul(&(cam_p - goal_p)) - w.cross(&cam_p.coords);
    let cam_twist = Twist::new(v, w).capped(gains.max_linear_m_s, gains.max_angular_rad_s);
    cam_twist_to_base_ee_twist(&cam_twist, &base_T_cam, base_T_ee)
}

/// Paper eq. (2): the camera pose that makes the end-effector coincide with the grasp,
/// relative to the current camera: `cam_T_cam* = cam_T_grasp · ee_T_cam`.
pub fn desired_camera_pose(
    cam_T_grasp: &Isometry3<f64>,
    ee_T_cam: &Isometry3<f64>,
) -> Isometry3<f64> {
    cam_T_grasp * ee_T_cam
}

/// The end-effector pose that grasps at `base_P_s` (the surface point the synthesiser chose):
/// the paper's grasp frame has roll = pitch = 0 (fingers normal to the table, approach from
/// above) and yaw = the jaw angle. The jaw axis is given in the base frame and projected onto the
/// table plane; of the two equivalent yaws (θ, θ + π) the one nearer the current hand yaw is
/// taken so the wrist never spins half a turn. The TCP goes `depth_below_surface_m` below the
/// surface point so the finger pads overlap the object's side, but never below `floor_z_m`.
pub fn grasp_pose(
    base_P_s: &Point3<f64>,
    base_jaw_axis: &Vector3<f64>,
    current_base_T_ee: &Isometry3<f64>,
    depth_below_surface_m: f64,
    floor_z_m: f64,
) -> Option<Isometry3<f64>> {
    let mut y = Vector3::new(base_jaw_axis.x, base_jaw_axis.y, 0.0).try_normalize(1e-9)?;
    let current_y = current_base_T_ee.rotation * Vector3::y();
    if y.dot(&current_y) < 0.0 {
        y = -y;
    }
    let z = Vector3::new(0.0, 0.0, -1.0);
    let x = y.cross(&z);
    let rot = UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(
        Matrix3::from_columns(&[x, y, z]),
    ));
    let p = Vector3::new(
        base_P_s.x,
        base_P_s.y,
        (base_P_s.z - depth_below_surface_m).max(floor_z_m),
    );
    p.iter()
        .all(|v| v.is_finite())
        .then(|| Isometry3::from_parts(Translation3::from(p), rot))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pbvs_drives_the_pose_error_to_zero() {
        let goal = Isometry3::from_parts(
            Translation3::new(0.5, 0.1, 0.1),
            UnitQuaternion::from_euler_angles(3.1, 0.05, 0.7),
        );
        let mut ee = Isometry3::from_parts(
            Translation3::new(0.4, -0.05, 0.35),
            UnitQuaternion::from_euler_angles(3.0, -0.1, 0.2),
        );
        let gains = PbvsGains::default();
        let dt = 0.001;
        let e0 = pose_error(&ee, &goal);
        for _ in 0..10000 {
            let tw = pbvs_velocity(&ee, &goal, &gains);
            // Integrate the base-frame twist: the TCP translates, the frame rotates about base axes.
            ee = Isometry3::from_parts(
                Translation3::from(ee.translation.vector + tw.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(tw.angular_rad_s * dt) * ee.rotation,
            );
        }
        let (dp, dr) = pose_error(&ee, &goal);
        assert!(
            dp.norm() < 1e-3 * e0.0.norm() && dr.norm() < 1e-3 * e0.1.norm(),
            "{dp} {dr}"
        );
    }

    #[test]
    fn the_error_decays_axis_by_axis_at_its_gain() {
        let ee = Isometry3::translation(0.0, 0.0, 0.0);
        let goal = Isometry3::translation(0.1, -0.2, 0.3);
        let gains = PbvsGains {
            linear_per_s: [1.0, 2.0, 3.0],
            angular_per_s: [1.0; 3],
            max_linear_m_s: 10.0,
            max_angular_rad_s: 10.0,
        };
        let tw = pbvs_velocity(&ee, &goal, &gains);
        assert!((tw.linear_m_s - Vector3::new(0.1, -0.4, 0.9)).norm() < 1e-12);
    }

    #[test]
    fn speed_caps_scale_the_whole_twist() {
        let goal = Isometry3::from_parts(
            Translation3::new(1.0, 0.0, 0.0),
            UnitQuaternion::from_euler_angles(0.0, 0.0, 0.1),
        );
        let tw = pbvs_velocity(&Isometry3::identity(), &goal, &PbvsGains::default());
        assert!((tw.linear_m_s.norm() - 0.25).abs() < 1e-12);
        // Direction preserved: the angular part shrank by the same factor.
        assert!((tw.angular_rad_s.z - 0.1 * 1.5 * 0.25).abs() < 1e-12);
    }

    #[test]
    fn camera_pbvs_keeps_the_grasp_point_on_a_straight_line_and_arrives() {
        let ee_T_cam = Isometry3::from_parts(
            Translation3::new(0.035, 0.0, -0.085),
            UnitQuaternion::from_euler_angles(0.0, -0.26, 0.0),
        );
        let grasp = Isometry3::from_parts(
            Translation3::new(0.5, 0.05, 0.05),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 1.2),
        );
        let target = Point3::new(0.5, 0.05, 0.068);
        let mut ee = Isometry3::from_parts(
            Translation3::new(0.35, -0.1, 0.35),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let p0 = (ee * ee_T_cam).inverse() * target;
        let p_goal = (grasp * ee_T_cam).inverse() * target;
        let dt = 0.002;
        let mut max_off: f64 = 0.0;
        for _ in 0..20000 {
            let tw = pbvs_camera_velocity(&ee, &ee_T_cam, &grasp, &target, &PbvsGains::default());
            ee = Isometry3::from_parts(
                Translation3::from(ee.translation.vector + tw.linear_m_s * dt),
                UnitQuaternion::from_scaled_axis(tw.angular_rad_s * dt) * ee.rotation,
            );
            // The target in the camera frame stays on the segment from its start to its goal.
            let p = (ee * ee_T_cam).inverse() * target;
            let d = (p_goal - p0).normalize();
            max_off = max_off.max(((p - p0) - d * (p - p0).dot(&d)).norm());
        }
        assert!((ee.translation.vector - grasp.translation.vector).norm() < 1e-4);
        assert!((ee.rotation.angle_to(&grasp.rotation)) < 1e-4);
        assert!(
            max_off < 2e-3,
            "target left the straight line by {max_off} m"
        );
    }

    #[test]
    fn desired_camera_pose_puts_the_ee_on_the_grasp() {
        let ee_T_cam = Isometry3::from_parts(
            Translation3::new(0.045, 0.0, -0.085),
            UnitQuaternion::from_euler_angles(0.0, -0.4, 0.0),
        );
        let base_T_ee = Isometry3::from_parts(
            Translation3::new(0.4, 0.0, 0.4),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.3),
        );
        let base_T_grasp = Isometry3::from_parts(
            Translation3::new(0.5, 0.05, 0.05),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, -0.4),
        );
        let base_T_cam = base_T_ee * ee_T_cam;
        let cam_T_grasp = base_T_cam.inverse() * base_T_grasp;
        let cam_T_goal = desired_camera_pose(&cam_T_grasp, &ee_T_cam);
        // At the goal camera pose, the end-effector is at the grasp.
        let base_T_ee_goal = base_T_cam * cam_T_goal * ee_T_cam.inverse();
        assert!((base_T_ee_goal.to_homogeneous() - base_T_grasp.to_homogeneous()).norm() < 1e-12);
    }

    #[test]
    fn grasp_pose_points_down_across_the_jaw_axis_and_keeps_the_wrist_yaw() {
        let current = Isometry3::from_parts(
            Translation3::new(0.45, 0.0, 0.4),
            UnitQuaternion::from_euler_angles(std::f64::consts::PI, 0.0, 0.0),
        );
        let axis = Vector3::new(0.6, 0.8, 0.1); // current hand y is −y: this points away from it
        let g = grasp_pose(&Point3::new(0.5, 0.02, 0.07), &axis, &current, 0.02, 0.005).unwrap();
        assert!((g.translation.vector - Vector3::new(0.5, 0.02, 0.05)).norm() < 1e-12);
        let (x, y, z) = (
            g.rotation * Vector3::x(),
            g.rotation * Vector3::y(),
            g.rotation * Vector3::z(),
        );
        assert!((z - Vector3::new(0.0, 0.0, -1.0)).norm() < 1e-12);
        assert!(
            (y.dot(&Vector3::new(-0.6, -0.8, 0.0)) - 1.0).abs() < 1e-12,
            "flipped towards the current yaw: {y}"
        );
        assert!((x.cross(&y) - z).norm() < 1e-12, "right-handed");
        // Floor clamp.
        let low = grasp_pose(&Point3::new(0.5, 0.0, 0.01), &axis, &current, 0.02, 0.005).unwrap();
        assert_eq!(low.translation.z, 0.005);
        assert!(grasp_pose(
            &Point3::new(0.5, 0.0, 0.01),
            &Vector3::z(),
            &current,
            0.02,
            0.0
        )
        .is_none());
    }
}

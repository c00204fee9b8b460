//! Helpers shared by the simulator-backed tests.
#![allow(dead_code)]

use nalgebra::{Isometry3, Matrix3, Point3, Rotation3, Translation3, UnitQuaternion, Vector3};
use sim_hal::{SimConfig, SimWorld};

/// The calibration target's frame in the sim object's frame: the print is the sheet's top.
pub fn obj_T_target() -> Isometry3<f64> {
    Isometry3::translation(0.0, 0.0, sim_hal::targets::SHEET_THICKNESS_M)
}

pub fn chessboard_world(seed: u64) -> SimWorld {
    SimWorld::new(SimConfig {
        object: "chessboard".into(),
        seed,
        ..SimConfig::default()
    })
    .unwrap()
}

/// Camera at `eye` with its optical axis through `centre` and image x axis as close to `x_hint`
/// as the axis allows (Gram–Schmidt), rolled by `roll_rad` about the optical axis.
pub fn look_at(
    eye: Point3<f64>,
    centre: Point3<f64>,
    x_hint: Vector3<f64>,
    roll_rad: f64,
) -> Isometry3<f64> {
    let z = (centre - eye).normalize();
    let x = (x_hint - z * z.dot(&x_hint)).normalize();
    let y = z.cross(&x);
    let r = Rotation3::from_matrix_unchecked(Matrix3::from_columns(&[x, y, z]));
    Isometry3::from_parts(
        Translation3::from(eye.coords),
        UnitQuaternion::from_rotation_matrix(&r)
            * UnitQuaternion::from_axis_angle(&Vector3::z_axis(), roll_rad),
    )
}

/// Translation (mm) and rotation (deg) between two poses.
pub fn pose_difference(a: &Isometry3<f64>, b: &Isometry3<f64>) -> (f64, f64) {
    let d = a.inverse() * b;
    (
        d.translation.vector.norm() * 1000.0,
        d.rotation.angle().to_degrees(),
    )
}

//! Control-side pieces of the IBVS phase (paper §III-B): goal-feature prediction, the feature
//! error and the IBVS velocity law.

pub mod goal_prediction;

pub use goal_prediction::{
    goal_camera_pose, goal_footprint, predict_goal_features, GoalFeature, GoalPrediction,
};

use hal::Intrinsics;
use nalgebra::{DMatrix, DVector, Point2, Vector6};
use thiserror::Error;

use crate::geometry::camera::{interaction_matrix, GeometryError};

#[derive(Debug, Clone, PartialEq, Error)]
pub enum IbvsError {
    #[error("IBVS needs at least 3 feature points, got {0}")]
    TooFewFeatures(usize),
    #[error("{what} has {got} entries, expected {expected}")]
    LengthMismatch {
        what: &'static str,
        got: usize,
        expected: usize,
    },
    #[error(transparent)]
    Geometry(#[from] GeometryError),
    #[error("the stacked image Jacobian is rank deficient")]
    RankDeficient,
}

/// Feature error, paper eq. (m:error): `e = f − f*`, stacked `(u₁, v₁, u₂, v₂, …)`, pixels.
pub fn feature_error(
    f_px: &[Point2<f64>],
    f_star_px: &[Point2<f64>],
) -> Result<DVector<f64>, IbvsError> {
    if f_px.len() != f_star_px.len() {
        return Err(IbvsError::LengthMismatch {
            what: "goal features",
            got: f_star_px.len(),
            expected: f_px.len(),
        });
    }
    Ok(DVector::from_iterator(
        2 * f_px.len(),
        f_px.iter()
            .zip(f_star_px)
            .flat_map(|(f, s)| [f.x - s.x, f.y - s.y]),
    ))
}

/// The IBVS law of §III-B.1: stack `J_p(fᵢ, zᵢ)` (eq. m:imageJacobian3) into `J` and return the
/// camera velocity `ν_c = −λ J⁺ e` (camera frame, `(v, ω)`), `e` from eq. (m:error). The caller
/// maps it to the end-effector with `ᵉJ_c`.
pub fn ibvs_camera_velocity(
    intrinsics: &Intrinsics,
    f_px: &[Point2<f64>],
    f_star_px: &[Point2<f64>],
    z_m: &[f64],
    gain: f64,
) -> Result<Vector6<f64>, IbvsError> {
    let n = f_px.len();
    if n < 3 {
        return Err(IbvsError::TooFewFeatures(n));
    }
    if z_m.len() != n {
        return Err(IbvsError::LengthMismatch {
            what: "depths",
            got: z_m.len(),
            expected: n,
        });
    }
    let e = feature_error(f_px, f_star_px)?;
    let mut j = DMatrix::<f64>::zeros(2 * n, 6);
    for (i, (f, z)) in f_px.iter().zip(z_m).enumerate() {
        j.fixed_view_mut::<2, 6>(2 * i, 0)
            .copy_from(&interaction_matrix(intrinsics, f, *z)?);
    }
    let svd = j.svd(true, true);
    let s_max = svd.singular_values.max();
    if !(s_max.is_finite() && svd.rank(s_max * 1e-9) == 6) {
        return Err(IbvsError::RankDeficient);
    }
    let j_pinv = svd
        .pseudo_inverse(s_max * 1e-9)
        .map_err(|_| IbvsError::RankDeficient)?;
    let v = -gain * j_pinv * e;
    Ok(Vector6::from_iterator(v.iter().copied()))
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

    /// Closed loop on a simulated camera: integrating `ν_c` moves the camera so that four points
    /// seen from the start pose reach their image positions at the goal pose, and the camera
    /// ends at the goal pose.
    #[test]
    fn ibvs_drives_camera_to_goal() {
        let k = Intrinsics::d415_640x480();
        let world_pts = [
            Point3::new(-0.03, -0.03, 0.0),
            Point3::new(0.03, -0.03, 0.0),
            Point3::new(0.03, 0.03, 0.0),
            Point3::new(-0.04, 0.02, 0.0),
        ];
        // Cameras look along world +z at the plane z = 0 from negative z.
        let world_T_goal = Isometry3::from_parts(
            Translation3::new(0.0, 0.0, -0.10),
            UnitQuaternion::identity(),
        );
        let mut world_T_cam = Isometry3::from_parts(
            Translation3::new(0.02, -0.01, -0.16),
            UnitQuaternion::from_euler_angles(0.05, -0.04, 0.3),
        );
        let view = |world_T_cam: &Isometry3<f64>| -> (Vec<Point2<f64>>, Vec<f64>) {
            world_pts
                .iter()
                .map(|p| {
                    let c = world_T_cam.inverse() * p;
                    (k.project(&c).unwrap(), c.z)
                })
                .unzip()
        };
        let (goal_px, _) = view(&world_T_goal);
        let dt = 0.033;
        for _ in 0..400 {
            let (f, z) = view(&world_T_cam);
            let nu = ibvs_camera_velocity(&k, &f, &goal_px, &z, 1.0).unwrap();
            let step = Isometry3::new(
                Vector3::new(nu[0], nu[1], nu[2]) * dt,
                Vector3::new(nu[3], nu[4], nu[5]) * dt,
            );
            world_T_cam *= step;
        }
        let (f, _) = view(&world_T_cam);
        let e = feature_error(&f, &goal_px).unwrap();
        assert!(e.norm() < 1e-3, "residual feature error {} px", e.norm());
        let dp = (world_T_cam.translation.vector - world_T_goal.translation.vector).norm();
        assert!(dp < 1e-5, "camera ends {dp} m from the goal");
    }

    #[test]
    fn ibvs_rejects_bad_input() {
        let k = Intrinsics::d415_640x480();
        let f = [Point2::new(100.0, 100.0), Point2::new(200.0, 100.0)];
        assert_eq!(
            ibvs_camera_velocity(&k, &f, &f, &[0.1, 0.1], 1.0),
            Err(IbvsError::TooFewFeatures(2))
        );
        // Three identical points: rank deficient.
        let f = [Point2::new(100.0, 100.0); 3];
        assert_eq!(
            ibvs_camera_velocity(&k, &f, &f, &[0.1; 3], 1.0),
            Err(IbvsError::RankDeficient)
        );
        let f = [
            Point2::new(100.0, 100.0),
            Point2::new(200.0, 100.0),
            Point2::new(150.0, 300.0),
        ];
        assert!(matches!(
            ibvs_camera_velocity(&k, &f, &f, &[0.1, f64::NAN, 0.1], 1.0),
            Err(IbvsError::Geometry(_))
        ));
        assert!(feature_error(&f, &f[..2]).is_err());
    }
}

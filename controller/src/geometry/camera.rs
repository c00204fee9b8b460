//! Pinhole camera geometry of the paper (§III-A.1 and §III-B.1).
//!
//! Frames follow `hal`: the camera frame has z along the optical axis, x to the right of the image
//! and y down; pixel centres are at integer coordinates. Poses are `a_T_b` (pose of `b` in `a`).

use hal::Intrinsics;
use nalgebra::{Isometry3, Matrix2, Matrix2x6, Matrix3x4, Point2, Point3, Vector2};
use thiserror::Error;

/// Why a geometric computation has no answer.
#[derive(Debug, Clone, PartialEq, Error)]
pub enum GeometryError {
    #[error("non-finite input: {0}")]
    NonFinite(&'static str),
    /// The viewing ray is (nearly) parallel to the plane of constant world Z, so eq. (1) has no
    /// unique solution.
    #[error("degenerate geometry: {0}")]
    Degenerate(&'static str),
    #[error("point is not in front of the camera (w = {w})")]
    BehindCamera { w: f64 },
}

/// The paper's camera matrix `C(ξ) = K [R | t]` (3×4), mapping homogeneous world points to
/// homogeneous pixels, for a camera whose pose in the world is `world_T_cam`
/// (so `[R | t]` is `cam_T_world`). The projection equation of §III-A.1 (unnumbered).
pub fn camera_matrix(intrinsics: &Intrinsics, world_T_cam: &Isometry3<f64>) -> Matrix3x4<f64> {
    let cam_T_world = world_T_cam.inverse();
    let rt = cam_T_world
        .to_homogeneous()
        .fixed_view::<3, 4>(0, 0)
        .into_owned();
    intrinsics.k_matrix() * rt
}

/// Projects a world point with a camera matrix `C` (the projection equation of §III-A.1): `(u, v, w)ᵀ = C (X, Y, Z, 1)ᵀ`,
/// pixel `= (u/w, v/w)`. Fails for non-finite input and for points with `w <= 0` (at or behind
/// the camera plane).
pub fn project(c: &Matrix3x4<f64>, world_p_m: &Point3<f64>) -> Result<Point2<f64>, GeometryError> {
    if !world_p_m.coords.iter().all(|x| x.is_finite()) {
        return Err(GeometryError::NonFinite("world point"));
    }
    let h = c * world_p_m.to_homogeneous();
    if h.z.is_nan() || h.z <= 0.0 {
        return Err(GeometryError::BehindCamera { w: h.z });
    }
    Ok(Point2::new(h.x / h.z, h.y / h.z))
}

/// Back-projects pixel `f = (u, v)` to the world point on the plane of world coordinate
/// `Z = z_world_m`, by the paper's partitioned solve of the camera matrix, eq. (1).
///
/// Partition `C = [[A, B, C₁], [D, E, F]]` with `A` 2×2, `B`, `C₁` 2×1, `D` 1×2, `E`, `F` scalars.
/// From `f w = A (X,Y)ᵀ + B Z + C₁` and `w = D (X,Y)ᵀ + E Z + F`:
///
/// `(X, Y)ᵀ = (f D − A)⁻¹ [B Z + C₁ − (E Z + F) f]`.
///
/// The paper prints the matrix as `Dᵀ fᵀ − A`; `Dᵀ fᵀ` is the transpose of the outer product
/// `f D` that the derivation yields. The two agree whenever `D = 0`, i.e. in the camera-frame
/// case `C = K [I | 0]` the paper uses (world frame = camera frame, `Z` = depth), but not for a
/// general pose, so the derived form is implemented (the tests show the difference).
///
/// In the camera-frame case `Z` is the depth along the optical axis; for a general pose it is
/// the world-frame Z coordinate of the point.
pub fn back_project(
    c: &Matrix3x4<f64>,
    f_px: &Point2<f64>,
    z_world_m: f64,
) -> Result<Point3<f64>, GeometryError> {
    if !(f_px.x.is_finite() && f_px.y.is_finite()) {
        return Err(GeometryError::NonFinite("pixel"));
    }
    if !z_world_m.is_finite() {
        return Err(GeometryError::NonFinite("Z"));
    }
    if !c.iter().all(|x| x.is_finite()) {
        return Err(GeometryError::NonFinite("camera matrix"));
    }
    let a = c.fixed_view::<2, 2>(0, 0).into_owned();
    let b = c.fixed_view::<2, 1>(0, 2).into_owned();
    let c1 = c.fixed_view::<2, 1>(0, 3).into_owned();
    let d = c.fixed_view::<1, 2>(2, 0).into_owned();
    let e = c[(2, 2)];
    let ff = c[(2, 3)];
    let f = Vector2::new(f_px.x, f_px.y);
    let m: Matrix2<f64> = f * d - a;
    let rhs = b * z_world_m + c1 - f * (e * z_world_m + ff);
    // Relative conditioning check: the ray is parallel to the plane Z = const when M is singular.
    let scale = a.norm().max(f.norm() * d.norm()).max(f64::MIN_POSITIVE);
    if m.determinant().abs() < 1e-12 * scale * scale {
        return Err(GeometryError::Degenerate(
            "viewing ray parallel to the plane of constant Z",
        ));
    }
    let xy = m
        .try_inverse()
        .ok_or(GeometryError::Degenerate("singular (fD - A)"))?
        * rhs;
    let p = Point3::new(xy.x, xy.y, z_world_m);
    // The solution must lie in front of the camera.
    let w = (c * p.to_homogeneous()).z;
    if w.is_nan() || w <= 0.0 {
        return Err(GeometryError::BehindCamera { w });
    }
    Ok(p)
}

/// The point-feature image Jacobian (interaction matrix) in pixel units, paper eq.
/// (6), with the paper's convention `ḟ = J_p ν_c`, where `ν_c = (v, ω)` is the
/// velocity of the camera expressed in the camera frame and `f = (u, v)` the pixel position of a
/// static point at depth `z_m`.
///
/// Derived from the pinhole model: a static point seen from a moving camera has
/// `Ṗ = −v − ω × P`; with `ū = u − c_x = f_x X/Z`, `v̄ = v − c_y = f_y Y/Z`:
///
/// ```text
/// J_p = [ −f_x/Z   0      ū/Z   ū v̄/f_y          −(f_x² + ū²)/f_x   f_x v̄/f_y ]
///       [  0      −f_y/Z  v̄/Z   (f_y² + v̄²)/f_y  −ū v̄/f_x          −f_y ū/f_x ]
/// ```
///
/// With `f_x = f_y = f` this is the paper's matrix with its typos corrected: the printed
/// `−(f + u²)/f` is `−(f² + ū²)/f`, `(f + v̄²)/f` is `(f² + v̄²)/f`, and the (1,4) entry is
/// `+ū v̄/f` (printed `ū v̄/(−f)`). The unit tests check it against a central finite difference of
/// the projection under a small camera motion.
pub fn interaction_matrix(
    intrinsics: &Intrinsics,
    f_px: &Point2<f64>,
    z_m: f64,
) -> Result<Matrix2x6<f64>, GeometryError> {
    if !(f_px.x.is_finite() && f_px.y.is_finite()) {
        return Err(GeometryError::NonFinite("pixel"));
    }
    if !z_m.is_finite() {
        return Err(GeometryError::NonFinite("depth"));
    }
    if z_m <= 0.0 {
        return Err(GeometryError::BehindCamera { w: z_m });
    }
    let (fx, fy) = (intrinsics.fx_px, intrinsics.fy_px);
    let ub = f_px.x - intrinsics.cx_px;
    let vb = f_px.y - intrinsics.cy_px;
    #[rustfmt::skip]
    let j = Matrix2x6::new(
        -fx / z_m, 0.0, ub / z_m, ub * vb / fy, -(fx * fx + ub * ub) / fx, fx * vb / fy,
        0.0, -fy / z_m, vb / z_m, (fy * fy + vb * vb) / fy, -ub * vb / fx, -fy * ub / fx,
    );
    Ok(j)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Translation3, UnitQuaternion, Vector3, Vector6};
    use rand::{Rng, SeedableRng};
    use rand_chacha::ChaCha8Rng;

    fn intr() -> Intrinsics {
        Intrinsics {
            width_px: 640,
            height_px: 480,
            fx_px: 615.0,
            fy_px: 610.0,
            cx_px: 321.3,
            cy_px: 238.7,
        }
    }

    fn random_pose(rng: &mut ChaCha8Rng) -> Isometry3<f64> {
        let axis = Vector3::new(
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
            rng.gen_range(-1.0..1.0),
        );
        let angle = rng.gen_range(-3.0..3.0);
        Isometry3::from_parts(
            Translation3::new(
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
                rng.gen_range(-1.0..1.0),
            ),
            UnitQuaternion::from_scaled_axis(axis.normalize() * angle),
        )
    }

    #[test]
    fn camera_matrix_at_identity_is_k_i0() {
        let c = camera_matrix(&intr(), &Isometry3::identity());
        let k = intr().k_matrix();
        assert!((c.fixed_view::<3, 3>(0, 0) - k).norm() < 1e-12);
        assert!(c.column(3).norm() < 1e-12);
    }

    #[test]
    fn project_agrees_with_hal_intrinsics_for_a_general_pose() {
        let mut rng = ChaCha8Rng::seed_from_u64(7);
        let k = intr();
        for _ in 0..200 {
            let world_T_cam = random_pose(&mut rng);
            let cam_p = Point3::new(
                rng.gen_range(-0.3..0.3),
                rng.gen_range(-0.3..0.3),
                rng.gen_range(0.05..2.0),
            );
            let world_p = world_T_cam * cam_p;
            let c = camera_matrix(&k, &world_T_cam);
            let a = project(&c, &world_p).unwrap();
            let b = k.project(&cam_p).unwrap();
            assert!((a - b).norm() < 1e-8, "{a} vs {b}");
        }
        let c = camera_matrix(&k, &Isometry3::identity());
        assert!(matches!(
            project(&c, &Point3::new(0.0, 0.0, -1.0)),
            Err(GeometryError::BehindCamera { .. })
        ));
        assert!(project(&c, &Point3::new(f64::NAN, 0.0, 1.0)).is_err());
    }

    /// Eq. (1) equals the pinhole inverse to 1e-9, camera-frame case.
    #[test]
    fn eq_xy_camera_frame_equals_pinhole_inverse() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let k = intr();
        let c = camera_matrix(&k, &Isometry3::identity());
        for _ in 0..1000 {
            let f = Point2::new(rng.gen_range(-50.0..700.0), rng.gen_range(-50.0..530.0));
            let z = rng.gen_range(0.02..3.0);
            let p = back_project(&c, &f, z).unwrap();
            let q = k.deproject(&f, z);
            assert!((p - q).norm() < 1e-9, "{p} vs {q}");
        }
    }

    /// Done-when item 3, general pose: pick a world point, project it with `C(ξ)`, back-project
    /// with its world Z and compare with the pinhole inverse (camera frame, its depth) mapped to
    /// the world.
    #[test]
    fn eq_xy_general_pose_equals_pinhole_inverse() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let k = intr();
        let mut worst = 0.0f64;
        let mut tested = 0;
        while tested < 1000 {
            let world_T_cam = random_pose(&mut rng);
            let cam_p = Point3::new(
                rng.gen_range(-0.4..0.4),
                rng.gen_range(-0.3..0.3),
                rng.gen_range(0.1..1.5),
            );
            let world_p = world_T_cam * cam_p;
            // Skip rays nearly parallel to the plane Z = const: eq. (1) is ill-conditioned there
            // by construction (it would be a test of conditioning, not of the formula).
            let ray_world = world_T_cam.rotation * cam_p.coords.normalize();
            if ray_world.z.abs() < 0.2 {
                continue;
            }
            let c = camera_matrix(&k, &world_T_cam);
            let f = project(&c, &world_p).unwrap();
            let p = back_project(&c, &f, world_p.z).unwrap();
            let q = world_T_cam * k.deproject(&f, cam_p.z);
            worst = worst.max((p - q).norm());
            tested += 1;
        }
        assert!(worst < 1e-9, "worst error {worst:e} m");
    }

    /// The paper's literal `Dᵀfᵀ − A` only works when `D = 0`; for a general pose it is wrong,
    /// which is why [`back_project`] uses `f D − A`.
    #[test]
    fn eq_xy_as_printed_fails_for_a_general_pose() {
        let k = intr();
        let world_T_cam = Isometry3::from_parts(
            Translation3::new(0.1, -0.2, 0.5),
            UnitQuaternion::from_euler_angles(0.4, -0.3, 0.2),
        );
        let c = camera_matrix(&k, &world_T_cam);
        let world_p = world_T_cam * Point3::new(0.05, 0.02, 0.4);
        let f = project(&c, &world_p).unwrap();
        let a = c.fixed_view::<2, 2>(0, 0).into_owned();
        let d = c.fixed_view::<1, 2>(2, 0).into_owned();
        let fv = Vector2::new(f.x, f.y);
        let rhs = c.fixed_view::<2, 1>(0, 2) * world_p.z + c.fixed_view::<2, 1>(0, 3)
            - fv * (c[(2, 2)] * world_p.z + c[(2, 3)]);
        let printed = (d.transpose() * fv.transpose() - a).try_inverse().unwrap() * rhs;
        let derived = back_project(&c, &f, world_p.z).unwrap();
        assert!((derived.xy() - world_p.xy()).norm() < 1e-9);
        assert!((printed - world_p.xy().coords).norm() > 1e-3);
    }

    #[test]
    fn back_project_rejects_bad_input() {
        let k = intr();
        let c = camera_matrix(&k, &Isometry3::identity());
        assert!(matches!(
            back_project(&c, &Point2::new(f64::NAN, 1.0), 0.5),
            Err(GeometryError::NonFinite(_))
        ));
        assert!(back_project(&c, &Point2::new(1.0, 1.0), f64::NAN).is_err());
        // Depth behind the camera.
        assert!(matches!(
            back_project(&c, &Point2::new(100.0, 100.0), -0.5),
            Err(GeometryError::BehindCamera { .. })
        ));
        // Camera looking along world X: the central ray is parallel to the plane Z = const.
        let world_T_cam = Isometry3::from_parts(
            Translation3::identity(),
            UnitQuaternion::from_euler_angles(0.0, std::f64::consts::FRAC_PI_2, 0.0),
        );
        let c = camera_matrix(&k, &world_T_cam);
        assert!(matches!(
            back_project(&c, &Point2::new(k.cx_px, k.cy_px), 0.3),
            Err(GeometryError::Degenerate(_))
        ));
    }

    /// eq. (6) against a central finite difference of the projection of a static
    /// point while the camera moves with twist `ν_c` (in its own frame) for ±dt.
    #[test]
    fn interaction_matrix_matches_finite_difference() {
        let k = intr();
        let mut rng = ChaCha8Rng::seed_from_u64(3);
        for _ in 0..100 {
            let cam_p = Point3::new(
                rng.gen_range(-0.2..0.2),
                rng.gen_range(-0.15..0.15),
                rng.gen_range(0.05..1.0),
            );
            let f = k.project(&cam_p).unwrap();
            let j = interaction_matrix(&k, &f, cam_p.z).unwrap();
            for axis in 0..6 {
                let mut nu = Vector6::zeros();
                nu[axis] = 1.0;
                let dt = 1e-6;
                let moved = |s: f64| {
                    // Camera displaced by exp(s ν): the static point seen from the new pose.
                    let cam_T_cam2 = Isometry3::new(
                        Vector3::new(nu[0], nu[1], nu[2]) * s,
                        Vector3::new(nu[3], nu[4], nu[5]) * s,
                    );
                    k.project(&(cam_T_cam2.inverse() * cam_p)).unwrap()
                };
                let fd = (moved(dt) - moved(-dt)) / (2.0 * dt);
                let col = j.column(axis);
                let err = (Vector2::new(col[0], col[1]) - fd).norm();
                let tol = 1e-5 * (1.0 + fd.norm());
                assert!(err < tol, "axis {axis}: J {col:?} vs FD {fd:?}");
            }
        }
    }

    /// The paper's matrix as printed (with f_x = f_y) differs from the derivation: it has the
    /// wrong sign in (1,4) and drops f in `(f + u²)`.
    #[test]
    fn interaction_matrix_corrects_paper_typos() {
        let mut k = intr();
        k.fy_px = k.fx_px;
        let f = Point2::new(400.0, 300.0);
        let j = interaction_matrix(&k, &f, 0.3).unwrap();
        let (ub, vb, fl) = (f.x - k.cx_px, f.y - k.cy_px, k.fx_px);
        assert!((j[(0, 3)] - ub * vb / fl).abs() < 1e-9);
        assert!((j[(0, 3)] - ub * vb / (-fl)).abs() > 1.0);
        assert!((j[(0, 4)] + (fl * fl + ub * ub) / fl).abs() < 1e-9);
        assert!((j[(0, 5)] - vb).abs() < 1e-9);
        assert!((j[(1, 5)] + ub).abs() < 1e-9);
        assert!(interaction_matrix(&k, &f, 0.0).is_err());
        assert!(interaction_matrix(&k, &Point2::new(f64::NAN, 0.0), 0.3).is_err());
    }
}

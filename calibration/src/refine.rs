//! Optional refinement: adjust `ee_T_cam` and the target's base pose together to minimise the
//! reprojection error of every detected corner through the closed chain
//! `cam_T_target_i = (base_T_ee_i · ee_T_cam)⁻¹ · base_T_target`.
//!
//! Why: the closed-form methods fit per-view PnP poses, whose depth is the least certain part
//! and which all weigh equally; the chain model uses the pixels themselves, weighs each corner
//! by what it measures, and enforces one rigid target — the maximum-likelihood answer for
//! Gaussian pixel noise when the arm poses are exact.
//!
//! They rarely are: with encoder noise the chain model absorbs each view's end-effector
//! translation error into the mount's rotation (an image shift is explained equally by either),
//! so `SolveConfig::refine` is off by default — see the study in `tests/sim_calibration.rs`.

use crate::handeye::View;
use crate::target::ChessboardTarget;
use crate::CalibrationError;
use nalgebra::{DMatrix, DVector, Isometry3, Point3, SVector, Vector3};

/// A corner that lands behind the camera during the search costs this much (px), keeping the
/// cost finite and steering away from such poses.
const BEHIND_CAMERA_PX: f64 = 1000.0;

/// The refined answer.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Refined {
    pub ee_T_cam: Isometry3<f64>,
    pub base_T_target: Isometry3<f64>,
    pub initial_rms_px: f64,
    pub final_rms_px: f64,
    pub iterations: usize,
}

/// Apply a local update (translation, rotation vector) on the right: `T · exp(δ)`.
fn perturb(t: &Isometry3<f64>, d: &[f64]) -> Isometry3<f64> {
    t * Isometry3::new(
        Vector3::new(d[0], d[1], d[2]),
        Vector3::new(d[3], d[4], d[5]),
    )
}

/// Stacked pixel residuals (u, v per corner per view) of the chain model.
fn residuals(
    views: &[View],
    corners_m: &[Point3<f64>],
    intrinsics: &hal::Intrinsics,
    ee_T_cam: &Isometry3<f64>,
    base_T_target: &Isometry3<f64>,
) -> DVector<f64> {
    let mut r = DVector::zeros(views.len() * corners_m.len() * 2);
    let mut k = 0;
    for v in views {
        let cam_T_target = (v.base_T_ee * ee_T_cam).inverse() * base_T_target;
        for (p, uv) in corners_m.iter().zip(&v.corners_px) {
            match intrinsics.project(&(cam_T_target * p)) {
                Some(q) => {
                    r[k] = q.x - uv.x;
                    r[k + 1] = q.y - uv.y;
                }
                None => {
                    r[k] = BEHIND_CAMERA_PX;
                    r[k + 1] = BEHIND_CAMERA_PX;
                }
            }
            k += 2;
        }
    }
    r
}

/// Levenberg–Marquardt over the 12 parameters (6 for the mount, 6 for the target), with a
/// central-difference Jacobian (cheap at 12 columns and free of derivation mistakes).
pub fn refine(
    views: &[View],
    target: &ChessboardTarget,
    intrinsics: &hal::Intrinsics,
    ee_T_cam: &Isometry3<f64>,
    base_T_target: &Isometry3<f64>,
) -> Result<Refined, CalibrationError> {
    let corners = target.corners_m();
    if views.is_empty() || views.iter().any(|v| v.corners_px.len() != corners.len()) {
        return Err(CalibrationError::Solve(
            "refinement needs views carrying every detected corner".into(),
        ));
    }
    let eval =
        |x: &Isometry3<f64>, y: &Isometry3<f64>| residuals(views, &corners, intrinsics, x, y);
    let (mut x, mut y) = (*ee_T_cam, *base_T_target);
    let mut r = eval(&x, &y);
    let n_res = r.len() as f64 / 2.0;
    let initial_rms_px = (r.norm_squared() / n_res).sqrt();
    let mut cost = r.norm_squared();
    let mut lambda = 1e-3;
    let mut iterations = 0;
    let h = 1e-7;
    for _ in 0..100 {
        iterations += 1;
        let mut jac = DMatrix::zeros(r.len(), 12);
        for j in 0..12 {
            let mut d = [0.0; 12];
            d[j] = h;
            let rp = eval(&perturb(&x, &d[..6]), &perturb(&y, &d[6..]));
            d[j] = -h;
            let rm = eval(&perturb(&x, &d[..6]), &perturb(&y, &d[6..]));
            jac.set_column(j, &((rp - rm) / (2.0 * h)));
        }
        let jtj = jac.transpose() * &jac;
        let jtr = jac.transpose() * &r;
        let mut improved = false;
        for _ in 0..10 {
            let mut a = jtj.clone();
            for i in 0..12 {
                a[(i, i)] += lambda * jtj[(i, i)].max(1e-9);
            }
            let Some(step) = a.cholesky().map(|c| c.solve(&(-&jtr))) else {
                lambda *= 10.0;
                continue;
            };
            let step = SVector::<f64, 12>::from_iterator(step.iter().copied());
            let (x_new, y_new) = (
                perturb(&x, &step.as_slice()[..6]),
                perturb(&y, &step.as_slice()[6..]),
            );
            let r_new = eval(&x_new, &y_new);
            let cost_new = r_new.norm_squared();
            if cost_new < cost {
                let gain = cost - cost_new;
                x = x_new;
                y = y_new;
                r = r_new;
                cost = cost_new;
                lambda = (lambda * 0.3).max(1e-12);
                improved = gain > 1e-12 * cost.max(1e-30) && step.norm() > 1e-12;
                break;
            }
            lambda *= 10.0;
        }
        if !improved {
            break;
        }
    }
    Ok(Refined {
        ee_T_cam: x,
        base_T_target: y,
        initial_rms_px,
        final_rms_px: (cost / n_res).sqrt(),
        iterations,
    })
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::{Point2, Translation3, UnitQuaternion};

    fn pose(t: [f64; 3], axis: [f64; 3], angle_deg: f64) -> Isometry3<f64> {
        Isometry3::from_parts(
            Translation3::new(t[0], t[1], t[2]),
            UnitQuaternion::from_scaled_axis(
                Vector3::from(axis).normalize() * angle_deg.to_radians(),
            ),
        )
    }

    /// Views whose corners are the exact pinhole projections through a known chain, plus a
    /// deterministic ±`noise_px` pattern.
    fn views(x: &Isometry3<f64>, y: &Isometry3<f64>, noise_px: f64) -> Vec<View> {
        let intr = hal::Intrinsics::d415_640x480();
        let target = ChessboardTarget::default();
        let cams = [
            pose([0.45, 0.0, 0.36], [1.0, 0.0, 0.0], 180.0),
            pose([0.40, 0.12, 0.33], [1.0, 0.35, 0.0], 158.0),
            pose([0.52, -0.10, 0.30], [1.0, -0.3, 0.3], 200.0),
            pose([0.36, -0.05, 0.38], [0.9, 0.4, -0.3], 165.0),
            pose([0.50, 0.09, 0.34], [1.0, -0.2, 0.5], 190.0),
        ];
        cams.iter()
            .enumerate()
            .map(|(i, base_T_cam)| {
                let base_T_ee = base_T_cam * x.inverse();
                let cam_T_target = base_T_cam.inverse() * y;
                let corners_px = target
                    .corners_m()
                    .iter()
                    .enumerate()
                    .map(|(k, p)| {
                        let q = intr.project(&(cam_T_target * p)).unwrap();
                        let s = if (i + k) % 2 == 0 { 1.0 } else { -1.0 };
                        Point2::new(q.x + s * noise_px, q.y - s * noise_px)
                    })
                    .collect();
                View {
                    q_rad: [0.0; 7],
                    base_T_ee,
                    cam_T_target,
                    corners_px,
                    reprojection_rms_px: 0.0,
                }
            })
            .collect()
    }

    #[test]
    fn recovers_the_exact_chain_from_a_perturbed_start() {
        let x = pose([0.045, 0.0, -0.085], [0.0, 1.0, 0.0], -25.0);
        let y = pose([0.45, 0.01, 0.0], [0.0, 0.0, 1.0], 20.0);
        let v = views(&x, &y, 0.0);
        let x0 = pose([0.005, -0.004, 0.003], [1.0, 1.0, 0.0], 1.0) * x;
        let y0 = pose([-0.003, 0.002, 0.001], [0.0, 1.0, 1.0], 0.5) * y;
        let r = refine(
            &v,
            &ChessboardTarget::default(),
            &hal::Intrinsics::d415_640x480(),
            &x0,
            &y0,
        )
        .unwrap();
        let d = r.ee_T_cam.inverse() * x;
        assert!(d.translation.vector.norm() < 1e-6, "{d:?}");
        assert!(d.rotation.angle() < 1e-7);
        assert!(r.initial_rms_px > 5.0 && r.final_rms_px < 1e-6, "{r:?}");
    }

    /// With a ±0.3 px pattern the cost cannot reach zero, but the answer stays close and the
    /// final RMS is that of the pattern (what the true chain leaves).
    #[test]
    fn noisy_corners_leave_the_noise_as_residual() {
        let x = pose([0.045, 0.0, -0.085], [0.0, 1.0, 0.0], -25.0);
        let y = pose([0.45, 0.01, 0.0], [0.0, 0.0, 1.0], 20.0);
        let v = views(&x, &y, 0.3);
        let target = ChessboardTarget::default();
        let intr = hal::Intrinsics::d415_640x480();
        let true_rms = crate::handeye::chain_reprojection_rms_px(&v, &x, &y, &target, &intr);
        let r = refine(&v, &target, &intr, &x, &y).unwrap();
        assert!(
            r.final_rms_px <= true_rms + 1e-9,
            "{} > {true_rms}",
            r.final_rms_px
        );
        let d = r.ee_T_cam.inverse() * x;
        assert!(d.translation.vector.norm() < 1e-3 && d.rotation.angle() < 1e-3);
    }

    #[test]
    fn views_without_corners_are_refused() {
        let x = pose([0.045, 0.0, -0.085], [0.0, 1.0, 0.0], -25.0);
        let y = pose([0.45, 0.01, 0.0], [0.0, 0.0, 1.0], 20.0);
        let mut v = views(&x, &y, 0.0);
        v[0].corners_px.clear();
        let intr = hal::Intrinsics::d415_640x480();
        let e = refine(&v, &ChessboardTarget::default(), &intr, &x, &y).unwrap_err();
        assert!(e.to_string().contains("every detected corner"), "{e}");
    }
}

//! From captured views to one answer and its quality report: all five methods scored by
//! consistency, the best picked, optionally refined, and the pose set's conditioning judged.

use crate::handeye::{self, Method, MethodResult, View};
use crate::quality::{self, ConditioningLimits, RotationSpread};
use crate::refine;
use crate::target::ChessboardTarget;
use crate::CalibrationError;
use nalgebra::Isometry3;
use serde::{Deserialize, Serialize};

/// Settings of the solve.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SolveConfig {
    /// Polish the best closed-form answer on the reprojection error of every corner. Off by
    /// default: it takes the arm poses as exact, and with encoder noise (σ = 1e-4 rad per joint
    /// in the sim study) it trades their translation error for mount rotation and ends 3–5×
    /// worse than the best closed-form answer; with exact arm poses it is 10× better.
    pub refine: bool,
    /// Fewest views to solve from.
    pub min_views: usize,
    pub conditioning: ConditioningLimits,
}

impl Default for SolveConfig {
    fn default() -> Self {
        Self {
            refine: false,
            min_views: 8,
            conditioning: ConditioningLimits::default(),
        }
    }
}

/// The answer and everything the quality report needs.
#[derive(Debug, Clone, PartialEq)]
pub struct Calibration {
    /// The chosen answer.
    pub ee_T_cam: Isometry3<f64>,
    pub method: Method,
    /// Scores of the chosen answer.
    pub chosen: MethodResult,
    /// Every closed-form method that succeeded, with its scores (and the refined answer last,
    /// when refinement ran).
    pub methods: Vec<MethodResult>,
    /// Methods OpenCV failed on, with its message.
    pub failed: Vec<(Method, String)>,
    pub rotation_spread: RotationSpread,
    /// Per-view PnP reprojection error: mean and worst view RMS (px).
    pub view_reprojection_mean_px: f64,
    pub view_reprojection_max_px: f64,
    pub views: usize,
    /// Everything the user should know: conditioning warnings, skipped poses, rejected views.
    pub warnings: Vec<String>,
}

/// Solve from views: run Tsai, Park, Horaud, Andreff and Daniilidis; pick the one whose implied
/// target poses agree best (smallest corner consistency residual); refine it if asked.
pub fn calibrate(
    views: &[View],
    target: &ChessboardTarget,
    intrinsics: &hal::Intrinsics,
    cfg: &SolveConfig,
) -> Result<Calibration, CalibrationError> {
    if views.len() < cfg.min_views.max(3) {
        return Err(CalibrationError::Solve(format!(
            "{} views with the board detected, need at least {}: capture more poses with the \
             whole board in view",
            views.len(),
            cfg.min_views.max(3)
        )));
    }
    let base_T_ee: Vec<Isometry3<f64>> = views.iter().map(|v| v.base_T_ee).collect();
    let rotation_spread = quality::rotation_spread(&base_T_ee, &cfg.conditioning);
    let mut warnings = rotation_spread.warnings.clone();
    let (mut methods, failed) = handeye::solve_all(views, target, intrinsics);
    for (m, e) in &failed {
        warnings.push(format!("{m} failed: {e}"));
    }
    let best = handeye::best(&methods).cloned().ok_or_else(|| {
        CalibrationError::Solve(format!(
            "every hand-eye method failed: {}",
            failed
                .iter()
                .map(|(m, e)| format!("{m}: {e}"))
                .collect::<Vec<_>>()
                .join("; ")
        ))
    })?;
    let chosen = if cfg.refine {
        let r = refine::refine(
            views,
            target,
            intrinsics,
            &best.ee_T_cam,
            &best.base_T_target,
        )?;
        let refined = handeye::score(Method::Refined, r.ee_T_cam, views, target, intrinsics);
        methods.push(refined.clone());
        refined
    } else {
        best
    };
    let n = views.len() as f64;
    Ok(Calibration {
        ee_T_cam: chosen.ee_T_cam,
        method: chosen.method,
        chosen,
        methods,
        failed,
        rotation_spread,
        view_reprojection_mean_px: views.iter().map(|v| v.reprojection_rms_px).sum::<f64>() / n,
        view_reprojection_max_px: views
            .iter()
            .map(|v| v.reprojection_rms_px)
            .fold(0.0, f64::max),
        views: views.len(),
        warnings,
    })
}

impl Calibration {
    /// A human-readable quality report.
    pub fn report(&self) -> String {
        let mut s = String::new();
        let t = self.ee_T_cam.translation.vector;
        let (r, p, y) = self.ee_T_cam.rotation.euler_angles();
        s += &format!(
            "ee_T_cam ({}): translation [{:.4}, {:.4}, {:.4}] m, rpy [{:.3}, {:.3}, {:.3}]°\n",
            self.method,
            t.x,
            t.y,
            t.z,
            r.to_degrees(),
            p.to_degrees(),
            y.to_degrees()
        );
        s += &format!(
            "{} views; per-view PnP reprojection mean {:.3} px, worst {:.3} px\n",
            self.views, self.view_reprojection_mean_px, self.view_reprojection_max_px
        );
        let sp = &self.rotation_spread;
        s += &format!(
            "rotation spread about principal axes {:.1}°, {:.1}°, {:.1}°; largest relative \
             rotation {:.1}°{}\n",
            sp.principal_deg[0],
            sp.principal_deg[1],
            sp.principal_deg[2],
            sp.largest_relative_deg,
            if sp.poorly_conditioned {
                " — POORLY CONDITIONED"
            } else {
                ""
            }
        );
        s += "method       corner rms  target pos rms/max     target rot rms/max   chain reproj\n";
        for m in &self.methods {
            let c = &m.consistency;
            s += &format!(
                "{:<12} {:>7.3} mm  {:>6.3} / {:>6.3} mm  {:>6.3} / {:>6.3}°  {:>8.3} px{}\n",
                m.method.name(),
                c.corner_rms_mm,
                c.translation_rms_mm,
                c.translation_max_mm,
                c.rotation_rms_deg,
                c.rotation_max_deg,
                m.reprojection_rms_px,
                if m.method == self.method {
                    "  <- chosen"
                } else {
                    ""
                }
            );
        }
        for w in &self.warnings {
            s += &format!("warning: {w}\n");
        }
        s
    }
}

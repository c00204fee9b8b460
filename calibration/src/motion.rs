//! Smooth point-to-point joint motion between calibration poses, commanded through the HAL.
//!
//! A quintic (minimum-jerk) profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ starts and ends at rest with zero
//! acceleration, so the commanded velocity never jumps: the Panda (and the simulator) fault on
//! velocity, acceleration or jerk beyond their limits.

use crate::CalibrationError;
use hal::arm::{ArmCommand, ControlStep, DOF};
use hal::{panda, Arm};

/// Peaks of s(τ)'s derivatives for a unit move over unit time: ṡ at τ = ½, s̈ at
/// τ = ½ ∓ √3/6, and s⃛ at the ends.
const PEAK_VELOCITY: f64 = 1.875;
const PEAK_ACCELERATION: f64 = 5.773_502_691_896_258;
const PEAK_JERK: f64 = 60.0;

/// A quintic joint-space move from `q_start` to `q_goal` over `duration_s`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct JointMove {
    pub q_start: [f64; DOF],
    pub q_goal: [f64; DOF],
    pub duration_s: f64,
}

impl JointMove {
    /// The shortest move (at least `min_duration_s`) whose peak velocity, acceleration and jerk
    /// stay within `limit_fraction` of every joint's limit (the joint-velocity stream's, the
    /// stricter of the Panda's sheet and libfranka ≥ 0.10's).
    pub fn new(
        q_start: [f64; DOF],
        q_goal: [f64; DOF],
        limit_fraction: f64,
        min_duration_s: f64,
    ) -> Self {
        let mut t = min_duration_s;
        for i in 0..DOF {
            let d = (q_goal[i] - q_start[i]).abs();
            let v = panda::DQ_MAX_RAD_S[i] * limit_fraction;
            let a = panda::DDQ_STREAM_MAX_RAD_S2[i] * limit_fraction;
            let j = panda::DDDQ_STREAM_MAX_RAD_S3[i] * limit_fraction;
            t = t
                .max(PEAK_VELOCITY * d / v)
                .max((PEAK_ACCELERATION * d / a).sqrt())
                .max((PEAK_JERK * d / j).cbrt());
        }
        Self {
            q_start,
            q_goal,
            duration_s: t,
        }
    }

    /// Joint positions at time `t_s` (clamped to the move).
    pub fn position(&self, t_s: f64) -> [f64; DOF] {
        let tau = (t_s / self.duration_s).clamp(0.0, 1.0);
        let s = tau * tau * tau * (10.0 - 15.0 * tau + 6.0 * tau * tau);
        let mut q = [0.0; DOF];
        for (i, qi) in q.iter_mut().enumerate() {
            *qi = self.q_start[i] + s * (self.q_goal[i] - self.q_start[i]);
        }
        q
    }
}

/// Follow `mv` inside the arm's control callback: each cycle commands the mean velocity over
/// the coming period, (q(t + Δt) − q(t)) / Δt, with t the arm's own time since the start (a
/// late cycle advances it by its real length, as the robot's does), so the integrated
/// positions land on the profile. Then commands rest for `settle_s` so the arm (and, on the
/// robot, its vibrations) settle. The motion ends at rest.
pub fn execute<A: Arm + ?Sized>(
    arm: &mut A,
    mv: &JointMove,
    settle_s: f64,
) -> Result<(), CalibrationError> {
    let mut t_s = 0.0;
    arm.run(&mut |_, period_s| {
        let zero = ArmCommand::JointVelocity([0.0; DOF]);
        if period_s <= 0.0 {
            return ControlStep {
                command: zero,
                finished: false,
            };
        }
        let (q0, q1) = (mv.position(t_s), mv.position(t_s + period_s));
        t_s += period_s;
        let dq: [f64; DOF] = std::array::from_fn(|i| (q1[i] - q0[i]) / period_s);
        ControlStep {
            command: ArmCommand::JointVelocity(dq),
            finished: t_s >= mv.duration_s + settle_s && dq.iter().all(|v| *v == 0.0),
        }
    })
    .map_err(|e| {
        CalibrationError::Capture(format!(
            "the arm stopped itself: {e}; clear the cause, recover the arm and rerun"
        ))
    })?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The profile's peaks, sampled finely, equal the closed-form constants.
    #[test]
    fn quintic_peaks_match_the_closed_form() {
        let mv = JointMove {
            q_start: [0.0; DOF],
            q_goal: [1.0; DOF],
            duration_s: 1.0,
        };
        let h = 1e-4;
        let (mut v_max, mut a_max) = (0.0f64, 0.0f64);
        let mut t = h;
        while t < 1.0 - h {
            let (qm, q0, qp) = (
                mv.position(t - h)[0],
                mv.position(t)[0],
                mv.position(t + h)[0],
            );
            v_max = v_max.max((qp - qm) / (2.0 * h));
            a_max = a_max.max(((qp - 2.0 * q0 + qm) / (h * h)).abs());
            t += h;
        }
        assert!((v_max - PEAK_VELOCITY).abs() < 1e-6, "{v_max}");
        assert!((a_max - PEAK_ACCELERATION).abs() < 1e-3, "{a_max}");
        // Jerk at the start: s ≈ 10τ³, so s(τ)/τ³ → 10 = s⃛(0)/6.
        let tiny = 1e-3;
        assert!((mv.position(tiny)[0] / tiny.powi(3) * 6.0 - PEAK_JERK).abs() < 0.1);
        assert_eq!(mv.position(0.0), [0.0; DOF]);
        assert_eq!(mv.position(1.0), [1.0; DOF]);
    }

    #[test]
    fn duration_respects_the_tightest_joint_limit() {
        let mut goal = [0.0; DOF];
        goal[1] = 1.0; // joint 2: 2.175 rad/s, 7.5 rad/s², 3750 rad/s³
        let mv = JointMove::new([0.0; DOF], goal, 0.5, 0.1);
        let v = PEAK_VELOCITY / mv.duration_s;
        let a = PEAK_ACCELERATION / (mv.duration_s * mv.duration_s);
        assert!(v <= 0.5 * panda::DQ_MAX_RAD_S[1] + 1e-12);
        assert!(a <= 0.5 * panda::DDQ_STREAM_MAX_RAD_S2[1] + 1e-12);
        // One of the two is tight.
        let tight_v = (v - 0.5 * panda::DQ_MAX_RAD_S[1]).abs() < 1e-9;
        let tight_a = (a - 0.5 * panda::DDQ_STREAM_MAX_RAD_S2[1]).abs() < 1e-9;
        assert!(tight_v || tight_a);
        assert_eq!(
            JointMove::new([0.0; DOF], [0.0; DOF], 0.5, 0.7).duration_s,
            0.7
        );
    }
}

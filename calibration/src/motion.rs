//! Smooth point-to-point joint motion between calibration poses, commanded through the HAL.
//!
//! A quintic (minimum-jerk) profile s(τ) = 10τ³ − 15τ⁴ + 6τ⁵ starts and ends at rest with zero
//! acceleration, so the commanded velocity never jumps: the Panda (and the simulator) fault on
//! velocity, acceleration or jerk beyond their limits.

use crate::CalibrationError;
use hal::arm::{ArmCommand, ControlStep, DOF, FCI_CYCLE_S};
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

/// Position feedback that keeps a move on its profile when the arm does not follow the commanded
/// velocities exactly (a servo's tracking error, a late or lost 1 kHz cycle the robot filled by
/// extrapolation, a simulator running behind real time): it follows
/// `CORRECTION_GAIN_PER_S · (q_plan − q_measured)`, capped at `CORRECTION_MAX_RAD_S`, through
/// an acceleration- and jerk-limited first-order approach, so what it adds to the profile
/// never exceeds `CORRECTION_MAX_RAD_S`, `CORRECTION_MAX_RAD_S2` or `CORRECTION_MAX_RAD_S3`.
const CORRECTION_GAIN_PER_S: f64 = 5.0;
const CORRECTION_MAX_RAD_S: f64 = 0.2;
const CORRECTION_MAX_RAD_S2: f64 = 2.5;
const CORRECTION_MAX_RAD_S3: f64 = 250.0;
const CORRECTION_TIME_CONSTANT_S: f64 = 0.04;
/// After the profile, the correction runs until every joint is this close to the goal (rad)...
const ARRIVED_RAD: f64 = 5e-4;
/// ...or for at most this long (s); the pose a view is captured at is the measured one, so an
/// arm that stops a little short costs nothing but the planned spread.
const MAX_CONVERGE_S: f64 = 2.0;
/// A faded correction whose velocity (rad/s) and acceleration (rad/s²) are both below this is
/// commanded as exact rest.
const REST_RAD_S: f64 = 1e-6;

/// The correction's velocity and acceleration, per joint.
#[derive(Debug, Default)]
struct Correction {
    velocity: [f64; DOF],
    acceleration: [f64; DOF],
}

impl Correction {
    /// Advance by `period_s` towards `target` (rad/s, capped at `CORRECTION_MAX_RAD_S`) and
    /// return the correction to add. The acceleration moves by at most one robot cycle's worth
    /// of jerk per command, whatever the period: over a late cycle the robot extrapolated at the
    /// last acceleration, as this does.
    fn step(&mut self, target: &[f64; DOF], period_s: f64) -> [f64; DOF] {
        let max_change = CORRECTION_MAX_RAD_S3 * FCI_CYCLE_S;
        let joints = self.velocity.iter_mut().zip(self.acceleration.iter_mut());
        for ((v, a), t) in joints.zip(target) {
            // The velocity still gained while the acceleration is brought to zero at full jerk.
            let coasting = *a * a.abs() / (2.0 * CORRECTION_MAX_RAD_S3);
            let goal = t.clamp(-CORRECTION_MAX_RAD_S, CORRECTION_MAX_RAD_S);
            let wanted = ((goal - *v - coasting) / CORRECTION_TIME_CONSTANT_S)
                .clamp(-CORRECTION_MAX_RAD_S2, CORRECTION_MAX_RAD_S2);
            *a += (wanted - *a).clamp(-max_change, max_change);
            *v = (*v + *a * period_s).clamp(-CORRECTION_MAX_RAD_S, CORRECTION_MAX_RAD_S);
        }
        self.velocity
    }

    fn is_at_rest(&self) -> bool {
        self.velocity
            .iter()
            .chain(self.acceleration.iter())
            .all(|v| v.abs() < REST_RAD_S)
    }
}

/// Where a move is: on its profile, correcting onto the goal, fading the correction out, at rest.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Phase {
    Profile,
    Converge,
    Fade,
    Rest { since_s: f64 },
}

/// Follow `mv` inside the arm's control callback: each cycle commands the profile's mean
/// velocity over the coming robot cycle, (q(t + 1 ms) − q(t)) / 1 ms, with t the arm's own time
/// since the start (a late cycle advances it by its real length, as the robot's does, while the
/// robot extrapolates the command; the next command is still one cycle from that), plus the
/// smoothed position correction above, so the arm lands on the goal even where it does not
/// follow velocities exactly. After the profile the correction brings the arm onto the goal
/// (within 0.5 mrad, at most 2 s more), fades out, and then the arm is commanded to rest for
/// `settle_s` so it (and, on the robot, its vibrations) settle. The motion ends at rest.
pub fn execute<A: Arm + ?Sized>(
    arm: &mut A,
    mv: &JointMove,
    settle_s: f64,
) -> Result<(), CalibrationError> {
    let mut t_s = 0.0;
    let mut phase = Phase::Profile;
    let mut correction = Correction::default();
    arm.run(&mut |state, period_s| {
        let zero = ArmCommand::JointVelocity([0.0; DOF]);
        if period_s <= 0.0 {
            return ControlStep {
                command: zero,
                finished: false,
            };
        }
        t_s += period_s;
        let q_plan = mv.position(t_s);
        let q_next = mv.position(t_s + FCI_CYCLE_S);
        let error: [f64; DOF] = std::array::from_fn(|i| q_plan[i] - state.q_rad[i]);
        phase = match phase {
            Phase::Profile if t_s >= mv.duration_s => Phase::Converge,
            Phase::Converge
                if error.iter().all(|e| e.abs() < ARRIVED_RAD)
                    || t_s >= mv.duration_s + MAX_CONVERGE_S =>
            {
                Phase::Fade
            }
            Phase::Fade if correction.is_at_rest() => Phase::Rest { since_s: t_s },
            p => p,
        };
        let target: [f64; DOF] = match phase {
            Phase::Profile | Phase::Converge => error.map(|e| CORRECTION_GAIN_PER_S * e),
            Phase::Fade | Phase::Rest { .. } => [0.0; DOF],
        };
        let added = correction.step(&target, period_s);
        match phase {
            Phase::Rest { since_s } => ControlStep {
                command: zero,
                finished: t_s - since_s >= settle_s,
            },
            _ => ControlStep {
                command: ArmCommand::JointVelocity(std::array::from_fn(|i| {
                    (q_next[i] - q_plan[i]) / FCI_CYCLE_S + added[i]
                })),
                finished: false,
            },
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

    /// A full-scale step in the correction's target, and back to zero: the correction gets
    /// there without overshoot, inside its acceleration and jerk bounds, and comes to rest.
    #[test]
    fn the_correction_approaches_a_step_within_its_bounds_and_comes_to_rest() {
        let mut c = Correction::default();
        let mut target = [0.0; DOF];
        target[0] = 10.0; // capped to CORRECTION_MAX_RAD_S
        target[1] = -0.05;
        let mut v = vec![[0.0; DOF]];
        for k in 0..2000 {
            if k == 1000 {
                target = [0.0; DOF];
            }
            v.push(c.step(&target, FCI_CYCLE_S));
        }
        let (mut peak, mut a_max, mut j_max) = (0.0f64, 0.0f64, 0.0f64);
        for w in v.windows(3) {
            for ((v0, v1), v2) in w[0].iter().zip(&w[1]).zip(&w[2]) {
                let (a0, a1) = ((v1 - v0) / FCI_CYCLE_S, (v2 - v1) / FCI_CYCLE_S);
                a_max = a_max.max(a1.abs());
                j_max = j_max.max(((a1 - a0) / FCI_CYCLE_S).abs());
            }
            peak = peak.max(w[2][0]);
        }
        assert!(a_max <= CORRECTION_MAX_RAD_S2 + 1e-9, "{a_max}");
        assert!(j_max <= CORRECTION_MAX_RAD_S3 + 1e-6, "{j_max}");
        assert!(peak <= CORRECTION_MAX_RAD_S + 1e-12);
        assert!(
            (v[1000][0] - CORRECTION_MAX_RAD_S).abs() < 1e-4,
            "{}",
            v[1000][0]
        );
        assert!((v[1000][1] + 0.05).abs() < 1e-4 && v.iter().all(|x| x[1] >= -0.05 - 1e-4));
        assert!(c.is_at_rest(), "{:?}", c);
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

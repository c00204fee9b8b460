//! The 1 kHz half of the runner: what the arm's control callback runs every cycle. It takes
//! the newest target from the mailbox, shapes it ([`CommandShaper`]: watchdog, workspace box,
//! floor, continuity filter, rate limits), records the measured state in the [`StateRing`] for
//! the camera side, keeps the peaks of what it commanded, and ends the motion once the camera
//! side is done and the arm is at rest. Fixed-size state only: a cycle never allocates, locks
//! or blocks (tests/command_path_alloc.rs).

use crate::command::mailbox::Receiver;
use crate::command::shaper::applied_motion;
use crate::command::{CommandShaper, StateRing, StateSample};
use hal::arm::{ArmCommand, ArmState, ControlStep, DOF, FCI_CYCLE_S};
use hal::panda;
use nalgebra::Vector3;
use serde::Serialize;
use std::sync::atomic::{AtomicBool, Ordering};

/// The motion ends once the commands are at rest *and* the measured joint speeds are below
/// this (rad/s), so the robot is never handed back while it still coasts on its servo lag...
const MEASURED_REST_RAD_S: f64 = 0.005;
/// ...or this many cycles after the commands came to rest, whichever is first.
const MAX_SETTLE_CYCLES: u32 = 1000;

/// Flags the camera side raises for the command side. Atomics, so the two may run on
/// different threads.
#[derive(Debug, Default)]
pub struct Signals {
    /// Brake to rest and ignore targets from now on (the controller stopped the arm).
    pub brake: AtomicBool,
    /// The controller has an outcome: end the motion once at rest.
    pub done: AtomicBool,
    /// The controller is servoing on image features (IBVS): braking now is reported apart.
    pub servoing: AtomicBool,
}

/// Peaks of each joint's commanded motion, as fractions of the limits the stream is shaped
/// inside ([`panda::DQ_MAX_RAD_S`] and the shaper's [`JointStreamLimits`]); below 1 is the
/// margin.
///
/// [`JointStreamLimits`]: crate::command::JointStreamLimits
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct JointPeaks {
    pub velocity: [f64; DOF],
    pub acceleration: [f64; DOF],
    pub jerk: [f64; DOF],
}

/// What the command side measured over a run.
#[derive(Debug, Clone, Copy, Default, PartialEq, Serialize)]
pub struct CommandStats {
    /// Control cycles run.
    pub cycles: u64,
    /// Cycles in which the watchdog found no fresh target (braking or at rest for lack of one),
    /// and those of them while servoing.
    pub watchdog_cycles: u64,
    pub watchdog_cycles_servoing: u64,
    /// Peaks of the commanded end-effector motion.
    pub max_ee_speed_m_s: f64,
    pub max_ee_accel_m_s2: f64,
    pub max_ee_jerk_m_s3: f64,
    /// Commands beyond the Panda's Cartesian velocity/acceleration/jerk limits, or not finite.
    pub limit_violations: u64,
    pub joints: JointPeaks,
    /// Time from the first cycle that braked for good (brake or done) to rest (s).
    pub time_to_rest_s: Option<f64>,
}

/// Finite differences of the commanded twist, for the Cartesian peaks.
#[derive(Default)]
struct TwistHistory {
    v: Vector3<f64>,
    a: Vector3<f64>,
    w: Vector3<f64>,
    wa: Vector3<f64>,
}

/// The command side's state for one motion.
pub struct CommandCycle<'a> {
    shaper: CommandShaper,
    inbox: Receiver<'a>,
    states: &'a StateRing,
    signals: &'a Signals,
    stats: CommandStats,
    twist: TwistHistory,
    last_dq: [f64; DOF],
    last_ddq: [f64; DOF],
    stopping_since_s: Option<f64>,
    settle_cycles: u32,
}

impl<'a> CommandCycle<'a> {
    pub fn new(
        shaper: CommandShaper,
        inbox: Receiver<'a>,
        states: &'a StateRing,
        signals: &'a Signals,
    ) -> Self {
        Self {
            shaper,
            inbox,
            states,
            signals,
            stats: CommandStats::default(),
            twist: TwistHistory::default(),
            last_dq: [0.0; DOF],
            last_ddq: [0.0; DOF],
            stopping_since_s: None,
            settle_cycles: 0,
        }
    }

    /// Record a state without commanding (a dry run, or the arm observed at rest).
    pub fn sample(&self, state: &ArmState, now_s: f64) {
        self.states.push(&StateSample {
            t_s: now_s,
            q_rad: state.q_rad,
            dq_rad_s: state.dq_rad_s,
        });
    }

    /// One control cycle at `now_s` on the run's clock, `period_s` after the previous one (0
    /// on the first, which commands rest as the robot expects).
    pub fn step(&mut self, state: &ArmState, period_s: f64, now_s: f64) -> ControlStep {
        self.sample(state, now_s);
        self.stats.cycles += 1;
        if period_s <= 0.0 {
            return ControlStep {
                command: ArmCommand::JointVelocity(self.last_dq),
                finished: false,
            };
        }
        let done = self.signals.done.load(Ordering::Relaxed);
        if self.stopping_since_s.is_none() && (done || self.signals.brake.load(Ordering::Relaxed)) {
            self.shaper.request_stop();
            self.stopping_since_s = Some(now_s);
        }
        // One cycle per command, from the echo ([`hal::CommandEcho`]): see [`FCI_CYCLE_S`].
        let (command, status) = self.shaper.tick(now_s, FCI_CYCLE_S, state, &mut self.inbox);
        if status.watchdog_tripped {
            self.stats.watchdog_cycles += 1;
            if self.signals.servoing.load(Ordering::Relaxed) {
                self.stats.watchdog_cycles_servoing += 1;
            }
        }
        self.cartesian_peaks(
            status.base_twist.linear_m_s,
            status.base_twist.angular_rad_s,
        );
        let at_rest = self.shaper.at_rest();
        if let (Some(since), None, true) =
            (self.stopping_since_s, self.stats.time_to_rest_s, at_rest)
        {
            self.stats.time_to_rest_s = Some(now_s - since);
        }
        let commands_at_rest = done && at_rest;
        if commands_at_rest {
            self.settle_cycles += 1;
        }
        let measured_rest = state.dq_rad_s.iter().all(|v| v.abs() < MEASURED_REST_RAD_S);
        let finished =
            commands_at_rest && (measured_rest || self.settle_cycles >= MAX_SETTLE_CYCLES);
        // The filters settle to within 1e-6 of rest; the motion ends on an exact zero.
        let command = match command {
            ArmCommand::JointVelocity(_) if finished => ArmCommand::JointVelocity([0.0; DOF]),
            other => other,
        };
        if let ArmCommand::JointVelocity(dq) = command {
            self.joint_peaks(state, &dq);
        }
        ControlStep { command, finished }
    }

    /// What was measured, once the motion has ended.
    pub fn stats(&self) -> CommandStats {
        self.stats
    }

    fn cartesian_peaks(&mut self, v: Vector3<f64>, w: Vector3<f64>) {
        let dt = FCI_CYCLE_S;
        let h = &mut self.twist;
        let (a, wa) = ((v - h.v) / dt, (w - h.w) / dt);
        let (j, wj) = ((a - h.a) / dt, (wa - h.wa) / dt);
        let s = &mut self.stats;
        s.max_ee_speed_m_s = s.max_ee_speed_m_s.max(v.norm());
        s.max_ee_accel_m_s2 = s.max_ee_accel_m_s2.max(a.norm());
        s.max_ee_jerk_m_s3 = s.max_ee_jerk_m_s3.max(j.norm());
        let finite = v.iter().chain(w.iter()).all(|x| x.is_finite());
        let over = !finite
            || v.norm() > panda::EE_LINEAR_VEL_MAX_M_S
            || a.norm() > panda::EE_LINEAR_ACC_MAX_M_S2
            || j.norm() > panda::EE_LINEAR_JERK_MAX_M_S3
            || w.norm() > panda::EE_ANGULAR_VEL_MAX_RAD_S
            || wa.norm() > panda::EE_ANGULAR_ACC_MAX_RAD_S2
            || wj.norm() > panda::EE_ANGULAR_JERK_MAX_RAD_S3;
        if over {
            s.limit_violations += 1;
        }
        *h = TwistHistory { v, a, w, wa };
    }

    /// Differences against what the robot applied last cycle ([`applied_motion`]: its
    /// substitute for a lost command, else our last command), as the robot judges the stream.
    fn joint_peaks(&mut self, state: &ArmState, dq: &[f64; DOF]) {
        let (prev, prev_acc) =
            applied_motion(state.commanded.as_ref(), &self.last_dq, &self.last_ddq);
        let table = self.shaper.config().joint_stream_limits;
        let (acc_max, jerk_max) = (table.acceleration_rad_s2(), table.jerk_rad_s3());
        let p = &mut self.stats.joints;
        for i in 0..DOF {
            let acc = (dq[i] - prev[i]) / FCI_CYCLE_S;
            let jerk = (acc - prev_acc[i]) / FCI_CYCLE_S;
            p.velocity[i] = p.velocity[i].max(dq[i].abs() / panda::DQ_MAX_RAD_S[i]);
            p.acceleration[i] = p.acceleration[i].max(acc.abs() / acc_max[i]);
            p.jerk[i] = p.jerk[i].max(jerk.abs() / jerk_max[i]);
            self.last_ddq[i] = acc;
        }
        self.last_dq = *dq;
    }
}

//! The command path on the real Panda (feature `panda`): the 1 kHz FCI callback takes the newest
//! target from the mailbox (lock-free SPSC), runs [`CommandShaper::tick`] and returns its joint
//! velocities, and records the measured state in a [`StateRing`] for the camera side. Nothing
//! inside the callback allocates, locks or blocks.

use super::mailbox::Receiver;
use super::shaper::CommandShaper;
use super::state_ring::{StateRing, StateSample};
use hal::arm::{ArmCommand, DOF};
use hal::panda;
use hal::panda_backend::PandaArm;
use hal::HalError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// The robot differentiates successive commands at this fixed cycle, whatever the callback's
/// period says: after a late cycle (period 2 ms) the next command still counts as 1 ms after the
/// last one, so shaping over the real period would look like twice the acceleration to the
/// robot's discontinuity checks. The shaper therefore always steps one FCI cycle per command,
/// from the velocity the robot reports it applied ([`hal::CommandEcho`]): after a lost packet
/// that is the robot's extrapolation, not the last command sent.
const FCI_CYCLE_S: f64 = 0.001;

/// The motion ends once the commands are at rest *and* the measured joint speeds are below
/// this (rad/s), so the robot is never handed back while it still coasts on its servo lag...
const MEASURED_REST_RAD_S: f64 = 0.005;
/// ...or this many cycles after the commands came to rest, whichever is first.
const MAX_SETTLE_CYCLES: u32 = 1000;

/// What one shaped motion did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Control cycles run.
    pub cycles: u64,
    /// Cycles in which the watchdog found no fresh target (the arm was braking or resting).
    pub watchdog_cycles: u64,
    /// Largest commanded joint acceleration (change of the commanded velocity per FCI cycle)
    /// as a fraction of that joint's Panda limit ([`hal::panda::DDQ_STREAM_MAX_RAD_S2`]).
    pub max_acc_fraction: f64,
    /// The shaped TCP twist's linear part integrated over the robot's cycle periods (m, base
    /// frame): where the commands should have taken the TCP.
    pub commanded_displacement_m: [f64; 3],
    /// Joint velocities commanded last (rad/s); zero after a clean stop.
    pub last_dq_rad_s: [f64; DOF],
}

/// Drive `arm` from `inbox` until `stop` is raised, the shaper has braked to rest and the arm
/// has settled; every cycle's measured state goes into `states`, stamped on the same clock.
///
/// Targets' `issued_s`, the watchdog and the state stamps are measured from `epoch`, which the
/// publishing side must share. The shaper must be in joint-velocity mode (see
/// [`hal::panda_backend`] for why)
/// and at rest. A reflex or communication error ends the motion and is returned in words; the
/// shaper is then reset to rest by the caller creating a new one.
pub fn run_shaped_motion(
    arm: &mut PandaArm,
    shaper: &mut CommandShaper,
    inbox: &mut Receiver<'_>,
    epoch: Instant,
    stop: &AtomicBool,
    states: &StateRing,
) -> Result<LoopReport, HalError> {
    if !shaper.config().joint_velocity_mode {
        return Err(HalError::InvalidRequest {
            device: "Panda arm",
            detail: "the Panda backend commands joint velocities; set shaper \
                     joint_velocity_mode = true"
                .to_string(),
        });
    }
    if !shaper.at_rest() {
        return Err(HalError::InvalidRequest {
            device: "Panda arm",
            detail: "the command shaper is not at rest (left over from an aborted motion); \
                     create a new one before starting"
                .to_string(),
        });
    }
    let mut report = LoopReport {
        cycles: 0,
        watchdog_cycles: 0,
        max_acc_fraction: 0.0,
        commanded_displacement_m: [0.0; 3],
        last_dq_rad_s: [0.0; DOF],
    };
    let mut stopping = false;
    let mut settle_cycles = 0u32;
    let summary = arm.run_joint_velocity(|state, period_s| {
        let now_s = epoch.elapsed().as_secs_f64();
        states.push(&StateSample {
            t_s: now_s,
            q_rad: state.q_rad,
            dq_rad_s: state.dq_rad_s,
        });
        if period_s <= 0.0 {
            // First cycle: the robot is at rest and expects zero velocity.
            return (report.last_dq_rad_s, false);
        }
        if !stopping && stop.load(Ordering::Relaxed) {
            shaper.request_stop();
            stopping = true;
        }
        let (command, status) = shaper.tick(now_s, FCI_CYCLE_S, state, inbox);
        for (d, v) in report
            .commanded_displacement_m
            .iter_mut()
            .zip(status.base_twist.linear_m_s.iter())
        {
            *d += v * period_s;
        }
        if status.watchdog_tripped {
            report.watchdog_cycles += 1;
        }
        let commands_at_rest = stopping && shaper.at_rest();
        if commands_at_rest {
            settle_cycles += 1;
        }
        let measured_rest = state.dq_rad_s.iter().all(|v| v.abs() < MEASURED_REST_RAD_S);
        let settled = commands_at_rest && (measured_rest || settle_cycles >= MAX_SETTLE_CYCLES);
        let (dq, finished) = match command {
            ArmCommand::JointVelocity(dq) => (dq, settled),
            // Excluded by the mode check above; brake by ending at zero if it ever happened.
            ArmCommand::EeTwist(_) => ([0.0; DOF], true),
        };
        for ((new, old), limit) in dq
            .iter()
            .zip(report.last_dq_rad_s.iter())
            .zip(panda::DDQ_STREAM_MAX_RAD_S2.iter())
        {
            let acc = (new - old).abs() / FCI_CYCLE_S;
            report.max_acc_fraction = report.max_acc_fraction.max(acc / limit);
        }
        report.last_dq_rad_s = if finished { [0.0; DOF] } else { dq };
        (report.last_dq_rad_s, finished)
    })?;
    report.cycles = summary.cycles;
    Ok(report)
}

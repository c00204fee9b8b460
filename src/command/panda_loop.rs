//! The command path on the real Panda (feature `panda`): the 1 kHz FCI callback takes the newest
//! target from the mailbox (lock-free SPSC), runs [`CommandShaper::tick`] and returns its joint
//! velocities. Nothing inside the callback allocates, locks or blocks.

use super::mailbox::Receiver;
use super::shaper::CommandShaper;
use hal::arm::{ArmCommand, DOF};
use hal::panda;
use hal::panda_backend::PandaArm;
use hal::HalError;
use std::sync::atomic::{AtomicBool, Ordering};
use std::time::Instant;

/// What one shaped motion did.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct LoopReport {
    /// Control cycles run.
    pub cycles: u64,
    /// Cycles in which the watchdog found no fresh target (the arm was braking or resting).
    pub watchdog_cycles: u64,
    /// Largest commanded joint acceleration (change of the commanded velocity over the cycle's
    /// duration) as a fraction of that joint's Panda limit ([`hal::panda::DDQ_MAX_RAD_S2`]).
    pub max_acc_fraction: f64,
    /// Joint velocities commanded last (rad/s); zero after a clean stop.
    pub last_dq_rad_s: [f64; DOF],
}

/// Drive `arm` from `inbox` until `stop` is raised and the shaper has braked to rest.
///
/// Targets' `issued_s` and the watchdog are measured from `epoch`, which the publishing side
/// must share. The shaper must be in joint-velocity mode (see [`hal::panda_backend`] for why)
/// and at rest. A reflex or communication error ends the motion and is returned in words; the
/// shaper is then reset to rest by the caller creating a new one.
pub fn run_shaped_motion(
    arm: &mut PandaArm,
    shaper: &mut CommandShaper,
    inbox: &mut Receiver<'_>,
    epoch: Instant,
    stop: &AtomicBool,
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
        last_dq_rad_s: [0.0; DOF],
    };
    let mut stopping = false;
    let summary = arm.run_joint_velocity(|state, dt_s| {
        if dt_s <= 0.0 {
            // First cycle: the robot is at rest and expects zero velocity.
            return (report.last_dq_rad_s, false);
        }
        if !stopping && stop.load(Ordering::Relaxed) {
            shaper.request_stop();
            stopping = true;
        }
        let now_s = epoch.elapsed().as_secs_f64();
        let (command, status) = shaper.tick(now_s, dt_s, state, inbox);
        if status.watchdog_tripped {
            report.watchdog_cycles += 1;
        }
        let (dq, finished) = match command {
            ArmCommand::JointVelocity(dq) => (dq, stopping && shaper.at_rest()),
            // Excluded by the mode check above; brake by ending at zero if it ever happened.
            ArmCommand::EeTwist(_) => ([0.0; DOF], true),
        };
        for ((new, old), limit) in dq
            .iter()
            .zip(report.last_dq_rad_s.iter())
            .zip(panda::DDQ_MAX_RAD_S2.iter())
        {
            let acc = (new - old).abs() / dt_s;
            report.max_acc_fraction = report.max_acc_fraction.max(acc / limit);
        }
        report.last_dq_rad_s = if finished { [0.0; DOF] } else { dq };
        (report.last_dq_rad_s, finished)
    })?;
    report.cycles = summary.cycles;
    Ok(report)
}

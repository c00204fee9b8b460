//! The arm as the controller sees it: joint state, end-effector pose, one command per tick.

use crate::Twist;
use nalgebra::Isometry3;

/// Number of Panda joints.
pub const DOF: usize = 7;

/// The robot's control cycle (s). It differentiates successive commands at this fixed period,
/// whatever the callback's period says: a late cycle is extrapolated by the robot, so the next
/// command is still one cycle from the last it applied.
pub const FCI_CYCLE_S: f64 = 0.001;

/// A snapshot of the arm, as the robot reports it each control cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ArmState {
    pub time_s: f64,
    pub q_rad: [f64; DOF],
    pub dq_rad_s: [f64; DOF],
    /// Pose of the end-effector (the TCP between the fingertips) in the robot base frame.
    pub base_T_ee: Isometry3<f64>,
    /// Set once the arm has stopped itself; cleared only by an explicit recovery.
    pub fault: Option<ArmFault>,
    /// What the robot's joint motion generator last applied, if the backend reports it.
    pub commanded: Option<CommandEcho>,
}

/// The robot's echo of the joint-velocity command it applied last cycle (libfranka's `dq_d`,
/// `ddq_d`). After a lost packet this is the robot's own extrapolation, not what the client
/// sent, and the robot differences the next command against it: a command path that steps on
/// from its own last output instead sees `a/dt` of jerk (the
/// `joint_motion_generator_acceleration_discontinuity` reflex).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CommandEcho {
    pub dq_rad_s: [f64; DOF],
    pub ddq_rad_s2: [f64; DOF],
}

/// What one command tick asks of the arm. `Copy` and fixed-size so the 1 kHz path never allocates.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum ArmCommand {
    /// Twist of the end-effector, expressed in the base frame.
    EeTwist(Twist),
    /// Joint velocities.
    JointVelocity([f64; DOF]),
}

/// Why the arm stopped itself. Mirrors the Panda's reflex classes.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmFault {
    /// A commanded motion broke a position/velocity/acceleration/jerk limit.
    MotionLimit,
    /// A collision or torque reflex.
    Reflex,
    /// Commands stopped arriving in time.
    CommunicationLost,
    /// The user pressed the external stop.
    UserStop,
}

impl std::fmt::Display for ArmFault {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let s = match self {
            ArmFault::MotionLimit => "a commanded motion broke a joint or Cartesian limit",
            ArmFault::Reflex => "collision/torque reflex triggered",
            ArmFault::CommunicationLost => "command packets were lost",
            ArmFault::UserStop => "external stop pressed",
        };
        f.write_str(s)
    }
}

/// What the command path returns each control cycle.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ControlStep {
    pub command: ArmCommand,
    /// End the motion after this command. Only at rest: a backend may refuse to finish moving.
    pub finished: bool,
}

/// How a finished motion went.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RunEnd {
    /// Control cycles the callback was called for.
    pub cycles: u64,
}

/// Whose clock a backend runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ArmClock {
    /// Time passes only inside [`Arm::run`] / [`Arm::observe`], one period per callback (a
    /// simulator): anything else that must see time pass runs inside the callback.
    Lockstep,
    /// Wall-clock time on the robot: the callback runs on a realtime thread while the rest of
    /// the program goes on beside it.
    RealTime,
}

/// The arm, in libfranka's shape: the robot drives the loop and calls the command path once
/// per control period (1 ms on the Panda).
///
/// `cycle(state, period_s)` gets the state measured this cycle and the time since the
/// previous call (0 on the first call of a motion, when the command must be zero), and
/// returns the command. It runs on the backend's control thread: it must not block or
/// allocate. A reflex, limit violation or lost connection ends the motion with
/// [`HalError::ArmStopped`] (the robot has stopped itself); nothing moves again until
/// [`Arm::recover`].
///
/// [`HalError::ArmStopped`]: crate::HalError::ArmStopped
pub trait Arm {
    /// A fresh state, with no motion running.
    fn state(&mut self) -> Result<ArmState, crate::HalError>;
    /// Run one motion until `cycle` says it is finished (or the arm stops itself).
    fn run(
        &mut self,
        cycle: &mut dyn FnMut(&ArmState, f64) -> ControlStep,
    ) -> Result<RunEnd, crate::HalError>;
    /// Watch the arm without moving it: `sample` gets every new state until it returns false.
    /// On the robot these are reads at the state rate; in lockstep, time passes at rest.
    fn observe(&mut self, sample: &mut dyn FnMut(&ArmState) -> bool)
        -> Result<(), crate::HalError>;
    /// Clear a fault so motion may resume. Callers do this only once the cause is understood.
    fn recover(&mut self) -> Result<(), crate::HalError>;
    /// Whose clock [`Arm::run`] keeps.
    fn clock(&self) -> ArmClock;
}

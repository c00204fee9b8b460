//! The arm as the controller sees it: joint state, end-effector pose, one command per tick.

use crate::{HalError, Twist};
use nalgebra::Isometry3;

/// Number of Panda joints.
pub const DOF: usize = 7;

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

pub trait Arm {
    /// The most recent state. Never blocks.
    fn state(&self) -> ArmState;
    /// Command for the current tick. Must be called every tick while moving; a backend that does
    /// not receive one treats it as a communication loss.
    fn command(&mut self, command: &ArmCommand) -> Result<(), HalError>;
    /// Clear a fault so motion may resume. Callers do this only once the cause is understood.
    fn recover(&mut self) -> Result<(), HalError>;
}

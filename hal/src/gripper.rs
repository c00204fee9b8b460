//! A parallel-jaw gripper (Franka Hand: 0–80 mm). Commands start a motion and return at once;
//! progress is read back through `state`, so the same code runs in lockstep and in real time.

use crate::HalError;

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GripperState {
    pub width_m: f64,
    pub max_width_m: f64,
    /// Fingers still travelling.
    pub is_moving: bool,
    /// The last grasp stopped on an object within its width tolerance and holds it.
    pub is_grasped: bool,
}

pub trait Gripper {
    /// Start moving the fingers to `width_m` (no object expected).
    fn move_to(&mut self, width_m: f64, speed_m_s: f64) -> Result<(), HalError>;
    /// Start closing to `width_m`, squeezing with `force_n`; the grasp counts as held when the
    /// fingers stop within `epsilon_m` of that width (inner and outer tolerance alike).
    fn grasp(
        &mut self,
        width_m: f64,
        speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    ) -> Result<(), HalError>;
    fn state(&self) -> GripperState;
}

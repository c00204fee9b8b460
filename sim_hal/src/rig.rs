//! The simulated world as three devices, the way the robot has them: an arm ([`SimArm`]), a
//! hand ([`SimHand`]) and a wrist camera ([`SimCamera`]), each implementing its `hal` trait over
//! one shared [`SimWorld`].
//!
//! The arm keeps the clock ([`ArmClock::Lockstep`]): the world advances one 1 ms tick per call
//! of the command callback in [`Arm::run`] (or of the sampler in [`Arm::observe`]), so
//! whatever else must see time pass (the camera side of the runner) runs inside that callback.
//! Frames are captured and delivered by those ticks; the camera only hands them out.

use crate::SimWorld;
use hal::{
    Arm, ArmClock, ArmState, ControlStep, Gripper, GripperState, HalError, Intrinsics, RgbdCamera,
    RgbdFrame, RunEnd,
};
use std::sync::{Mutex, MutexGuard};

/// One world shared by its three device handles. Borrow the world for the length of a run;
/// read its ground truth once the handles are dropped.
pub struct SimRig<'w> {
    world: Mutex<&'w mut SimWorld>,
}

impl<'w> SimRig<'w> {
    pub fn new(world: &'w mut SimWorld) -> Self {
        Self {
            world: Mutex::new(world),
        }
    }

    pub fn arm(&self) -> SimArm<'_, 'w> {
        SimArm(self)
    }

    pub fn hand(&self) -> SimHand<'_, 'w> {
        SimHand(self)
    }

    pub fn camera(&self) -> SimCamera<'_, 'w> {
        SimCamera(self)
    }

    /// The world, for whatever no device would tell (truth, rendering for tests). A panic in
    /// another holder cannot leave the world half-stepped (ticks are not unwound through), so
    /// a poisoned lock is taken over.
    pub fn world(&self) -> MutexGuard<'_, &'w mut SimWorld> {
        self.world.lock().unwrap_or_else(|e| e.into_inner())
    }
}

/// The simulated Panda.
pub struct SimArm<'r, 'w>(&'r SimRig<'w>);
/// The simulated Franka Hand.
pub struct SimHand<'r, 'w>(&'r SimRig<'w>);
/// The simulated wrist D415.
pub struct SimCamera<'r, 'w>(&'r SimRig<'w>);

impl SimArm<'_, '_> {
    /// Advance one tick and read the state; a fault ends the motion as on the robot.
    fn tick(&mut self, cycles: u64) -> Result<ArmState, HalError> {
        let state = {
            let mut w = self.0.world();
            w.tick();
            w.arm_state()
        };
        match state.fault {
            Some(fault) => Err(HalError::ArmStopped {
                fault,
                detail: format!("the simulated arm stopped itself after {cycles} cycles"),
            }),
            None => Ok(state),
        }
    }
}

impl Arm for SimArm<'_, '_> {
    fn state(&mut self) -> Result<ArmState, HalError> {
        Ok(self.0.world().arm_state())
    }

    /// Ticks the world, then calls `cycle` with the state of the new tick and the tick's
    /// period (never 0: the first call comes one tick after the run began), and queues its
    /// command for the next tick.
    fn run(
        &mut self,
        cycle: &mut dyn FnMut(&ArmState, f64) -> ControlStep,
    ) -> Result<RunEnd, HalError> {
        if let Some(fault) = self.0.world().arm_state().fault {
            return Err(HalError::ArmStopped {
                fault,
                detail: "an earlier motion ended with this fault; recover() first".into(),
            });
        }
        let period_s = self.0.world().period_s();
        let mut cycles = 0u64;
        loop {
            let state = self.tick(cycles)?;
            let step = cycle(&state, period_s);
            cycles += 1;
            self.0.world().command(&step.command)?;
            if step.finished {
                return Ok(RunEnd { cycles });
            }
        }
    }

    /// Ticks the world at rest (no command) until `sample` returns false.
    fn observe(&mut self, sample: &mut dyn FnMut(&ArmState) -> bool) -> Result<(), HalError> {
        let mut cycles = 0u64;
        loop {
            let state = self.tick(cycles)?;
            cycles += 1;
            if !sample(&state) {
                return Ok(());
            }
        }
    }

    fn recover(&mut self) -> Result<(), HalError> {
        self.0.world().recover()
    }

    fn clock(&self) -> ArmClock {
        ArmClock::Lockstep
    }
}

impl Gripper for SimHand<'_, '_> {
    fn move_to(&mut self, width_m: f64, speed_m_s: f64) -> Result<(), HalError> {
        self.0.world().move_to(width_m, speed_m_s)
    }

    fn grasp(
        &mut self,
        width_m: f64,
        speed_m_s: f64,
        force_n: f64,
        epsilon_m: f64,
    ) -> Result<(), HalError> {
        self.0.world().grasp(width_m, speed_m_s, force_n, epsilon_m)
    }

    fn state(&self) -> GripperState {
        Gripper::state(&**self.0.world())
    }
}

impl RgbdCamera for SimCamera<'_, '_> {
    fn intrinsics(&self) -> Intrinsics {
        self.0.world().intrinsics()
    }

    fn poll_frame(&mut self) -> Result<Option<RgbdFrame>, HalError> {
        self.0.world().poll_frame()
    }
}

//! The step source: the simulator advances one command period per `tick`, hardware waits for the
//! next one. Controller code written against this runs in lockstep in tests and in real time on
//! the robot.

use crate::HalError;

pub trait Ticker {
    /// Command period, 1 ms on the Panda.
    fn period_s(&self) -> f64;
    /// Time now, on the clock the arm state and camera timestamps use.
    fn now_s(&self) -> f64;
    /// Advance to the next command period.
    fn tick(&mut self) -> Result<(), HalError>;
}

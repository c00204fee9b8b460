//! Hardware abstraction layer for vsgrasp.
//!
//! The controller talks only to the traits here; the simulated world (`sim_hal`) and the real
//! Panda / D415 backends implement them. Types are plain data with units in their names so that
//! no backend type leaks through.
//!
//! Frame naming: `a_T_b` is the pose of frame `b` expressed in frame `a`; twists name the frame
//! their components are expressed in (`base_twist`, `cam_twist`).

#![allow(non_snake_case)] // `base_T_ee` style names are the project's convention for poses.

pub mod arm;
pub mod camera;
#[cfg(feature = "d415")]
pub mod d415_backend;
pub mod error;
pub mod gripper;
pub mod image;
pub mod intrinsics;
pub mod panda;
#[cfg(feature = "panda")]
pub mod panda_backend;
pub mod twist;

pub use arm::{Arm, ArmClock, ArmCommand, ArmFault, ArmState, CommandEcho, ControlStep, RunEnd};
pub use camera::{RgbdCamera, RgbdFrame};
pub use error::HalError;
pub use gripper::{Gripper, GripperState};
pub use image::{DepthImage, RgbImage};
pub use intrinsics::Intrinsics;
pub use twist::Twist;

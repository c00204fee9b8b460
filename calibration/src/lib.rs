//! Hand-eye calibration of the wrist camera: find `ee_T_cam`, the camera's pose in the
//! end-effector frame, from views of a printed chessboard taken at several arm poses.
//!
//! Pipeline, all on the `hal` traits so the same code runs on the simulator and the robot:
//! [`target`] detects the board and its pose per image, [`plan`] picks poses on a half-sphere
//! above it, [`motion`] moves there smoothly, [`capture`] pairs each still image with the arm
//! pose, [`handeye`] solves AX = XB with OpenCV's five methods and scores them by consistency,
//! [`refine`] polishes the best on the reprojection error, [`quality`] judges the pose set,
//! [`solve`] puts these together, and [`file`] writes and reads the result.
#![allow(non_snake_case)] // `ee_T_cam` style names are the project's convention for poses.

pub mod capture;
mod cv;
pub mod error;
pub mod file;
pub mod handeye;
pub mod motion;
pub mod plan;
pub mod quality;
pub mod refine;
pub mod solve;
pub mod target;

pub use capture::{
    run_automatic, run_hand_guided, AutomaticRun, CaptureConfig, Captured, Cue, HandGuidedRun,
};
pub use error::CalibrationError;
pub use file::CalibrationFile;
pub use handeye::{Method, View};
pub use solve::{calibrate, Calibration, SolveConfig};
pub use target::{ChessboardTarget, CornerDetection, TargetPose};

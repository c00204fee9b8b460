//! Deterministic kinematic world for vsgrasp: a simulated Panda, Franka Hand and wrist D415
//! seeing textured household objects on a table, stepped in lockstep at 1 kHz.
//!
//! - [`SimWorld`] is stepped tick by tick; [`rig::SimRig`] splits it into the three `hal`
//!   devices (`Arm` in lockstep, `Gripper`, `RgbdCamera`) that the controller's runner drives.
//! - [`render`] ray-casts RGB + aligned depth; [`objects`] and [`targets`] hold the scene's
//!   things; [`motion`] moves the object; [`gripper`] decides grasp outcomes.
//! - Ground truth (object pose, true projections, grasp verdicts, limit statistics) is read from
//!   `SimWorld` methods, never through `hal`, so the controller cannot see it.
//!
//! Determinism: every random choice comes from ChaCha8 streams seeded by `SimConfig::seed`
//! (scene, textures, motion, per-frame noise keyed by frame index), and the renderer is a pure
//! function of the scene and pose, so the same seed gives bit-identical frames, joint
//! trajectories and outcomes, however the caller schedules threads.
#![allow(non_snake_case)]

pub mod config;
pub mod coverage;
pub mod gripper;
pub mod limits;
pub mod mesh;
pub mod motion;
pub mod objects;
pub mod occluder;
pub mod render;
pub mod rig;
pub mod stereo;
pub mod targets;
pub mod texture;
pub mod world;

pub use config::{default_ee_T_cam, FaultConfig, PoseConfig, SimConfig};
pub use gripper::{no_grasp_fits, GraspVerdict, NoGraspFits};
pub use limits::LimitViolation;
pub use motion::MotionConfig;
pub use rig::{SimArm, SimCamera, SimHand, SimRig};
pub use world::SimWorld;

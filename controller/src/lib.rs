//! The vsgrasp controller (Haviland, Dayoub, Corke): PBVS on GG-CNN grasps while depth is
//! valid, then IBVS on goal features predicted from the last valid depth frame.
//!
//! At camera rate the typed state machine ([`machine`]) turns each RGB-D frame into a camera
//! twist with the paper's control laws ([`control`], [`geometry`]); at 1 kHz the command path
//! ([`command`]) shapes it into joint velocities within the Panda's limits; the [`runner`]
//! joins the two on any arm, hand and camera that implement `hal`'s traits. No CLI, plotting
//! or allocator set-up lives here: see `docs/architecture.md`.
#![allow(non_snake_case)] // frames in names: `base_T_ee`, `ee_T_cam`

pub mod command;
pub mod config;
pub mod control;
pub mod error;
pub mod geometry;
pub mod machine;
pub mod profile;
pub mod realtime;
pub mod runner;

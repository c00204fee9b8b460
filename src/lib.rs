//! vsgrasp: closed-loop visual grasping of moving objects (Haviland, Dayoub, Corke).
//!
//! PBVS on GG-CNN grasps while depth is valid, then IBVS on goal features predicted from the
//! last valid depth frame. The controller talks only to `hal`'s traits.
#![allow(non_snake_case)]

pub mod allocator;
pub mod batch;
pub mod calibrate_cli;
pub mod command;
pub mod config;
pub mod control;
pub mod experiments;
pub mod faults;
pub mod geometry;
pub mod grasp;
pub mod machine;
pub mod perception;
pub mod plot;
pub mod profile;
pub mod realtime;
pub mod run_cli;
pub mod runner;
pub mod sim_cli;
pub mod sim_view;
pub mod trial;
pub mod viz;

#![doc = include_str!("../README.md")]
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]
#![warn(missing_docs)]

#[macro_use]
mod fmt;

pub mod avoid;
pub mod boot;
pub mod consensus;
pub mod control;
pub mod link;
pub mod math;
pub mod model;
pub mod nav;
pub mod node;
pub mod odometry;
pub mod time;
pub mod traffic;
pub mod wire;

// What a board needs, at the crate root (the modules stay public for everything else).
pub use math::{Fx, Real};
pub use model::{Kind, RobotModel};
pub use node::{Controller, Fault, Mode, Node, NodeConfig, WorldPose};
pub use time::{Duration, Instant};

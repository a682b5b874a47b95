#![doc = include_str!("../README.md")]
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod arcos;
pub mod aria;
pub mod bench;
pub mod drive;
pub mod load;
pub mod map;
pub mod mobilesim;
pub mod orca;
pub mod radio;
pub mod report;
pub mod scenario;
pub mod serve;
pub mod sim;
pub mod view;
pub mod world;

//! The desktop half of the project. Today it holds the ARIA packet inspector
//! ([`aria`]); the simulated Pioneer, world and experiments come next.
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod arcos;
pub mod aria;
pub mod report;
pub mod scenario;
pub mod sim;
pub mod world;

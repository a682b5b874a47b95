//! The desktop half of the project: simulated Pioneers that speak ARCOS byte for byte
//! ([`arcos`]), a world with sonar and contact ([`world`]), TOML scenarios ([`scenario`]),
//! the lockstep simulation that runs the real firmware Nodes over a simulated radio
//! ([`sim`]), reports, traces and figures ([`report`]), and the ARIA packet inspector
//! ([`aria`]).
#![deny(unsafe_code)]
#![warn(missing_docs)]

pub mod air;
pub mod arcos;
pub mod aria;
pub mod bench;
pub mod drive;
pub mod load;
pub mod orca;
pub mod report;
pub mod scenario;
pub mod serve;
pub mod sim;
pub mod world;

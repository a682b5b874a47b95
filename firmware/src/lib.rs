//! The robot-side brain for Pioneer 3-DX / 3-AT robots.
//!
//! `no_std`, heap-free, `unsafe`-free and sans-IO: bytes and time go in, bytes come out.
//! Board binaries own the UARTs and the clock; host-sim feeds the same functions from a
//! simulated Pioneer.
//!
//! Layers, bottom up:
//!
//! * [`wire`]: ARIA packets exactly as ARIA and ARCOS put them on the serial line:
//!   framing and checksum, typed client commands, SYNC replies, SIPs and CONFIG packets,
//!   and a stream [`wire::Receiver`] that resynchronises after garbage.
//! * [`model`]: the P3-DX and P3-AT parameters (geometry, sonar table, limits,
//!   conversion factors), keyed by the subtype the robot announces.
//! * [`odometry`]: ARIA's pose integration from the SIP's 15-bit wrapping counters.
//! * [`link`]: the client connection state machine (SYNC handshake, OPEN, CONFIG,
//!   ENABLE, SONAR, keep-alive, lost-server detection and reconnection) and the latest
//!   robot state it exposes.
//! * [`consensus`]: the goals of eq. 2, centrally and as a distributed round-based
//!   agreement over the radio.
//! * [`control`]: the P go-to-goal law, rate limits, arrival, hand-position control.
//! * [`avoid`]: sonar perception, safety regions and the fuzzy rule table with NewWay
//!   (the `paper` controller).
//! * [`nav`]: the `nav` controller: an obstacle memory, a polar search over free
//!   corridors, keep-right, boundary following, robots heard on the radio.
//! * [`traffic`]: the nearest robots heard on the radio, for `nav`.
//! * [`math`]: the [`math::Real`] trait, in `f32` and Q16.16 fixed point ([`math::Fx`]);
//!   the only place with transcendental functions.
//! * [`node`]: one robot's whole brain, the only thing a board or host-sim calls.
//! * [`time`]: `Instant` and `Duration` values; the firmware never reads a clock.
//! * [`boot`]: the boot counter in flash that gives the radio's epoch (a board runs it
//!   once at power-up).
//!
//! Nothing here panics on any input: every decoder returns a typed error.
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

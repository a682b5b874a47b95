//! A board that stands for a scenario's robot boots from a configuration written out in
//! its source (it cannot read a scenario file); this holds it against host-sim's one
//! conversion of that scenario, so a change to either side shows up here. (The Pico
//! stands for no scenario: it gets its mission over the radio.)
#![allow(missing_docs)]

use host_sim::scenario::Scenario;
use host_sim::sim::node_configs;

/// board-qemu's configuration, compiled for the host (it uses only `firmware` and
/// `protocol`).
#[path = "../../firmware/board-qemu/src/config.rs"]
mod board_qemu_config;

#[test]
fn board_qemu_boots_as_robot_1_of_case1_consensus() {
    let s = Scenario::load("case1-consensus").expect("shipped scenario");
    let host = node_configs(&s);
    let board = board_qemu_config::node_config();
    let robot_1 = host.iter().find(|c| c.id == 1).expect("robot 1");
    assert_eq!(&board, robot_1);
    // What the board's consensus needs and its goal must not be given directly.
    assert!(board.mission.is_some() && board.goal.is_none());
}

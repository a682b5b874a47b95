//! What the board boots as: robot 1 of `host-sim/scenarios/case1-consensus.toml`, its
//! start and the mission (robots 1 and 2 on the complete graph, offsets (5, 0) and (0, 0)
//! m), with the public test key. A board cannot read TOML, so this is written out; the
//! workspace test `tests/tests/boards.rs` includes this file and checks it against
//! host-sim's conversion of that scenario (`host_sim::sim::node_configs`), so the two
//! cannot drift apart.

use firmware::{NodeConfig, WorldPose};
use protocol::{Gains, MAX_ROBOTS, Mission, PointMm, TEST_KEY};

/// Robot 1 of `case1-consensus`, as host-sim would configure it.
pub fn node_config() -> NodeConfig {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), TEST_KEY);
    cfg.mission = Some(mission());
    cfg
}

/// The mission of `case1-consensus`, as host-sim's operator sends it.
fn mission() -> Mission {
    let mut m = Mission {
        revision: 1,
        robot_count: 2,
        robot_ids: [0; MAX_ROBOTS],
        adjacency_milli: [[0; MAX_ROBOTS]; MAX_ROBOTS],
        offsets_mm: [PointMm::default(); MAX_ROBOTS],
        hand_distance_mm: 100,
        gains: [Gains::default(); MAX_ROBOTS],
        max_vel_mm_s: 400,
        max_rot_vel_mrad_s: 1000,
        epsilon_micro: 0,
    };
    m.robot_ids[0] = 1;
    m.robot_ids[1] = 2;
    m.adjacency_milli[0][1] = 1000;
    m.adjacency_milli[1][0] = 1000;
    m.offsets_mm[0] = PointMm {
        x_mm: 5000,
        y_mm: 0,
    };
    m
}

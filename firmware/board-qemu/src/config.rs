//! What the board boots as: robot 1 of `host-sim/scenarios/case1-consensus.toml`, its
//! start and the mission (robots 1 and 2 on the complete graph, offsets (5, 0) and (0, 0)
//! m), with the public test key. A board cannot read TOML, so this is written out; the
//! workspace test `tests/tests/boards.rs` includes this file and checks it against
//! host-sim's conversion of that scenario (`host_sim::sim::node_configs`), so the two
//! cannot drift apart.

use firmware::{NodeConfig, WorldPose};
use protocol::{Mission, PointMm, TEST_KEY};

/// Robot 1 of `case1-consensus`, as host-sim would configure it.
pub fn node_config() -> NodeConfig {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), TEST_KEY);
    cfg.mission = Some(mission());
    cfg
}

/// The mission of `case1-consensus`, as host-sim's operator sends it.
fn mission() -> Mission {
    let mut m = Mission::of_robots(1, &[1, 2]);
    m.max_vel_mm_s = 400;
    m.max_rot_vel_mrad_s = 1000;
    m.adjacency_milli[0][1] = 1000;
    m.adjacency_milli[1][0] = 1000;
    m.offsets_mm[0] = PointMm {
        x_mm: 5000,
        y_mm: 0,
    };
    m
}

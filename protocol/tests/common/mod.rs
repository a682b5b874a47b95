//! Shared fixtures of the protocol tests.
#![allow(dead_code, missing_docs)]

use protocol::*;

pub fn key() -> Key {
    Key(core::array::from_fn(|i| i as u8))
}

pub fn neighbour_state() -> NeighbourState {
    NeighbourState {
        time_ms: 12_345,
        pose_mm: PointMm {
            x_mm: 1000,
            y_mm: -500,
        },
        heading_mrad: 1571,
        hand_mm: PointMm {
            x_mm: 1000,
            y_mm: -400,
        },
        vel_mm_s: 300,
        rot_vel_mrad_s: -100,
        phase: Phase::Driving,
        goal_mm: Some(PointMm {
            x_mm: 2083,
            y_mm: 1900,
        }),
    }
}

pub fn consensus_goal() -> ConsensusGoal {
    ConsensusGoal {
        revision: 3,
        round: 17,
        estimate_um: PointUm {
            x_um: 583_333,
            y_um: 1_900_300,
        },
        converged: false,
    }
}

/// The paper's case 2: three robots, complete graph, offsets of a 1.5 m triangle.
pub fn mission() -> Mission {
    let mut m = Mission::of_robots(3, &[1, 2, 3]);
    m.max_vel_mm_s = 400;
    m.max_rot_vel_mrad_s = 1000;
    for i in 0..3 {
        for j in 0..3 {
            if i != j {
                m.adjacency_milli[i][j] = 1000;
            }
        }
        m.gains[i] = Gains {
            k_v_milli: 500,
            k_w_milli: 1500,
        };
    }
    m.offsets_mm[0] = PointMm {
        x_mm: 1500,
        y_mm: 0,
    };
    m.offsets_mm[1] = PointMm {
        x_mm: 750,
        y_mm: 1299,
    };
    m
}

pub fn all_messages() -> Vec<Message> {
    vec![
        Message::NeighbourState(neighbour_state()),
        Message::ConsensusGoal(consensus_goal()),
        Message::Mission(mission()),
        Message::FleetCommand(FleetCommand::Start { revision: 3 }),
        Message::FleetCommand(FleetCommand::StopAll),
    ]
}

pub fn hex(b: &[u8]) -> String {
    b.iter()
        .map(|x| format!("{x:02X}"))
        .collect::<Vec<_>>()
        .join(" ")
}

//! Scenario to mission: the goals the consensus must reach, computed centrally (for the
//! report), and the mission message the operator sends the robots.

use super::*;

/// The central consensus goals of a scenario's formation (the paper's high-level step).
pub fn central_goals(s: &Scenario) -> Result<Vec<[f64; 2]>, String> {
    let Some(f) = &s.formation else {
        return Ok(s
            .robots
            .iter()
            .map(|r| r.goal.unwrap_or([r.start[0], r.start[1]]))
            .collect());
    };
    let m = mission(s).ok_or("formation without a mission")?;
    let g = firmware::consensus::Graph::of_mission(&m).map_err(|e| format!("{e:?}"))?;
    let starts: Vec<[f64; 2]> = s.robots.iter().map(|r| [r.start[0], r.start[1]]).collect();
    if f.mode == FormationMode::Hand {
        // Hands start L ahead of the centres; the goals are for the hands.
        let l = f.hand_distance_m;
        let hands: Vec<[f64; 2]> = s
            .robots
            .iter()
            .map(|r| {
                [
                    r.start[0] + l * deg(r.start[2]).cos(),
                    r.start[1] + l * deg(r.start[2]).sin(),
                ]
            })
            .collect();
        let goals = g
            .final_goals(&hands, &f.offsets)
            .map_err(|e| format!("{e:?}"))?;
        return Ok(goals[..s.robots.len()].to_vec());
    }
    let goals = g
        .final_goals(&starts, &f.offsets)
        .map_err(|e| format!("{e:?}"))?;
    Ok(s.robots
        .iter()
        .enumerate()
        .map(|(i, r)| r.goal.unwrap_or(goals[i]))
        .collect())
}

/// The mission message a scenario's formation describes.
pub fn mission(s: &Scenario) -> Option<Mission> {
    let f = s.formation.as_ref()?;
    let ids: Vec<u8> = s.robots.iter().map(|r| r.id).collect();
    let mut m = Mission::of_robots(1, &ids);
    let n = usize::from(m.robot_count);
    m.hand_distance_mm = (f.hand_distance_m * 1000.0).round() as u16;
    m.max_vel_mm_s = (s.controller.vel_max_m_s * 1000.0) as u16;
    m.max_rot_vel_mrad_s = (s.controller.rot_vel_max_rad_s * 1000.0) as u16;
    for i in 0..n {
        m.offsets_mm[i] = PointMm {
            x_mm: (f.offsets[i][0] * 1000.0).round() as i32,
            y_mm: (f.offsets[i][1] * 1000.0).round() as i32,
        };
    }
    let slot = |id: u8| s.robots.iter().position(|r| r.id == id);
    match f.graph {
        GraphKind::Cycle => {
            for i in 0..n {
                m.adjacency_milli[(i + 1) % n][i] = 1000;
            }
        }
        GraphKind::Edges => {
            for e in &f.edges {
                if let (Some(from), Some(to)) = (slot(e[0]), slot(e[1])) {
                    m.adjacency_milli[to][from] = 1000;
                }
            }
        }
        GraphKind::Complete => {
            for i in 0..n {
                for j in 0..n {
                    if i != j {
                        m.adjacency_milli[i][j] = 1000;
                    }
                }
            }
        }
    }
    Some(m)
}

/// The firmware configuration of each robot of a scenario, in scenario order: its id and
/// start, the mission or its own goal, the mode, the controller and its gains, with the
/// simulation key. The fallback model stays the configuration's default: a Node learns its
/// model from SYNC2, as on a real robot. `run`, `serve` and `drive` all start from this
/// (`drive` then sets its key, epoch and baud).
pub fn node_configs(s: &Scenario) -> Vec<NodeConfig> {
    let mission = mission(s);
    let hand_mode = s
        .formation
        .as_ref()
        .is_some_and(|f| f.mode == FormationMode::Hand);
    let c = &s.controller;
    let mm = |m: f64| (m * 1000.0).round() as i32;
    s.robots
        .iter()
        .map(|r| {
            let mut cfg = NodeConfig::new(
                r.id,
                WorldPose {
                    x_mm: mm(r.start[0]),
                    y_mm: mm(r.start[1]),
                    th_mrad: mm(deg(r.start[2])),
                },
                SIM_KEY,
            );
            cfg.mission = mission;
            cfg.goal = r.goal.map(|g| PointMm {
                x_mm: mm(g[0]),
                y_mm: mm(g[1]),
            });
            cfg.mode = if hand_mode { Mode::Hand } else { Mode::Goal };
            cfg.controller = match c.algorithm {
                Algorithm::Paper => Controller::Paper,
                // (An `orca` run has no Nodes; `drive` refuses it.)
                Algorithm::Nav | Algorithm::Orca => Controller::Nav,
            };
            cfg.vel_max_mm_s = (c.vel_max_m_s * 1000.0) as u16;
            cfg.rot_vel_max_mrad_s = (c.rot_vel_max_rad_s * 1000.0) as u16;
            cfg.k_v_milli = (c.k_v * 1000.0) as u16;
            cfg.k_w_milli = (c.k_w * 1000.0) as u16;
            cfg.k_hand_milli = (c.k_hand * 1000.0) as u16;
            cfg
        })
        .collect()
}

//! Outputs of a run: the JSON report, CSV traces, a terminal summary, and SVG figures
//! like the paper's (trajectories with O/X markers and outlines, v and ω over time).

use std::fmt::Write as _;

use serde::Serialize;

use firmware::node::Fault;
use protocol::Phase;

use crate::sim::{GOAL_TOL_M, Sim};
use crate::world::Shape;

/// One robot in the report.
#[derive(Debug, Clone, Serialize)]
pub struct RobotReport {
    /// Id.
    pub id: u8,
    /// Model subtype.
    pub model: String,
    /// Within 0.10 m of its goal at the end.
    pub reached: bool,
    /// The goal, m.
    pub goal: [f64; 2],
    /// The goal the robot itself agreed on (or was given), m.
    pub agreed_goal: Option<[f64; 2]>,
    /// Final position (centre, or hand point in hand mode), m.
    #[serde(rename = "final")]
    pub final_pos: [f64; 2],
    /// Distance from the goal at the end, m.
    pub final_error_m: f64,
    /// Distance driven, m.
    pub path_length_m: f64,
    /// When it came within 0.10 m of its goal for good, s.
    pub time_to_goal_s: Option<f64>,
    /// Contacts it began (each lasts until it is 1 cm clear of everything again).
    pub contacts: u32,
    /// The phase its firmware ended in (`Arrived`, `Driving`, `Fault`, ...).
    pub phase: String,
    /// It reported `Arrived` while farther than the tolerance from its goal.
    pub false_arrival: bool,
    /// Where its firmware believed it was at the end (its odometry), m.
    pub believed_final: Option<[f64; 2]>,
    /// The faults its firmware entered (each a stop), by kind; kinds never entered are
    /// left out.
    pub faults: std::collections::BTreeMap<&'static str, u32>,
}

/// Faults by kind name, the kinds never entered left out.
pub fn fault_counts(
    by_kind: &[u32; Fault::KINDS],
) -> std::collections::BTreeMap<&'static str, u32> {
    named_counts(&Fault::KIND_NAMES, by_kind)
}

/// Counts by name (fault kinds, refusal causes), only the non-zero ones.
pub fn named_counts<T: Copy + Default + PartialOrd>(
    names: &[&'static str],
    counts: &[T],
) -> std::collections::BTreeMap<&'static str, T> {
    names
        .iter()
        .zip(counts)
        .filter(|&(_, &n)| n > T::default())
        .map(|(&name, &n)| (name, n))
        .collect()
}

/// Counts by name as one line, `stall 3, stale_sip 1`, or `none` when there are none.
pub fn counts_text<K: std::fmt::Display, N: std::fmt::Display>(
    counts: impl IntoIterator<Item = (K, N)>,
    none: &str,
) -> String {
    let parts: Vec<String> = counts
        .into_iter()
        .map(|(name, n)| format!("{name} {n}"))
        .collect();
    if parts.is_empty() {
        none.into()
    } else {
        parts.join(", ")
    }
}

/// The whole report.
#[derive(Debug, Clone, Serialize)]
pub struct Report {
    /// Scenario name.
    pub scenario: String,
    /// Seed.
    pub seed: u64,
    /// Every robot within 0.10 m of its goal before the time limit, no contact ever.
    pub success: bool,
    /// Simulated time, s.
    pub duration_s: f64,
    /// Time until the last robot reached its goal, s.
    pub makespan_s: Option<f64>,
    /// Contacts begun, summed over the robots (a contact lasts until the robot is 1 cm
    /// clear of everything again).
    pub collisions: u32,
    /// Smallest footprint-to-footprint distance between robots, m.
    pub min_robot_clearance_m: Option<f64>,
    /// Smallest robot-to-obstacle distance, m.
    pub min_obstacle_clearance_m: Option<f64>,
    /// Wall-clock time of the run, s.
    pub sim_wall_s: f64,
    /// Simulated time over wall-clock time.
    pub real_time_factor: f64,
    /// First avoidance action: time s and the smallest distance between robot centres, m.
    pub first_avoidance: Option<[f64; 2]>,
    /// Radio frames sent and delivered.
    pub radio_frames: [u64; 2],
    /// Serial bytes corrupted or dropped.
    pub serial_faults: u64,
    /// Robots that reported `Arrived` while farther than the tolerance from their goals.
    pub false_arrivals: u32,
    /// Robots.
    pub robots: Vec<RobotReport>,
}

impl Report {
    /// Build the report of a finished run.
    pub fn of(sim: &Sim, wall_s: f64) -> Report {
        let robots: Vec<RobotReport> = sim
            .robots
            .iter()
            .enumerate()
            .map(|(i, r)| {
                let p = r.judged_point();
                let err = r.goal_error_m();
                let phase = sim.brains[i].phase();
                let faults = fault_counts(&sim.brains[i].faults_by_kind());
                RobotReport {
                    id: r.id,
                    model: r.model.subtype.to_string(),
                    reached: err <= GOAL_TOL_M,
                    goal: r.goal,
                    agreed_goal: sim.brains[i]
                        .goal()
                        .map(|g| [f64::from(g.x_mm) / 1000.0, f64::from(g.y_mm) / 1000.0]),
                    final_pos: p,
                    final_error_m: err,
                    path_length_m: r.path_m,
                    time_to_goal_s: r.reached_at,
                    contacts: r.contacts,
                    phase: format!("{phase:?}"),
                    false_arrival: phase == Phase::Arrived && err > GOAL_TOL_M,
                    believed_final: sim.brains[i]
                        .believed_pose()
                        .map(|w| [f64::from(w.x_mm) / 1000.0, f64::from(w.y_mm) / 1000.0]),
                    faults,
                }
            })
            .collect();
        let duration_s = sim.now_ms as f64 / 1000.0;
        let all = robots.iter().all(|r| r.reached);
        let makespan_s = if all {
            robots
                .iter()
                .filter_map(|r| r.time_to_goal_s)
                .fold(None, |a: Option<f64>, t| Some(a.map_or(t, |a| a.max(t))))
        } else {
            None
        };
        let finite = |v: f64| v.is_finite().then_some(v);
        Report {
            scenario: sim.scenario.name.clone(),
            seed: sim.seed,
            success: all && sim.collisions == 0 && duration_s < sim.scenario.time_limit_s + 1e-9,
            duration_s,
            makespan_s,
            collisions: sim.collisions,
            min_robot_clearance_m: finite(sim.min_robot_clearance_m),
            min_obstacle_clearance_m: finite(sim.min_obstacle_clearance_m),
            sim_wall_s: wall_s,
            real_time_factor: if wall_s > 0.0 {
                duration_s / wall_s
            } else {
                f64::INFINITY
            },
            first_avoidance: sim.first_avoidance.map(|(t, d)| [t, d]),
            radio_frames: [sim.radio_sent, sim.radio_delivered],
            serial_faults: sim.serial_faults,
            false_arrivals: robots.iter().filter(|r| r.false_arrival).count() as u32,
            robots,
        }
    }

    /// A few lines for the terminal.
    pub fn summary(&self) -> String {
        let mut s = String::new();
        let _ = writeln!(
            s,
            "{}: {} in {:.1} s simulated ({:.2} s wall, {:.0}x real time), seed {}",
            self.scenario,
            if self.success { "SUCCESS" } else { "FAILURE" },
            self.duration_s,
            self.sim_wall_s,
            self.real_time_factor,
            self.seed
        );
        let _ = writeln!(
            s,
            "  collisions {}, min robot clearance {}, min obstacle clearance {}, makespan {}",
            self.collisions,
            opt_m(self.min_robot_clearance_m),
            opt_m(self.min_obstacle_clearance_m),
            self.makespan_s.map_or("-".into(), |t| format!("{t:.1} s")),
        );
        if self.false_arrivals > 0 {
            let _ = writeln!(
                s,
                "  FALSE ARRIVALS: {} robot(s) report Arrived away from their goals",
                self.false_arrivals
            );
        }
        if let Some([t, d]) = self.first_avoidance {
            let _ = writeln!(s, "  first avoidance at {t:.1} s, robots {d:.2} m apart");
        }
        for r in &self.robots {
            let _ = writeln!(
                s,
                "  robot {} ({}): goal ({:.4}, {:.4}) final ({:.4}, {:.4}) error {:.3} m, path {:.2} m, {}",
                r.id,
                r.model,
                r.goal[0],
                r.goal[1],
                r.final_pos[0],
                r.final_pos[1],
                r.final_error_m,
                r.path_length_m,
                r.time_to_goal_s
                    .map_or("not reached".into(), |t| format!("reached at {t:.1} s")),
            );
            if !r.faults.is_empty() {
                let _ = writeln!(s, "    faults: {}", counts_text(&r.faults, ""));
            }
        }
        s
    }
}

fn opt_m(v: Option<f64>) -> String {
    v.map_or("-".into(), |v| format!("{v:.3} m"))
}

/// The trace as CSV: one row per robot and sample.
pub fn trace_csv(sim: &Sim) -> String {
    let mut s = String::from("t_s,id,x_m,y_m,th_rad,v_m_s,w_rad_s,phase,front\n");
    for (k, r) in sim.robots.iter().enumerate() {
        for p in sim.traces.of(k) {
            let _ = writeln!(
                s,
                "{:.2},{},{:.4},{:.4},{:.4},{:.4},{:.4},{:?},{:.3}",
                p.t_s, r.id, p.x_m, p.y_m, p.th_rad, p.v_m_s, p.w_rad_s, p.phase, p.front
            );
        }
    }
    s
}

const COLOURS: [&str; 8] = [
    "#1f77b4", "#d62728", "#2ca02c", "#9467bd", "#ff7f0e", "#8c564b", "#e377c2", "#17becf",
];

/// Trajectories with start (O) and goal (X) markers and robot outlines every few
/// seconds, like the paper's Figs. 9, 11 and 13.
pub fn trajectory_svg(sim: &Sim, outline_every_s: f64) -> String {
    let mut pts: Vec<(f64, f64)> = Vec::new();
    for (k, r) in sim.robots.iter().enumerate() {
        pts.extend(sim.traces.of(k).map(|p| (p.x_m, p.y_m)));
        pts.push((r.goal[0], r.goal[1]));
        pts.push((r.start.0, r.start.1));
    }
    for o in sim.obstacles() {
        let (c, r) = o.bound();
        pts.push((c.x - r, c.y - r));
        pts.push((c.x + r, c.y + r));
    }
    let (mut x0, mut x1, mut y0, mut y1) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for (x, y) in &pts {
        x0 = x0.min(*x);
        x1 = x1.max(*x);
        y0 = y0.min(*y);
        y1 = y1.max(*y);
    }
    let pad = 0.6;
    let (x0, x1, y0, y1) = (x0 - pad, x1 + pad, y0 - pad, y1 + pad);
    let scale = 700.0 / (x1 - x0).max(y1 - y0);
    let (w, h) = ((x1 - x0) * scale + 60.0, (y1 - y0) * scale + 60.0);
    let tx = |x: f64| 40.0 + (x - x0) * scale;
    let ty = |y: f64| h - 40.0 - (y - y0) * scale;
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w:.0}" height="{h:.0}" font-family="sans-serif" font-size="12">"#
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    // Grid every metre.
    // `+ 0.0` turns the −0 that `ceil` gives for small negatives into 0 for the labels.
    let mut gx = x0.ceil() + 0.0;
    while gx <= x1 {
        let _ = writeln!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#eee"/><text x="{:.1}" y="{:.1}" fill="#888">{gx:.0}</text>"##,
            tx(gx),
            ty(y0),
            tx(gx),
            ty(y1),
            tx(gx) - 3.0,
            h - 22.0
        );
        gx += 1.0;
    }
    let mut gy = y0.ceil() + 0.0;
    while gy <= y1 {
        let _ = writeln!(
            s,
            r##"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#eee"/><text x="10" y="{:.1}" fill="#888">{gy:.0}</text>"##,
            tx(x0),
            ty(gy),
            tx(x1),
            ty(gy),
            ty(gy) + 4.0
        );
        gy += 1.0;
    }
    for o in sim.obstacles() {
        let _ = writeln!(
            s,
            "{}",
            shape_svg(o, &tx, &ty, scale, r##"fill="#999" stroke="#333""##)
        );
    }
    for (k, r) in sim.robots.iter().enumerate() {
        let col = COLOURS[k % COLOURS.len()];
        let path: Vec<String> = sim
            .traces
            .of(k)
            .map(|p| format!("{:.1},{:.1}", tx(p.x_m), ty(p.y_m)))
            .collect();
        let _ = writeln!(
            s,
            r#"<polyline points="{}" fill="none" stroke="{col}" stroke-width="2"/>"#,
            path.join(" ")
        );
        // Outlines every few seconds.
        let mut next = 0.0;
        for p in sim.traces.of(k) {
            if p.t_s + 1e-9 >= next {
                next += outline_every_s;
                let shape = crate::world::footprint(r.model, p.x_m, p.y_m, p.th_rad);
                let _ = writeln!(
                    s,
                    "{}",
                    shape_svg(
                        &shape,
                        &tx,
                        &ty,
                        scale,
                        &format!(r#"fill="none" stroke="{col}" stroke-opacity="0.5""#)
                    )
                );
                let (hx, hy) = (p.x_m + 0.25 * p.th_rad.cos(), p.y_m + 0.25 * p.th_rad.sin());
                let _ = writeln!(
                    s,
                    r#"<line x1="{:.1}" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="{col}" stroke-opacity="0.5"/>"#,
                    tx(p.x_m),
                    ty(p.y_m),
                    tx(hx),
                    ty(hy)
                );
            }
        }
        let _ = writeln!(
            s,
            r#"<circle cx="{:.1}" cy="{:.1}" r="7" fill="none" stroke="{col}" stroke-width="2"/><text x="{:.1}" y="{:.1}" fill="{col}">O{}</text>"#,
            tx(r.start.0),
            ty(r.start.1),
            tx(r.start.0) + 9.0,
            ty(r.start.1) - 9.0,
            r.id
        );
        let (gx, gy) = (tx(r.goal[0]), ty(r.goal[1]));
        let _ = writeln!(
            s,
            r#"<path d="M{:.1},{:.1} L{:.1},{:.1} M{:.1},{:.1} L{:.1},{:.1}" stroke="{col}" stroke-width="2.5"/><text x="{:.1}" y="{:.1}" fill="{col}">X{}</text>"#,
            gx - 7.0,
            gy - 7.0,
            gx + 7.0,
            gy + 7.0,
            gx - 7.0,
            gy + 7.0,
            gx + 7.0,
            gy - 7.0,
            gx + 9.0,
            gy + 14.0,
            r.id
        );
    }
    let _ = writeln!(
        s,
        r#"<text x="40" y="18" font-size="14">{} (seed {}): O start, X goal, outlines every {:.0} s, metres</text>"#,
        sim.scenario.name, sim.seed, outline_every_s
    );
    s.push_str("</svg>\n");
    s
}

fn shape_svg(
    sh: &Shape,
    tx: &dyn Fn(f64) -> f64,
    ty: &dyn Fn(f64) -> f64,
    scale: f64,
    style: &str,
) -> String {
    match sh {
        Shape::Circle { c, r } => format!(
            r#"<circle cx="{:.1}" cy="{:.1}" r="{:.1}" {style}/>"#,
            tx(c.x),
            ty(c.y),
            r * scale
        ),
        Shape::Poly(p) => {
            let pts: Vec<String> = p
                .iter()
                .map(|q| format!("{:.1},{:.1}", tx(q.x), ty(q.y)))
                .collect();
            format!(r#"<polygon points="{}" {style}/>"#, pts.join(" "))
        }
    }
}

/// Linear and angular speed of every robot over time, like the paper's Fig. 10.
pub fn speeds_svg(sim: &Sim) -> String {
    let t_end = sim.now_ms as f64 / 1000.0;
    let (w, panel_h) = (800.0, 220.0);
    let mut s = String::new();
    let _ = writeln!(
        s,
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{}" font-family="sans-serif" font-size="12">"#,
        2.0 * panel_h + 60.0
    );
    let _ = writeln!(s, r#"<rect width="100%" height="100%" fill="white"/>"#);
    type Panel = (&'static str, f64, fn(&crate::sim::Sample) -> f64);
    let panels: [Panel; 2] = [
        ("v (m/s)", 0.0, |p| p.v_m_s),
        ("ω (rad/s)", panel_h + 30.0, |p| p.w_rad_s),
    ];
    for (label, top, f) in panels {
        let vals: Vec<f64> = (0..sim.robots.len())
            .flat_map(|k| sim.traces.of(k).map(f))
            .collect();
        let vmax = vals.iter().fold(0.05f64, |a, v| a.max(v.abs())) * 1.1;
        let tx = |t: f64| 60.0 + t / t_end.max(1e-9) * (w - 80.0);
        let ty = |v: f64| top + 20.0 + (1.0 - (v + vmax) / (2.0 * vmax)) * (panel_h - 20.0);
        let _ = writeln!(
            s,
            r##"<text x="10" y="{:.1}">{label}</text><line x1="60" y1="{:.1}" x2="{:.1}" y2="{:.1}" stroke="#bbb"/>"##,
            top + 14.0,
            ty(0.0),
            w - 20.0,
            ty(0.0)
        );
        let _ = writeln!(
            s,
            r##"<text x="10" y="{:.1}" fill="#888">{vmax:.2}</text><text x="10" y="{:.1}" fill="#888">{:.2}</text>"##,
            ty(vmax) + 4.0,
            ty(-vmax) + 4.0,
            -vmax
        );
        for (k, r) in sim.robots.iter().enumerate() {
            let col = COLOURS[k % COLOURS.len()];
            let pts: Vec<String> = sim
                .traces
                .of(k)
                .map(|p| format!("{:.1},{:.1}", tx(p.t_s), ty(f(p))))
                .collect();
            let _ = writeln!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{col}" stroke-width="1.5"/>"#,
                pts.join(" ")
            );
            let _ = writeln!(
                s,
                r#"<text x="{:.1}" y="{:.1}" fill="{col}">robot {}</text>"#,
                w - 80.0,
                top + 14.0 + 14.0 * k as f64,
                r.id
            );
        }
    }
    let _ = writeln!(
        s,
        r#"<text x="60" y="{:.1}">t (s), 0 – {t_end:.0}</text>"#,
        2.0 * panel_h + 50.0
    );
    s.push_str("</svg>\n");
    s
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn counts_read_as_one_line_in_name_order() {
        let by = named_counts(&["stale_sip", "stale_sonar", "stall"], &[1u32, 0, 3]);
        assert_eq!(counts_text(&by, "none"), "stale_sip 1, stall 3");
        assert_eq!(counts_text(&named_counts(&["a"], &[0u32]), "none"), "none");
    }
}

//! A firmware Node against one simulated Pioneer, byte for byte: stale inputs stop the
//! robot within one tick, a stall is a fault, the operator's mission and fleet stop arrive
//! over authenticated radio frames.
#![allow(missing_docs)]

use firmware::math::Fx;
use firmware::model::{P3AT_SH, P3DX_SH, RobotModel};
use firmware::node::{Controller, Fault, Mode, Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use firmware::wire::{Command, Receiver};
use host_sim::arcos::{OdometryNoise, SimPioneer};
use host_sim::sim::{SIM_KEY, mission};
use protocol::{Endpoint, FleetCommand, MAX_FRAME_LEN, Message, OPERATOR_ID, Phase, PointMm};

struct Bench {
    node: Node<Fx>,
    pioneer: SimPioneer,
    t: u64,
    /// Deliver SIPs to the node.
    line_up: bool,
    /// Commands the Pioneer received, with time.
    sent: Vec<(u64, Vec<u8>)>,
    rx: Receiver,
    /// The neighbour states the node broadcast (time, the phase they told), as an operator
    /// hears them; and the node's phase after each step.
    states: Vec<(u64, Phase)>,
    phases: Vec<(u64, Phase)>,
    operator: Endpoint,
    /// What each sonar disc reads, mm.
    sonar_mm: [u16; 16],
}

impl Bench {
    fn new(cfg: NodeConfig) -> Self {
        Self::with_model(cfg, &P3DX_SH)
    }

    fn with_model(cfg: NodeConfig, model: &'static RobotModel) -> Self {
        Bench {
            node: Node::new(cfg),
            pioneer: SimPioneer::new(model, "bench", OdometryNoise::default(), 1),
            t: 0,
            line_up: true,
            sent: Vec::new(),
            rx: Receiver::new(),
            states: Vec::new(),
            phases: Vec::new(),
            operator: Endpoint::new(SIM_KEY, OPERATOR_ID, 0),
            sonar_mm: [5000; 16],
        }
    }

    fn step(&mut self) {
        let now = Instant::from_millis(self.t);
        let mut buf = [0u8; 512];
        let n = self.node.poll_aria(now, &mut buf);
        self.pioneer.receive(now, &buf[..n]);
        let mut rest = &buf[..n];
        while !rest.is_empty() {
            let k = self.rx.feed(rest);
            rest = &rest[k..];
            while let Some(f) = self.rx.poll() {
                self.sent.push((self.t, f.as_bytes().to_vec()));
            }
        }
        let (v, w) = self.pioneer.step(now, 0.01);
        self.pioneer.integrate_odometry(v, w, 0.01);
        for d in self.pioneer.sonar_due(now) {
            self.pioneer
                .record_sonar(d, self.sonar_mm[usize::from(d) % 16]);
        }
        self.pioneer.poll_sip(now);
        let out = self.pioneer.take_output();
        if self.line_up {
            self.node.handle_aria(now, &out);
        }
        while let Some(n) = self.node.poll_radio(now, &mut buf).unwrap() {
            if let Ok((_, Message::NeighbourState(s))) = self.operator.open(&buf[..n]) {
                self.states.push((self.t, s.phase));
            }
        }
        self.phases.push((self.t, self.node.phase()));
        self.t += 10;
    }

    fn run_until(&mut self, t: u64) {
        while self.t < t {
            self.step();
        }
    }

    fn commands_after(&self, t: u64) -> Vec<(u64, Vec<u8>)> {
        self.sent.iter().filter(|c| c.0 >= t).cloned().collect()
    }
}

fn cfg_with_goal() -> NodeConfig {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.goal = Some(PointMm {
        x_mm: 4000,
        y_mm: 0,
    });
    cfg
}

fn vel(cmd: Command<'_>) -> Vec<u8> {
    let mut b = [0u8; 16];
    let n = cmd.emit(&mut b).unwrap();
    b[..n].to_vec()
}

#[test]
fn stale_sips_stop_the_robot_within_one_tick() {
    let mut b = Bench::new(cfg_with_goal());
    b.run_until(3000);
    assert_eq!(b.node.phase(), Phase::Driving);
    assert!(
        b.pioneer.velocity().0 > 0.2,
        "driving at {:?}",
        b.pioneer.velocity()
    );
    // The serial line to the firmware goes quiet.
    b.line_up = false;
    let cut = b.t;
    let limit = cut + 350 + 10;
    while b.node.phase() != Phase::Fault && b.t <= limit + 100 {
        b.step();
    }
    assert_eq!(b.node.fault(), Some(Fault::StaleSip));
    assert!(b.t <= limit, "fault after {} ms", b.t - cut);
    // The stop went out in that same call.
    let stop_at = b
        .commands_after(cut)
        .iter()
        .find(|c| c.1 == vel(Command::Vel { vel_mm_s: 0 }))
        .map(|c| c.0);
    assert!(stop_at.is_some_and(|t| t <= b.t), "VEL 0 at {stop_at:?}");
    b.run_until(b.t + 1500);
    assert_eq!(b.pioneer.velocity().0, 0.0);
    // The line comes back: the robot drives on.
    b.line_up = true;
    b.run_until(b.t + 3000);
    assert!(
        matches!(b.node.phase(), Phase::Driving | Phase::Arrived),
        "{:?}",
        b.node.phase()
    );
    assert!(b.pioneer.velocity().0 > 0.0 || b.node.phase() == Phase::Arrived);
}

/// A robot with its goal straight behind it and an obstacle 10 cm off its left sonar
/// (disc 0), on a configuration left at its defaults (whose fallback model is a P3-DX):
/// how fast it turns in place over two seconds once connected, rad/s (the largest seen).
fn turn_in_place_beside_an_obstacle(model: &'static RobotModel) -> (f64, &'static str) {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.controller = Controller::Nav;
    cfg.goal = Some(PointMm {
        x_mm: -3000,
        y_mm: 0,
    });
    let mut b = Bench::with_model(cfg, model);
    b.sonar_mm[0] = 100;
    b.run_until(1500);
    assert!(
        matches!(b.node.phase(), Phase::Driving | Phase::Avoiding),
        "{:?} {:?}",
        b.node.phase(),
        b.node.fault()
    );
    let mut w_max: f64 = 0.0;
    while b.t < 3500 {
        b.step();
        w_max = w_max.max(b.pioneer.velocity().1.abs());
    }
    (w_max, b.node.model().subtype)
}

#[test]
fn a_p3at_on_a_default_config_avoids_as_a_p3at() {
    // The P3-AT is a rectangle: its corners sweep 0.4 m when it turns in place, so with
    // the obstacle inside that circle it must not spin (it would strike it). It learns
    // its model from SYNC2, not from the configuration's P3-DX fallback.
    let (w, model) = turn_in_place_beside_an_obstacle(&P3AT_SH);
    assert_eq!(model, "p3at-sh");
    assert!(w < 0.01, "the P3-AT turned in place at {w:.3} rad/s");
    // The P3-DX is a disc: turning in place sweeps nothing new, so it turns to its goal.
    let (w, model) = turn_in_place_beside_an_obstacle(&P3DX_SH);
    assert_eq!(model, "p3dx-sh");
    assert!(w > 0.3, "the P3-DX turned at only {w:.3} rad/s");
}

#[test]
fn a_stall_is_a_fault_that_stops() {
    let mut b = Bench::new(cfg_with_goal());
    b.run_until(3000);
    b.pioneer.stalled = true;
    b.run_until(3300);
    assert_eq!(b.node.fault(), Some(Fault::Stall));
    assert!(
        b.commands_after(3000)
            .iter()
            .any(|c| c.1 == vel(Command::Vel { vel_mm_s: 0 }))
    );
}

#[test]
fn mission_and_fleet_stop_from_the_operator() {
    // No goal and no mission at boot: the robot waits for the operator.
    let mut s = host_sim::scenario::Scenario::load("rendezvous").unwrap();
    s.robots.truncate(1);
    s.formation.as_mut().unwrap().offsets.truncate(1);
    let m = mission(&s).unwrap();
    let mut b = Bench::new(NodeConfig::new(1, WorldPose::default(), SIM_KEY));
    b.run_until(2000);
    assert_eq!(b.node.goal(), None);
    assert_eq!(b.pioneer.velocity().0, 0.0);
    let mut op = Endpoint::new(SIM_KEY, OPERATOR_ID, 0);
    let mut frame = [0u8; MAX_FRAME_LEN];
    // A mission from someone who is not the operator is ignored.
    let mut impostor = Endpoint::new(SIM_KEY, 9, 0);
    let n = impostor.seal(&Message::Mission(m), &mut frame).unwrap();
    b.node.handle_radio(Instant::from_millis(b.t), &frame[..n]);
    b.run_until(3000);
    assert_eq!(b.node.goal(), None);
    // A forged frame (wrong key) is refused.
    let mut forger = Endpoint::new(protocol::Key([1; 32]), OPERATOR_ID, 0);
    let n = forger.seal(&Message::Mission(m), &mut frame).unwrap();
    b.node.handle_radio(Instant::from_millis(b.t), &frame[..n]);
    assert!(b.node.stats().frames_refused >= 1);
    assert_eq!(b.node.goal(), None);
    // The operator's mission: a one-robot formation agrees at once on its own start.
    let n = op.seal(&Message::Mission(m), &mut frame).unwrap();
    b.node.handle_radio(Instant::from_millis(b.t), &frame[..n]);
    b.run_until(4000);
    assert_eq!(
        b.node.goal(),
        Some(PointMm { x_mm: 0, y_mm: 0 }),
        "{:?} {:?} {:?}",
        b.node.fault(),
        b.node.agreement().map(|a| a.round()),
        b.node.stats()
    );
    // Fleet-wide stop: E_STOP goes out and the robot stays stopped.
    let n = op
        .seal(&Message::FleetCommand(FleetCommand::StopAll), &mut frame)
        .unwrap();
    let t = b.t;
    b.node.handle_radio(Instant::from_millis(t), &frame[..n]);
    b.run_until(t + 500);
    assert_eq!(b.node.phase(), Phase::Stopped);
    assert!(
        b.commands_after(t)
            .iter()
            .any(|c| c.1 == vel(Command::EStop))
    );
}

#[test]
fn goal_mode_states_go_out_once_a_second_and_at_once_on_a_new_phase() {
    let mut b = Bench::new(cfg_with_goal());
    b.run_until(4000);
    // A stall: the operator hears of the fault at once.
    b.pioneer.stalled = true;
    b.run_until(4500);
    b.pioneer.stalled = false;
    b.run_until(9000);
    let phases: Vec<Phase> = b.states.iter().map(|s| s.1).collect();
    for want in [Phase::Connecting, Phase::Driving, Phase::Fault] {
        assert!(
            phases.contains(&want),
            "no {want:?} state in {:?}",
            b.states
        );
    }
    // About one a second: at most 200 ms and at least 1 s apart while the phase holds.
    for w in b.states.windows(2) {
        let (gap, same) = (w[1].0 - w[0].0, w[1].1 == w[0].1);
        assert!(gap >= 200, "{gap} ms between {w:?}");
        if same {
            assert!((1000..=1010).contains(&gap), "{gap} ms between {w:?}");
        }
    }
    assert!(b.states.len() <= 9 + 8, "{} states in 9 s", b.states.len());
    // Every phase the node held for 200 ms was told within 200 ms of its start.
    for run in b.phases.chunk_by(|x, y| x.1 == y.1) {
        let (start, p) = run[0];
        let end = run[run.len() - 1].0 + 10;
        if end - start >= 200 {
            assert!(
                b.states
                    .iter()
                    .any(|s| s.1 == p && (start..=start + 200).contains(&s.0)),
                "{p:?} from {start} ms not told by {} ms: {:?}",
                start + 200,
                b.states
            );
        }
    }
}

#[test]
fn hand_mode_states_go_out_every_state_period() {
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.mode = Mode::Hand;
    let mut b = Bench::new(cfg);
    b.run_until(3000);
    assert!(b.states.len() >= 14, "{} states in 3 s", b.states.len());
    for w in b.states.windows(2) {
        assert_eq!(w[1].0 - w[0].0, 200, "{w:?}");
    }
}

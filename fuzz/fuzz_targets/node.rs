//! A whole Node (goal mode, `nav` or `paper`, Q16.16 or f32) against a simulated Pioneer
//! whose line the fuzzer damages, with radio frames (forged, replayed, or sound with
//! any fields) and times of its choosing. Invariants: no panic; every motion command
//! within the connected model's top speeds; whenever the Node is in a fault, the last
//! motion it commanded is a stop.
#![no_main]

use firmware::math::{Fx, Real};
use firmware::model::{P3AT_SH, P3DX_SH};
use firmware::node::{Controller, Node, NodeConfig, WorldPose};
use firmware::time::Instant;
use firmware::wire::{Command, Frame, Receiver};
use host_sim::arcos::{OdometryNoise, SimPioneer};
use host_sim::sim::SIM_KEY;
use libfuzzer_sys::fuzz_target;
use protocol::{Endpoint, Message, NeighbourState, Phase, PointMm};

/// Reads the fuzzer's bytes as a script.
struct Script<'a>(&'a [u8]);

impl Script<'_> {
    fn byte(&mut self) -> Option<u8> {
        let (&b, rest) = self.0.split_first()?;
        self.0 = rest;
        Some(b)
    }
    fn i16(&mut self) -> Option<i16> {
        Some(i16::from_le_bytes([self.byte()?, self.byte()?]))
    }
    fn take(&mut self, n: usize) -> &[u8] {
        let (a, b) = self.0.split_at(n.min(self.0.len()));
        self.0 = b;
        a
    }
}

/// Read the Node's bytes as the robot would, keeping the last VEL and RVEL commanded.
fn track(rx: &mut Receiver, mut bytes: &[u8], vel: &mut i32, rot: &mut i32) {
    while !bytes.is_empty() {
        let m = rx.feed(bytes);
        bytes = &bytes[m..];
        while let Some(f) = rx.poll() {
            let f = Frame::new_checked(f.as_bytes()).expect("whole frame");
            match Command::parse(&f) {
                Ok(Command::Vel { vel_mm_s }) => *vel = i32::from(vel_mm_s),
                Ok(Command::RotVel { rot_vel_deg_s }) => *rot = i32::from(rot_vel_deg_s),
                _ => {}
            }
        }
    }
}

fn run<R: Real>(cfg: NodeConfig, at: bool, mut s: Script<'_>) {
    let model = if at { &P3AT_SH } else { &P3DX_SH };
    let top_v = i32::from(model.limits.trans_vel_top_mm_s);
    let top_w = i32::from(model.limits.rot_vel_top_deg_s);
    let mut node = Node::<R>::new(cfg);
    let mut robot = SimPioneer::new(model, "fuzz", OdometryNoise::default(), 1);
    let mut peer = Endpoint::new(SIM_KEY, 2, 1);
    let mut rx = Receiver::new();
    let mut out = [0u8; 512];
    let (mut vel, mut rot) = (0i32, 0i32);
    let mut t = 0u64;
    let mut replay: Vec<u8> = Vec::new();
    while let Some(op) = s.byte() {
        let now = Instant::from_millis(t);
        match op % 8 {
            // The line to the robot: this step's bytes, the k-th damaged or dropped.
            0..=3 => {
                let n = node.poll_aria(now, &mut out);
                let mut to_robot = out[..n].to_vec();
                let k = usize::from(s.byte().unwrap_or(0));
                let flip = s.byte().unwrap_or(0);
                if op % 8 == 1 && k < to_robot.len() {
                    to_robot[k] ^= flip.max(1);
                }
                if op % 8 == 2 && k < to_robot.len() {
                    to_robot.remove(k);
                }
                // What the Node sent, as the robot would read it (before the damage).
                track(&mut rx, &out[..n], &mut vel, &mut rot);
                assert!(
                    vel.abs() <= top_v,
                    "VEL {vel} beyond the model's {top_v} mm/s"
                );
                assert!(
                    rot.abs() <= top_w,
                    "RVEL {rot} beyond the model's {top_w} °/s"
                );
                robot.receive(now, &to_robot);
                // 10 ms of the world.
                let (v, w) = robot.step(now, 0.01);
                robot.integrate_odometry(v, w, 0.01);
                for d in robot.sonar_due(now) {
                    let r = 300 + u16::from(s.byte().unwrap_or(200)) * 18;
                    robot.record_sonar(d, r);
                }
                robot.poll_sip(now);
                let mut from_robot = robot.take_output();
                if op % 8 == 3 && !from_robot.is_empty() {
                    let k = k % from_robot.len();
                    from_robot[k] ^= flip.max(1);
                }
                node.handle_aria(now, &from_robot);
                t += 10;
            }
            // Time jumps (a stall of the board, a late poll).
            4 => t += u64::from(s.byte().unwrap_or(0)) * 20,
            // A sound neighbour state with any fields, or the last one again (a replay).
            5 => {
                let pose_mm = PointMm {
                    x_mm: i32::from(s.i16().unwrap_or(0)) * 4,
                    y_mm: i32::from(s.i16().unwrap_or(0)) * 4,
                };
                let st = NeighbourState {
                    time_ms: t as u32,
                    pose_mm,
                    heading_mrad: s.i16().unwrap_or(0),
                    hand_mm: pose_mm,
                    vel_mm_s: s.i16().unwrap_or(0),
                    rot_vel_mrad_s: s.i16().unwrap_or(0),
                    phase: Phase::Driving,
                    goal_mm: None,
                };
                let mut buf = [0u8; 128];
                if (s.byte().unwrap_or(0) & 1 == 0 || replay.is_empty())
                    && let Ok(n) = peer.seal(&Message::NeighbourState(st), &mut buf)
                {
                    replay = buf[..n].to_vec();
                }
                node.handle_radio(now, &replay);
            }
            // Radio garbage.
            6 => {
                let n = usize::from(s.byte().unwrap_or(0));
                let bytes = s.take(n).to_vec();
                node.handle_radio(now, &bytes);
            }
            // Serial garbage from the robot's side.
            _ => {
                let n = usize::from(s.byte().unwrap_or(0) % 64);
                let bytes = s.take(n).to_vec();
                node.handle_aria(now, &bytes);
            }
        }
        // A full-size buffer: sealing never fails.
        while node.poll_radio(now, &mut out).expect("radio").is_some() {}
        if node.phase() == Phase::Fault {
            // The stop went out in the same call that entered the fault.
            let n = node.poll_aria(now, &mut out);
            track(&mut rx, &out[..n], &mut vel, &mut rot);
            robot.receive(now, &out[..n]);
            assert!(
                vel == 0 && rot == 0,
                "in fault {:?} the last command is VEL {vel}, RVEL {rot}",
                node.fault()
            );
        }
    }
}

fuzz_target!(|data: &[u8]| {
    let mut s = Script(data);
    let Some(mode) = s.byte() else {
        return;
    };
    let mut cfg = NodeConfig::new(1, WorldPose::default(), SIM_KEY);
    cfg.goal = Some(PointMm {
        x_mm: 3000,
        y_mm: 500,
    });
    cfg.controller = if mode & 1 == 0 {
        Controller::Nav
    } else {
        Controller::Paper
    };
    let at = mode & 2 != 0;
    if mode & 4 == 0 {
        run::<Fx>(cfg, at, s);
    } else {
        run::<f32>(cfg, at, s);
    }
});

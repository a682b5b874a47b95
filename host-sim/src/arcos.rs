//! A simulated Pioneer ARCOS controller that speaks the serial protocol byte for byte
//! (aria-protocol.md §4.2, §5, §6.3, §10.2). It never calls controller code: bytes in, bytes out.
//!
//! The world owns the true pose; this module owns what the controller owns: the
//! handshake, the CONFIG reply, SIPs every 100 ms, the 2 s watchdog, motors and sonar
//! switches, setpoints and their ramps, the limits, and odometry integrated from the
//! wheels (with optional noise and drift), kept apart from the true pose.

use firmware::model::RobotModel;
use firmware::odometry::normalize_4096;
use firmware::time::{Duration, Instant};
use firmware::wire::{
    Arg, Command, Config, Flags, Receiver, ServerPacket, Sip, SipTail, SonarReading, StallBumpers,
    Sync2Reply,
};

use crate::mobilesim::{self, Identity, LaserMount, LaserSettings, SimRequest};
use rand::Rng;
use rand_chacha::ChaCha8Rng;

/// Connection state of the simulated controller.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ServerState {
    /// Waiting for SYNC0.
    WaitSync0,
    /// SYNC0 echoed; waiting for SYNC1.
    WaitSync1,
    /// SYNC1 echoed; waiting for SYNC2.
    WaitSync2,
    /// SYNC2 answered; waiting for OPEN.
    Connected,
    /// Open: SIPs flow, commands are obeyed.
    Open,
}

/// Odometry error model.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OdometryNoise {
    /// Random scale error per update, fraction (MobileSim: 0.0075).
    pub random_frac: f64,
    /// Constant drift of the heading, rad per metre driven (a skid-steer AT pulls).
    pub drift_rad_per_m: f64,
}

impl Default for OdometryNoise {
    fn default() -> Self {
        OdometryNoise {
            random_frac: 0.0,
            drift_rad_per_m: 0.0,
        }
    }
}

/// Working values the client can change; they go back to defaults on disconnect.
#[derive(Debug, Clone, Copy, PartialEq)]
struct Working {
    vel_max: f64,
    rot_max: f64,
    accel: f64,
    decel: f64,
    rot_accel: f64,
    rot_decel: f64,
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Translate {
    Vel(f64),
    Move { remaining_m: f64 },
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Rotate {
    Vel(f64),
    Head { target_rad: f64 },
}

/// One simulated Pioneer controller.
///
/// `repr(C)` keeps the fields in this order: the ones every 10 ms step reads come first,
/// together in a few cache lines (a thousand robots' controllers do not fit the L1
/// cache, and each step visits them all); the buffers and the noise generator after.
#[derive(Debug, Clone)]
#[repr(C)]
pub struct SimPioneer {
    /// The model it simulates.
    pub model: &'static RobotModel,
    /// Velocities the wheels are driven at (ramped setpoints), m/s and rad/s.
    vel: f64,
    rot_vel: f64,
    /// What the wheels actually did over the last step (zero while stalled against
    /// something), m/s and rad/s: what the SIP reports, as a real controller's encoders.
    actual: (f64, f64),
    working: Working,
    /// The model's top speeds, m/s and rad/s ([`SimPioneer::tops_of`]).
    tops: (f64, f64),
    translate: Translate,
    rotate: Rotate,
    /// Independent-wheel targets (VEL2), m/s, when that family is active.
    wheels: Option<(f64, f64)>,
    /// Until when [`SimPioneer::step`] may return the velocities unchanged without working
    /// them out (None: work them out). Set by a step that found both at their targets in
    /// velocity mode; dropped by every packet (any command may change a target).
    steady_until: Option<Instant>,
    last_packet: Option<Instant>,
    next_sip: Instant,
    next_fire: Instant,
    /// Odometry in the controller's frame: x, y mm (f64), θ rad.
    odo: (f64, f64, f64),
    /// sin and cos of the last odometry mid-step heading.
    odo_trig: SinCos,
    noise: OdometryNoise,
    out: Vec<u8>,
    state: ServerState,
    motors: bool,
    sonar_on: bool,
    e_stop: bool,
    /// Blocked by contact during the last step.
    pub stalled: bool,
    /// Sonar discs fitted (16, or 8 for a front ring only).
    pub sonar_count: usize,
    fire_index: usize,
    pending_sonar: Vec<SonarReading>,
    /// Bit `n % 32` set: a reading of disc `n` may be in `pending_sonar` (clear: surely
    /// none is).
    pending_discs: u32,
    /// Bytes that did not form a valid packet.
    pub bad_frames: u32,
    /// Watchdog trips.
    pub watchdog_trips: u32,
    name: String,
    rx: Receiver,
    rng: ChaCha8Rng,
    /// How it introduces itself (and whether it answers simulator commands).
    identity: Identity,
    /// The laser fitted, if any: where it sits, and what the client set.
    laser: Option<(LaserMount, LaserSettings)>,
    /// Moved by SIM_SET_POSE since the last scan.
    laser_moved: bool,
    /// A SIMSTAT before every SIP (SIM_STAT 2).
    simstat_each_sip: bool,
    /// Simulator requests for the simulation to carry out.
    requests: Vec<SimRequest>,
    /// Each disc's latest range, mm (0: none yet), for the browser view.
    latest_sonar_mm: [u16; 16],
    /// The latest laser scan sent, mm.
    last_scan_mm: Vec<u16>,
}

/// SIP period.
pub const SIP_CYCLE: Duration = Duration::from_millis(100);
/// Watchdog.
pub const WATCHDOG: Duration = Duration::from_millis(2000);
/// One disc per array fires this often.
pub const SONAR_CYCLE: Duration = Duration::from_millis(40);
/// A heading command is done within this of its target (MobileSim's tolerance).
pub const HEAD_DONE_RAD: f64 = 0.0003;

impl SimPioneer {
    /// A controller for `model`, named `name`, seeded for its odometry noise.
    pub fn new(model: &'static RobotModel, name: &str, noise: OdometryNoise, seed: u64) -> Self {
        let mut s = SimPioneer {
            model,
            name: name.to_string(),
            state: ServerState::WaitSync0,
            rx: Receiver::new(),
            out: Vec::new(),
            working: Self::defaults(model),
            tops: Self::tops_of(model),
            motors: false,
            sonar_on: false,
            translate: Translate::Vel(0.0),
            rotate: Rotate::Vel(0.0),
            wheels: None,
            steady_until: None,
            e_stop: false,
            vel: 0.0,
            rot_vel: 0.0,
            actual: (0.0, 0.0),
            last_packet: None,
            next_sip: Instant::ZERO,
            odo: (0.0, 0.0, 0.0),
            odo_trig: SinCos::default(),
            noise,
            rng: rand::SeedableRng::seed_from_u64(seed),
            stalled: false,
            sonar_count: 16,
            next_fire: Instant::ZERO,
            fire_index: 0,
            pending_sonar: Vec::new(),
            pending_discs: 0,
            bad_frames: 0,
            watchdog_trips: 0,
            identity: Identity::Robot,
            laser: None,
            laser_moved: false,
            simstat_each_sip: false,
            requests: Vec::new(),
            latest_sonar_mm: [0; 16],
            last_scan_mm: Vec::new(),
        };
        s.reset_session();
        s
    }

    /// The model's working limits; the maximum speeds never above the top ones (as
    /// `SETV` and `SETRV` keep them), so a step need not cap them again.
    fn defaults(model: &RobotModel) -> Working {
        let l = model.limits;
        let (vtop, wtop) = Self::tops_of(model);
        Working {
            vel_max: (f64::from(l.trans_vel_max_mm_s) / 1000.0).min(vtop),
            rot_max: f64::from(l.rot_vel_max_deg_s).to_radians().min(wtop),
            accel: f64::from(l.trans_accel_mm_s2) / 1000.0,
            decel: f64::from(l.trans_decel_mm_s2) / 1000.0,
            rot_accel: f64::from(l.rot_accel_deg_s2).to_radians(),
            rot_decel: f64::from(l.rot_decel_deg_s2).to_radians(),
        }
    }

    fn reset_session(&mut self) {
        self.working = Self::defaults(self.model);
        self.motors = false;
        self.sonar_on = false;
        self.translate = Translate::Vel(0.0);
        self.rotate = Rotate::Vel(0.0);
        self.wheels = None;
        self.e_stop = false;
        self.pending_sonar.clear();
        self.pending_discs = 0;
        // The laser is off and SIMSTAT stopped at every session's start (MobileSim).
        if let Some((_, settings)) = &mut self.laser {
            *settings = LaserSettings::default();
        }
        self.simstat_each_sip = false;
    }

    /// Its name (CONFIG's name field; SYNC2's too as a robot).
    pub fn set_name(&mut self, name: &str) {
        self.name = name.to_string();
    }

    /// Introduce itself as `identity` from the next handshake on.
    pub fn set_identity(&mut self, identity: Identity) {
        self.identity = identity;
    }

    /// Fit (or remove) a laser at the model's mount; it stays off until a client turns it
    /// on (simulator identity only).
    pub fn fit_laser(&mut self, fitted: bool) {
        self.laser = fitted.then(|| (LaserMount::of(self.model), LaserSettings::default()));
    }

    /// The laser's mount and settings while it is on (a scan follows every SIP).
    pub fn laser_on(&self) -> Option<&(LaserMount, LaserSettings)> {
        self.laser.as_ref().filter(|(_, s)| s.mode != 0)
    }

    /// Append a complete scan (ranges in mm, reflectance bytes) after the SIP just sent.
    pub fn emit_scan(&mut self, ranges_mm: &[u16], reflect: &[u8]) {
        let Some((_, settings)) = self.laser else {
            return;
        };
        let odo = (
            round_as(self.odo.0, i16::MIN, i16::MAX),
            round_as(self.odo.1, i16::MIN, i16::MAX),
            round_as(self.odo.2.to_degrees(), i16::MIN, i16::MAX),
        );
        mobilesim::emit_scan(
            settings.mode,
            ranges_mm,
            reflect,
            odo,
            self.laser_moved,
            &mut self.out,
        );
        self.laser_moved = false;
        self.last_scan_mm.clear();
        self.last_scan_mm.extend_from_slice(ranges_mm);
    }

    /// Each sonar disc's latest range, mm (0 before its first reading).
    pub fn latest_sonar_mm(&self) -> &[u16; 16] {
        &self.latest_sonar_mm
    }

    /// The latest laser scan and its settings, while the laser is on.
    pub fn last_scan(&self) -> Option<(&LaserSettings, &[u16])> {
        let (_, settings) = self.laser_on()?;
        Some((settings, &self.last_scan_mm))
    }

    /// Does the client want a SIMSTAT before every SIP?
    pub fn simstat_each_sip(&self) -> bool {
        self.simstat_each_sip
    }

    /// Append a SIMSTAT packet with the true pose (m, m, rad).
    pub fn emit_simstat(&mut self, pose: (f64, f64, f64), timing: mobilesim::Timing) {
        mobilesim::emit_simstat(pose, timing, &mut self.out);
    }

    /// Are simulator requests waiting for the simulation?
    pub fn has_requests(&self) -> bool {
        !self.requests.is_empty()
    }

    /// Take the simulator requests that came since the last call.
    pub fn take_requests(&mut self) -> Vec<SimRequest> {
        std::mem::take(&mut self.requests)
    }

    /// The true pose was set from outside (SIM_SET_POSE): the next scan says so.
    pub fn mark_moved(&mut self) {
        self.laser_moved = true;
    }

    /// Odometry back to zero (SIM_RESET).
    pub fn reset_odometry(&mut self) {
        self.odo = (0.0, 0.0, 0.0);
    }

    /// Return the connection state.
    pub fn state(&self) -> ServerState {
        self.state
    }

    /// Return the velocities the wheels are driven at (m/s, rad/s).
    pub fn velocity(&self) -> (f64, f64) {
        (self.vel, self.rot_vel)
    }

    /// Return what the wheels did over the last step (m/s, rad/s): the driven velocities,
    /// or zero while the robot is stalled.
    pub fn actual_velocity(&self) -> (f64, f64) {
        self.actual
    }

    /// Bring the wheels to rest at once, as a robot found standing: a new client's session
    /// starts with the robot at rest, whatever the one before left it doing.
    pub fn halt(&mut self) {
        self.steady_until = None;
        self.vel = 0.0;
        self.rot_vel = 0.0;
        self.actual = (0.0, 0.0);
    }

    /// Return true when the motors are enabled.
    pub fn motors_enabled(&self) -> bool {
        self.motors
    }

    /// The client went away (a dropped socket): like CLOSE.
    pub fn disconnect(&mut self) {
        self.steady_until = None;
        self.state = ServerState::WaitSync0;
        self.reset_session();
        self.rx.clear();
    }

    /// Take bytes from the client.
    pub fn receive(&mut self, now: Instant, mut bytes: &[u8]) {
        let before = self.rx.stats().bad_frames;
        while !bytes.is_empty() {
            let n = self.rx.feed(bytes);
            bytes = &bytes[n..];
            while let Some(frame) = self.rx.poll() {
                // A copy on the stack, out of the receiver's borrow (no allocation per
                // command).
                let mut raw = [0u8; firmware::wire::MAX_PACKET_LEN];
                let n = frame.as_bytes().len();
                raw[..n].copy_from_slice(frame.as_bytes());
                self.on_packet(now, &raw[..n]);
            }
        }
        self.bad_frames += self.rx.stats().bad_frames - before;
    }

    /// Take the bytes to send to the client.
    pub fn take_output(&mut self) -> Vec<u8> {
        std::mem::take(&mut self.out)
    }

    /// Are there bytes to send to the client?
    pub fn has_output(&self) -> bool {
        !self.out.is_empty()
    }

    /// Take the bytes to send to the client into `buf` (cleared first), keeping `buf`'s
    /// old allocation for the next ones.
    pub fn swap_output(&mut self, buf: &mut Vec<u8>) {
        buf.clear();
        std::mem::swap(&mut self.out, buf);
    }

    fn emit(&mut self, pkt: ServerPacket<'_>) {
        let mut buf = [0u8; 256];
        if let Ok(n) = pkt.emit(&mut buf) {
            self.out.extend_from_slice(&buf[..n]);
        }
    }

    fn on_packet(&mut self, now: Instant, raw: &[u8]) {
        let (id, data) = (raw[3], &raw[4..raw.len() - 2]);
        let Ok(cmd) = Command::parse_parts(id, data) else {
            return;
        };
        self.steady_until = None;
        self.last_packet = Some(now);
        match self.state {
            ServerState::WaitSync0 | ServerState::WaitSync1 | ServerState::WaitSync2 => {
                let expect = match self.state {
                    ServerState::WaitSync0 => 0,
                    ServerState::WaitSync1 => 1,
                    _ => 2,
                };
                if id > 2 {
                    return; // not part of the handshake: ignored
                }
                if id != expect {
                    // ARCOS: an out-of-sequence SYNC starts again at SYNC0.
                    self.state = ServerState::WaitSync0;
                    if id != 0 {
                        return;
                    }
                }
                match id {
                    0 => {
                        self.emit(ServerPacket::SyncEcho(0));
                        self.state = ServerState::WaitSync1;
                    }
                    1 => {
                        self.emit(ServerPacket::SyncEcho(1));
                        self.state = ServerState::WaitSync2;
                    }
                    _ => {
                        let name = match self.identity {
                            Identity::Simulator => mobilesim::SIM_NAME.to_string(),
                            Identity::Robot => self.name.clone(),
                        };
                        self.emit(ServerPacket::Sync2(Sync2Reply {
                            name: &name,
                            class: "Pioneer",
                            subclass: self.model.subtype,
                        }));
                        self.state = ServerState::Connected;
                    }
                }
            }
            ServerState::Connected => match cmd {
                Command::Open(_) => {
                    self.state = ServerState::Open;
                    self.odo = (0.0, 0.0, 0.0);
                    self.motors = false;
                    self.sonar_on = true;
                    self.next_sip = now;
                    self.next_fire = now;
                }
                Command::Close(_) => self.disconnect(),
                _ => {}
            },
            ServerState::Open => self.on_command(cmd),
        }
    }

    fn tops_of(model: &RobotModel) -> (f64, f64) {
        let l = model.limits;
        (
            f64::from(l.trans_vel_top_mm_s) / 1000.0,
            f64::from(l.rot_vel_top_deg_s).to_radians(),
        )
    }

    fn on_command(&mut self, cmd: Command<'_>) {
        let (vtop, wtop) = self.tops;
        let l = self.model.limits;
        let acc_top = f64::from(l.trans_acc_top_mm_s2) / 1000.0;
        let rot_acc_top = f64::from(l.rot_acc_top_deg_s2).to_radians();
        match cmd {
            Command::Close(_) => self.disconnect(),
            Command::Config(_) => {
                let c = self.config_packet();
                let name = self.name.clone();
                let c = match self.identity {
                    Identity::Simulator => Config {
                        serial_number: mobilesim::SIM_SERIAL,
                        firmware_version: mobilesim::SIM_FIRMWARE,
                        ..c
                    },
                    Identity::Robot => c,
                };
                self.emit(ServerPacket::Config(Config { name: &name, ..c }));
            }
            Command::Enable(on) => self.motors = on,
            Command::Sonar { enable, .. } => self.sonar_on = enable,
            Command::SetMaxVel { vel_mm_s } => {
                self.working.vel_max = (f64::from(vel_mm_s.max(0)) / 1000.0).min(vtop)
            }
            Command::SetMaxRotVel { rot_vel_deg_s } => {
                self.working.rot_max = f64::from(rot_vel_deg_s.max(0)).to_radians().min(wtop)
            }
            Command::SetAccel { accel_mm_s2 } => {
                let a = (f64::from(accel_mm_s2.unsigned_abs()) / 1000.0).min(acc_top);
                if accel_mm_s2 >= 0 {
                    self.working.accel = a;
                } else {
                    self.working.decel = a;
                }
            }
            Command::SetRotAccel { accel_deg_s2 } => {
                let a = f64::from(accel_deg_s2.unsigned_abs())
                    .to_radians()
                    .min(rot_acc_top);
                if accel_deg_s2 >= 0 {
                    self.working.rot_accel = a;
                } else {
                    self.working.rot_decel = a;
                }
            }
            Command::Vel { vel_mm_s } => {
                self.wheels = None;
                self.e_stop = false;
                self.translate = Translate::Vel(f64::from(vel_mm_s) / 1000.0);
            }
            Command::RotVel { rot_vel_deg_s } | Command::Rotate { rot_vel_deg_s } => {
                self.wheels = None;
                self.e_stop = false;
                self.rotate = Rotate::Vel(f64::from(rot_vel_deg_s).to_radians());
            }
            Command::Move { dist_mm } => {
                self.wheels = None;
                self.translate = Translate::Move {
                    remaining_m: f64::from(dist_mm) / 1000.0,
                };
            }
            Command::Head { heading_deg } => {
                self.wheels = None;
                self.rotate = Rotate::Head {
                    target_rad: f64::from(heading_deg).to_radians(),
                };
            }
            Command::DeltaHead { delta_deg } => {
                self.wheels = None;
                self.rotate = Rotate::Head {
                    target_rad: self.odo.2 + f64::from(delta_deg).to_radians(),
                };
            }
            Command::Vel2 { left, right } => {
                let unit = f64::from(self.model.vel2_divisor_mm_s) / 1000.0;
                self.wheels = Some((f64::from(left) * unit, f64::from(right) * unit));
                self.e_stop = false;
            }
            Command::Stop => {
                self.wheels = None;
                self.translate = Translate::Vel(0.0);
                self.rotate = Rotate::Vel(0.0);
            }
            Command::EStop => {
                self.wheels = None;
                self.translate = Translate::Vel(0.0);
                self.rotate = Rotate::Vel(0.0);
                self.e_stop = true;
            }
            Command::SetOdometry => self.odo = (0.0, 0.0, 0.0),
            Command::Raw { id, data } if self.identity == Identity::Simulator => {
                self.simulator_command(id, data)
            }
            // PULSE and everything else only feed the watchdog.
            _ => {}
        }
    }

    /// A command only a simulator knows (docs/mobilesim.md): the laser's settings, or a
    /// request for the simulation. Malformed or unknown ones are ignored, as MobileSim
    /// ignores what it does not know.
    fn simulator_command(&mut self, id: u8, data: &[u8]) {
        use mobilesim::cmd;
        let int = || match Arg::parse(data) {
            Ok(Arg::Int(v)) => Some(v),
            Ok(Arg::None) => Some(0),
            _ => None,
        };
        match id {
            cmd::SIM_SET_POSE => {
                if let Some(r) = mobilesim::parse_set_pose(data) {
                    self.requests.push(r);
                }
            }
            cmd::SIM_RESET => self.requests.push(SimRequest::Reset),
            cmd::SIM_STAT => match int() {
                Some(1) => self.requests.push(SimRequest::StatOnce),
                Some(2) => self.simstat_each_sip = true,
                Some(_) => self.simstat_each_sip = false,
                None => {}
            },
            cmd::SIM_MESSAGE => {
                if let Ok(Arg::Str(text)) = Arg::parse(data) {
                    let text = &text[..text.len().min(128)];
                    let text = String::from_utf8_lossy(text).into_owned();
                    self.requests.push(SimRequest::Message(text));
                }
            }
            cmd::SIM_EXIT => {
                if let Some(code) = int() {
                    self.requests.push(SimRequest::Exit(code));
                }
            }
            _ => {
                if let (Some((_, settings)), Some(v)) = (&mut self.laser, int()) {
                    settings.command(id, v);
                }
            }
        }
    }

    /// The CONFIG packet this controller answers with (realistic, non-zero limits).
    pub fn config_packet(&self) -> Config<'static> {
        let l = self.model.limits;
        Config {
            robot_class: "Pioneer",
            subclass: self.model.subtype,
            serial_number: "HOSTSIM",
            rot_vel_top_deg_s: l.rot_vel_top_deg_s,
            trans_vel_top_mm_s: l.trans_vel_top_mm_s,
            rot_acc_top_deg_s2: l.rot_acc_top_deg_s2,
            trans_acc_top_mm_s2: l.trans_acc_top_mm_s2,
            pwm_max: 1000,
            name: "",
            sip_cycle_ms: 100,
            host_baud: 0,
            front_sonar: 1,
            rear_sonar: u8::from(self.sonar_count > 8),
            low_battery_dv: 110,
            rev_count: 16_570,
            watchdog_ms: 2000,
            stall_val: 200,
            stall_count_ms: 100,
            rot_vel_max_deg_s: (self.working.rot_max.to_degrees().round()) as u16,
            trans_vel_max_mm_s: (self.working.vel_max * 1000.0).round() as u16,
            rot_accel_deg_s2: self.working.rot_accel.to_degrees().round() as u16,
            rot_decel_deg_s2: self.working.rot_decel.to_degrees().round() as u16,
            trans_accel_mm_s2: (self.working.accel * 1000.0).round() as u16,
            trans_decel_mm_s2: (self.working.decel * 1000.0).round() as u16,
            sonar_cycle_ms: 40,
            auto_baud: 2,
            ticks_mm: 128,
            shutdown_volts_dv: 105,
            firmware_version: "HS.1",
            kinematics_delay_ms: 0,
            ..Config::default()
        }
    }

    /// Advance the controller's own clock: the watchdog, the ramps, the SIP timer. Returns
    /// the wheel motion to apply to the true pose over `dt_s`: (v m/s, ω rad/s).
    #[inline]
    pub fn step(&mut self, now: Instant, dt_s: f64) -> (f64, f64) {
        // Nothing has changed since a step that found both velocities at their targets,
        // and the watchdog has not come due: this step would find the same.
        if self.steady_until.is_some_and(|t| now <= t) {
            return (self.vel, self.rot_vel);
        }
        let open = self.state == ServerState::Open;
        // (Before a MOVE's bookkeeping below may end it.)
        let velocity_mode =
            matches!(self.translate, Translate::Vel(_)) && matches!(self.rotate, Rotate::Vel(_));
        let watchdog = open
            && self
                .last_packet
                .is_some_and(|t| now.saturating_since(t) > WATCHDOG);
        if watchdog && (self.vel != 0.0 || self.rot_vel != 0.0) && !self.e_stop {
            self.watchdog_trips += 1;
        }
        let (mut v_target, mut w_target) = if !open || !self.motors || watchdog {
            (0.0, 0.0)
        } else if let Some((l, r)) = self.wheels {
            let v = (l + r) / 2.0;
            let w = (r - l) / 2.0 * f64::from(self.model.diff_conv_ppm) / 1e6 * 1000.0;
            (v, w)
        } else {
            let v = match self.translate {
                Translate::Vel(v) => v,
                Translate::Move { remaining_m } => {
                    // As HEAD: the fastest that can still stop on the target, one step of
                    // ramp included.
                    let (a, dt) = (self.working.decel, dt_s);
                    let s = ((a * dt).powi(2) + 2.0 * a * remaining_m.abs()).sqrt() - a * dt;
                    s.min(self.working.vel_max) * remaining_m.signum()
                }
            };
            let w = match self.rotate {
                Rotate::Vel(w) => w,
                Rotate::Head { target_rad } => {
                    let err = wrap(target_rad - self.odo.2);
                    if err.abs() <= HEAD_DONE_RAD {
                        // Reached: the heading command is done (the rotation then ramps
                        // down to rest), as ARCOS and MobileSim end it.
                        self.rotate = Rotate::Vel(0.0);
                        0.0
                    } else {
                        // The fastest turn that can still stop on the target, one step of
                        // ramp included (|ω| dt + ω² / 2a ≤ |e|): without the step, the
                        // ramp lags the braking curve and overshoots.
                        let (a, dt) = (self.working.rot_decel, dt_s);
                        let s = ((a * dt).powi(2) + 2.0 * a * err.abs()).sqrt() - a * dt;
                        s.min(self.working.rot_max) * err.signum()
                    }
                }
            };
            (v, w)
        };
        // (Never above the tops: see `defaults`.)
        let (vmax, wmax) = (self.working.vel_max, self.working.rot_max);
        v_target = v_target.clamp(-vmax, vmax);
        w_target = w_target.clamp(-wmax, wmax);
        let l = self.model.limits;
        let (acc, dec) = if self.e_stop {
            let top = f64::from(l.trans_acc_top_mm_s2) / 1000.0;
            (top, top)
        } else {
            (self.working.accel, self.working.decel)
        };
        self.vel = ramp(self.vel, v_target, acc, dec, dt_s);
        let (racc, rdec) = if self.e_stop {
            let top = f64::from(l.rot_acc_top_deg_s2).to_radians();
            (top, top)
        } else {
            (self.working.rot_accel, self.working.rot_decel)
        };
        self.rot_vel = ramp(self.rot_vel, w_target, racc, rdec, dt_s);
        // Position-control bookkeeping.
        if let Translate::Move { remaining_m } = &mut self.translate {
            *remaining_m -= self.vel * dt_s;
            if remaining_m.abs() < 0.002 {
                self.translate = Translate::Vel(0.0);
            }
        }
        // At both targets (to the bit) in velocity mode: the next steps give the same
        // until a packet comes (it drops this) or, if open and not yet tripped, the
        // watchdog comes due (later than `last_packet + WATCHDOG`).
        let steady = velocity_mode
            && self.vel.to_bits() == v_target.to_bits()
            && self.rot_vel.to_bits() == w_target.to_bits();
        self.steady_until = steady.then(|| match self.last_packet {
            Some(t) if open && !watchdog => t + WATCHDOG,
            _ => Instant::from_millis(u64::MAX),
        });
        (self.vel, self.rot_vel)
    }

    /// Integrate odometry from what the wheels actually did over `dt_s` (the world
    /// passes the motion after contact handling: a blocked robot's wheels still turn a
    /// little less than commanded, as a stalled Pioneer's do not at all).
    #[inline]
    pub fn integrate_odometry(&mut self, v: f64, w: f64, dt_s: f64) {
        self.actual = (v, w);
        let mut ds = v * dt_s;
        let mut dth = w * dt_s;
        if self.noise.random_frac > 0.0 {
            let e = self.noise.random_frac;
            ds *= 1.0 + self.rng.gen_range(-e..=e);
            dth *= 1.0 + self.rng.gen_range(-e..=e);
        }
        dth += self.noise.drift_rad_per_m * ds.abs();
        let (x, y, th) = self.odo;
        let (sin_mid, cos_mid) = self.odo_trig.of(th + dth / 2.0);
        self.odo = (
            x + ds * 1000.0 * cos_mid,
            y + ds * 1000.0 * sin_mid,
            wrap(th + dth),
        );
    }

    /// Would [`SimPioneer::sonar_due`] have anything to do at `now`? (A cheap test to call
    /// every step; `sonar_due` itself returns a list.)
    #[inline]
    pub fn sonar_pending(&self, now: Instant) -> bool {
        !(now < self.next_fire && self.state == ServerState::Open && self.sonar_on)
    }

    /// Return the sonar discs due to fire at `now` (one per array every 40 ms). After a
    /// gap of more than eight cycles each disc is listed once: a second firing at the same
    /// pose would only replace the first reading. The disc numbers are `u8`s: the list is
    /// returned by value every few steps per robot.
    #[inline]
    pub fn sonar_due(&mut self, now: Instant) -> heapless::Vec<u8, 16> {
        let mut due = heapless::Vec::new();
        if !self.sonar_pending(now) {
            return due;
        }
        if self.state != ServerState::Open || !self.sonar_on {
            self.next_fire = now;
            return due;
        }
        while now >= self.next_fire {
            let disc = (self.fire_index % 8) as u8;
            if !due.contains(&disc) {
                let _ = due.push(disc);
                if self.sonar_count > 8 {
                    let _ = due.push(8 + disc);
                }
            }
            self.fire_index = (self.fire_index + 1) % 8;
            self.next_fire = self.next_fire + SONAR_CYCLE;
        }
        due
    }

    /// Record the range a disc measured (mm).
    pub fn record_sonar(&mut self, disc: u8, range_mm: u16) {
        // A second reading of the same disc in one SIP replaces the first (ARIA ignores
        // the first of two anyway). (Looked for only if there may be one.)
        let bit = 1u32 << (disc % 32);
        if self.pending_discs & bit != 0 {
            self.pending_sonar.retain(|r| r.number != disc);
        }
        self.pending_discs |= bit;
        if let Some(r) = self.latest_sonar_mm.get_mut(usize::from(disc)) {
            *r = range_mm;
        }
        self.pending_sonar.push(SonarReading {
            number: disc,
            range_mm,
        });
    }

    /// Emit a SIP if one is due; say whether it was. (Asked every step, due every tenth: the test is inline,
    /// the SIP is built out of line.)
    #[inline]
    pub fn poll_sip(&mut self, now: Instant) -> bool {
        let due = self.sip_due(now);
        if due {
            self.send_sip(now);
        }
        due
    }

    /// Would [`SimPioneer::poll_sip`] send a SIP at `now`?
    #[inline]
    pub fn sip_due(&self, now: Instant) -> bool {
        self.state == ServerState::Open && now >= self.next_sip
    }

    #[inline(never)]
    fn send_sip(&mut self, now: Instant) {
        self.next_sip = self.next_sip + SIP_CYCLE;
        if self.next_sip <= now {
            self.next_sip = now + SIP_CYCLE;
        }
        let conv = f64::from(self.model.dist_conv_um) / 1000.0;
        let to_units = |mm: f64| round_i64(mm / conv).rem_euclid(65536) as u16;
        // Wheel speeds from what the wheels did (zero while stalled), through DiffConv
        // (as MobileSim does): ω = (R−L)/2 × c.
        let (vel, rot_vel) = self.actual;
        let diff = rot_vel / (f64::from(self.model.diff_conv_ppm) / 1e6) / 1000.0;
        let left = round_as((vel - diff) * 1000.0, i16::MIN, i16::MAX);
        let right = round_as((vel + diff) * 1000.0, i16::MIN, i16::MAX);
        let mut sonar = heapless::Vec::new();
        for r in self.pending_sonar.drain(..) {
            let _ = sonar.push(r);
        }
        self.pending_discs = 0;
        let mut flags = 0u16;
        if self.motors {
            flags |= Flags::MOTORS;
        }
        if self.sonar_on {
            flags |= Flags::SONAR_ALL;
        }
        let moving = vel.abs() > 1e-4 || rot_vel.abs() > 1e-4;
        let th = normalize_4096(round_as(
            self.odo.2 / std::f64::consts::TAU * 4096.0,
            i32::MIN,
            i32::MAX,
        ));
        let sip = Sip {
            moving,
            xpos: to_units(self.odo.0),
            ypos: to_units(self.odo.1),
            thpos_4096: if th == 2048 { -2048 } else { th },
            left_vel_mm_s: left,
            right_vel_mm_s: right,
            battery_dv: 130,
            stall_bumpers: StallBumpers(if self.stalled {
                StallBumpers::BOTH_STALLED
            } else {
                0
            }),
            control: 0,
            flags: Flags(flags),
            compass_2deg: 0,
            sonar,
            tail: SipTail::mobilesim(
                130,
                round_as(rot_vel.to_degrees() * 10.0, i16::MIN, i16::MAX),
            ),
        };
        // (Emitted as it is, not moved into a `ServerPacket` first: a SIP is the size
        // of its 32 sonar slots.)
        let mut buf = [0u8; 256];
        if let Ok(n) = sip.emit(&mut buf) {
            self.out.extend_from_slice(&buf[..n]);
        }
    }
}

fn ramp(cur: f64, target: f64, acc: f64, dec: f64, dt: f64) -> f64 {
    // At the target (the common case): the rates are never negative, so the general case
    // below would give the target too.
    if cur == target {
        return target;
    }
    // Speeding up (away from zero) uses acc; slowing down uses dec.
    let speeding_up = target.abs() > cur.abs() && target.signum() * cur.signum() >= 0.0;
    let rate = if speeding_up { acc } else { dec } * dt;
    if (target - cur).abs() <= rate {
        target
    } else {
        cur + rate * (target - cur).signum()
    }
}

/// `sin_cos` of the last angle asked for, kept: a robot driving straight (or standing)
/// asks for the same heading step after step. The same numbers as calling `sin_cos`.
#[derive(Debug, Clone, Copy)]
pub struct SinCos {
    arg_bits: u64,
    sin: f64,
    cos: f64,
}

impl Default for SinCos {
    fn default() -> Self {
        // NaN's sine and cosine are NaN: a right answer for the one input that matches.
        SinCos {
            arg_bits: f64::NAN.to_bits(),
            sin: f64::NAN,
            cos: f64::NAN,
        }
    }
}

impl SinCos {
    /// (sin a, cos a).
    #[inline]
    pub fn of(&mut self, a: f64) -> (f64, f64) {
        // Bit for bit: −0.0 is not 0.0 here (its sine is −0.0).
        if a.to_bits() != self.arg_bits {
            (self.sin, self.cos) = a.sin_cos();
            self.arg_bits = a.to_bits();
        }
        (self.sin, self.cos)
    }
}

/// `x.round() as i64` (half away from zero, saturating, NaN to 0) without the call to
/// `round` that the x86-64 baseline makes of it (no SSE4.1): the truncation, corrected by
/// the fraction left. That fraction is exact wherever the truncation fits an `i64`
/// (`x − trunc x` is representable for every double); beyond, both saturate alike.
#[inline]
pub fn round_i64(x: f64) -> i64 {
    let t = x as i64;
    let frac = x - t as f64;
    if frac >= 0.5 {
        t.saturating_add(1)
    } else if frac <= -0.5 {
        t.saturating_sub(1)
    } else {
        t
    }
}

/// `x.round() as T` for an integer type `T` from `lo` to `hi`: [`round_i64`], saturated.
#[inline]
pub fn round_as<T: TryFrom<i64>>(x: f64, lo: T, hi: T) -> T {
    let v = round_i64(x);
    T::try_from(v).unwrap_or(if v < 0 { lo } else { hi })
}

/// Wrap an angle to (−π, π].
pub fn wrap(a: f64) -> f64 {
    let t = std::f64::consts::TAU;
    // `a % t` is `a` itself inside (−t, t): skip the division there.
    let mut a = if a.abs() < t { a } else { a % t };
    if a > std::f64::consts::PI {
        a -= t;
    } else if a <= -std::f64::consts::PI {
        a += t;
    }
    a
}

#[cfg(test)]
mod test {
    use super::*;

    /// A P3-DX controller after SYNC0, SYNC1, SYNC2 and OPEN, then `then`, all at time 0.
    fn opened(then: &[Command<'_>]) -> SimPioneer {
        let mut p = SimPioneer::new(&firmware::model::P3DX_SH, "t", OdometryNoise::default(), 1);
        let mut buf = [0u8; 64];
        let handshake = [
            Command::SYNC0,
            Command::SYNC1,
            Command::SYNC2,
            Command::Open(Some(1)),
        ];
        for cmd in handshake.iter().chain(then) {
            let n = cmd.emit(&mut buf).unwrap();
            p.receive(Instant::ZERO, &buf[..n]);
        }
        p
    }

    /// A disc read twice before a SIP goes out is in that SIP once, with the later range
    /// (after the readings between), and the next SIP starts afresh.
    #[test]
    fn a_disc_read_twice_is_in_the_sip_once_with_its_later_range() {
        use firmware::wire::{Receiver, ServerPacket};
        let mut p = opened(&[]);
        let sips = |p: &mut SimPioneer, at_ms: u64| {
            p.take_output();
            p.poll_sip(Instant::from_millis(at_ms));
            let mut rx = Receiver::new();
            rx.feed(&p.take_output());
            let frame = rx.poll().expect("a SIP");
            match ServerPacket::parse(&frame) {
                Ok(ServerPacket::Sip(sip)) => sip
                    .sonar
                    .iter()
                    .map(|r| (r.number, r.range_mm))
                    .collect::<Vec<_>>(),
                other => panic!("{other:?}"),
            }
        };
        sips(&mut p, 0);
        p.record_sonar(3, 1000);
        p.record_sonar(4, 2000);
        p.record_sonar(3, 1500);
        assert_eq!(sips(&mut p, 100), [(4, 2000), (3, 1500)]);
        p.record_sonar(3, 700);
        p.record_sonar(35, 900);
        assert_eq!(sips(&mut p, 200), [(3, 700), (35, 900)]);
    }

    /// HEAD 90 from rest: the heading gets there and the command ends with the robot at
    /// rest, within MobileSim's tolerance, not hunting about the target.
    #[test]
    fn head_ends_at_rest_on_its_target() {
        let mut p = opened(&[Command::Enable(true), Command::Head { heading_deg: 90 }]);
        let mut at_rest_ms = None;
        for step in 0..600u64 {
            let now = Instant::from_millis(step * 10);
            let (v, w) = p.step(now, 0.01);
            p.integrate_odometry(v, w, 0.01);
            if w == 0.0 && matches!(p.rotate, Rotate::Vel(_)) {
                at_rest_ms.get_or_insert(step * 10);
            }
        }
        let err_deg = (p.odo.2 - std::f64::consts::FRAC_PI_2).to_degrees();
        assert!(err_deg.abs() < 0.05, "{err_deg}° off");
        assert!(at_rest_ms.is_some_and(|t| t < 3000), "{at_rest_ms:?}");
    }

    /// MOVE 1000 from rest: the robot gets there and stops, within the 2 mm the command
    /// ends at, without driving past and back.
    #[test]
    fn move_ends_at_rest_on_its_target() {
        let mut p = opened(&[Command::Enable(true), Command::Move { dist_mm: 1000 }]);
        let mut farthest_mm: f64 = 0.0;
        let mut buf = [0u8; 16];
        for step in 0..1000u64 {
            let now = Instant::from_millis(step * 10);
            if step % 50 == 0 {
                // A PULSE every 500 ms, as ARIA keeps the watchdog fed.
                let n = Command::Pulse.emit(&mut buf).unwrap();
                p.receive(now, &buf[..n]);
            }
            let (v, w) = p.step(now, 0.01);
            p.integrate_odometry(v, w, 0.01);
            farthest_mm = farthest_mm.max(p.odo.0);
        }
        assert!((p.odo.0 - 1000.0).abs() <= 2.0, "{} mm", p.odo.0);
        assert!(farthest_mm <= 1002.0, "went to {farthest_mm} mm");
        assert_eq!(p.velocity(), (0.0, 0.0));
    }

    #[test]
    fn round_i64_is_round_as_i64() {
        let mut xs = vec![
            0.0,
            -0.0,
            0.5,
            -0.5,
            1.5,
            -1.5,
            2.5,
            0.49999999999999994,
            -0.49999999999999994,
            4503599627370495.5,
            -4503599627370495.5,
            4503599627370496.0,
            9007199254740993.0,
            9.223372036854775e18,
            9.3e18,
            -9.3e18,
            1e300,
            -1e300,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NAN,
            f64::MIN_POSITIVE,
            1e-310,
        ];
        let mut rng: rand_chacha::ChaCha8Rng = rand::SeedableRng::seed_from_u64(3);
        for _ in 0..200_000 {
            let e: i32 = rand::Rng::gen_range(&mut rng, -4..64);
            let m: f64 = rand::Rng::gen_range(&mut rng, -1.0..1.0);
            xs.push(m * 2f64.powi(e));
            // Halves and their neighbours.
            let h = f64::from(rand::Rng::gen_range(&mut rng, -70_000..70_000)) + 0.5;
            xs.extend([h, h.next_up(), h.next_down()]);
        }
        for x in xs {
            assert_eq!(round_i64(x), x.round() as i64, "{x:e}");
            assert_eq!(round_as(x, i16::MIN, i16::MAX), x.round() as i16, "{x:e}");
            assert_eq!(round_as(x, 0u16, u16::MAX), x.round() as u16, "{x:e}");
            assert_eq!(round_as(x, i32::MIN, i32::MAX), x.round() as i32, "{x:e}");
        }
    }

    #[test]
    fn ramp_at_its_target_is_the_general_step() {
        // The general step, without the shortcut for `cur == target`.
        let general = |cur: f64, target: f64, acc: f64, dec: f64, dt: f64| {
            let up = target.abs() > cur.abs() && target.signum() * cur.signum() >= 0.0;
            let rate = if up { acc } else { dec } * dt;
            if (target - cur).abs() <= rate {
                target
            } else {
                cur + rate * (target - cur).signum()
            }
        };
        let values = [0.0, -0.0, 0.3, -0.3, 1e-12, -2.5, 0.75];
        for &cur in &values {
            for &target in &values {
                for (acc, dec) in [(0.0, 0.0), (0.3, 0.5), (5.0, 0.0), (0.0, 2.0)] {
                    for dt in [0.01, 0.1] {
                        let (a, b) = (
                            ramp(cur, target, acc, dec, dt),
                            general(cur, target, acc, dec, dt),
                        );
                        assert_eq!(a.to_bits(), b.to_bits(), "{cur} {target} {acc} {dec} {dt}");
                    }
                }
            }
        }
    }

    #[test]
    fn a_steady_step_is_the_worked_out_step() {
        // Two controllers fed the same random commands at random times, with watchdog
        // gaps; the reference works every step out (its shortcut cleared before each).
        // Both must give the same velocities and odometry, bit for bit, every step.
        use rand::{Rng, SeedableRng};
        let send = |p: &mut SimPioneer, now: Instant, cmd: Command<'_>| {
            let mut buf = [0u8; 64];
            let n = cmd.emit(&mut buf).unwrap();
            p.receive(now, &buf[..n]);
        };
        let mut shortcuts = 0;
        for seed in 0..20u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let model = if seed % 2 == 0 {
                &firmware::model::P3DX_SH
            } else {
                &firmware::model::P3AT_SH
            };
            let new = || SimPioneer::new(model, "t", OdometryNoise::default(), seed);
            let (mut fast, mut reference) = (new(), new());
            let mut t_ms = 0u64;
            for step in 0..6_000 {
                let now = Instant::from_millis(t_ms);
                let mut cmds: Vec<Command<'static>> = Vec::new();
                if step == 5 {
                    cmds.extend([Command::SYNC0, Command::SYNC1, Command::SYNC2]);
                    cmds.extend([Command::Open(None), Command::Enable(true)]);
                } else if step > 5 && rng.gen_bool(0.08) {
                    let v = rng.gen_range(-900..900i16);
                    cmds.push(match rng.gen_range(0..13) {
                        0..=2 => Command::Vel { vel_mm_s: v },
                        3..=4 => Command::RotVel {
                            rot_vel_deg_s: v / 10,
                        },
                        5 => Command::Vel2 {
                            left: (v / 10) as i8,
                            right: (v / 12) as i8,
                        },
                        6 => Command::Head { heading_deg: v },
                        7 => Command::Move { dist_mm: v },
                        8 => Command::Stop,
                        9 => Command::EStop,
                        10 => Command::SetMaxVel { vel_mm_s: v.abs() },
                        11 => Command::SetAccel {
                            accel_mm_s2: v.abs(),
                        },
                        _ => Command::Enable(v > -600),
                    });
                }
                for c in cmds {
                    send(&mut fast, now, c);
                    send(&mut reference, now, c);
                }
                shortcuts += usize::from(fast.steady_until.is_some_and(|t| now <= t));
                reference.steady_until = None;
                let (a, b) = (fast.step(now, 0.01), reference.step(now, 0.01));
                assert_eq!(
                    (a.0.to_bits(), a.1.to_bits()),
                    (b.0.to_bits(), b.1.to_bits()),
                    "seed {seed} step {step}"
                );
                fast.integrate_odometry(a.0, a.1, 0.01);
                reference.integrate_odometry(b.0, b.1, 0.01);
                assert_eq!(fast.odo, reference.odo, "seed {seed} step {step}");
                assert_eq!(fast.watchdog_trips, reference.watchdog_trips);
                // Mostly 10 ms steps; now and then a silence past the watchdog.
                t_ms += if rng.gen_bool(0.002) { 2_500 } else { 10 };
            }
        }
        // The shortcut was taken in a good part of the steps (about a fifth here: the
        // commands come often, and MOVE and HEAD never take it).
        assert!(shortcuts > 20 * 6_000 / 10, "{shortcuts}");
    }

    #[test]
    fn sin_cos_memo_gives_sin_cos_bit_for_bit() {
        let mut memo = SinCos::default();
        for a in [
            0.0,
            0.0,
            -0.0,
            1.0,
            1.0,
            -3.0,
            f64::NAN,
            2.5,
            2.5,
            -0.0,
            0.0,
        ] {
            let (s, c) = memo.of(a);
            let (ws, wc) = a.sin_cos();
            assert_eq!(
                (s.to_bits(), c.to_bits()),
                (ws.to_bits(), wc.to_bits()),
                "{a}"
            );
        }
    }
}

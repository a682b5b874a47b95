//! The client side of an ARCOS connection, sans-IO (aria-protocol.md §4.3, §6.2, §10.1).
//!
//! [`Link`] is fed received bytes with [`Link::receive`] and asked for bytes to send with
//! [`Link::poll_transmit`]; both take the current time, and [`Link::poll_at`] says when to
//! call again. It never blocks, never reads a clock and never allocates.
//!
//! The connection follows ARIA's `asyncConnectHandler`:
//!
//! 1. **Flush** input for two cycles (200 ms).
//! 2. **SYNC0 → SYNC1 → SYNC2**, each waiting up to 1 s for any packet. A reply with the
//!    expected id advances; another id restarts at SYNC0; a SIP (the server is already
//!    open) gets a CLOSE, two cycles of draining and a restart; no reply counts a timeout,
//!    and from the 4th timeout on an OPEN goes out "to dislodge" (at once after a SYNC2
//!    timeout: the server may have answered and now wait for OPEN). More than 5
//!    timeouts, 10 restarts or 50 SYNCs give up.
//! 3. The SYNC2 reply's subtype selects the [`RobotModel`]; one cycle later **OPEN (int 1)**.
//! 4. **CONFIG 1**, repeated every 200 ms until a CONFIG packet arrives or 1 s has passed
//!    (with OPEN again while not a packet has come since OPEN: it may have been lost).
//!    Its limits replace the model's defaults (zero "Top" values, which would make ARIA
//!    refuse to move, are ignored).
//! 5. **Ready**: ENABLE 1, SONAR 1 (each optional), then SETV/SETA/SETRV/SETRA with the
//!    working limits.
//!
//! Commands are not acknowledged, so the link confirms ENABLE and SONAR in the SIP's
//! FLAGS and repeats them (every 500 ms at most) while the robot reports otherwise.
//!
//! While ready, VEL and RVEL go out when the application's setpoint changes and are
//! refreshed every 500 ms; if nothing else was sent for 500 ms a PULSE goes out, so the
//! robot's 2 s watchdog never fires. A setpoint the application has not renewed within
//! the command timeout is stale and becomes a stop: the link never keeps a robot driving
//! on its own (aria-protocol.md §9.1). No SIP for the SIP timeout means the server is lost: the link
//! reconnects from step 1, and after giving up it retries after the reconnect delay.

use heapless::{Deque, String};

use crate::model::{Limits, P3DX_SH, RobotModel};
use crate::odometry::{Odometry, Pose, delta15, normalize_4096};
use crate::time::{Duration, Instant};
use crate::wire::{
    Command, Config, Error, Flags, Receiver, ReceiverStats, ServerPacket, Sip, StallBumpers,
    packet_id,
};

/// Timing and behaviour of the link. The defaults are ARIA's where ARIA has one.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LinkConfig {
    /// ARIA's cycle time: the flush and drain periods are two cycles, OPEN goes out one
    /// cycle after the SYNC2 reply. 100 ms.
    pub cycle: Duration,
    /// How long to wait for the answer to each SYNC. 1000 ms.
    pub sync_timeout: Duration,
    /// Give up after more than this many SYNC timeouts. 5.
    pub max_sync_timeouts: u8,
    /// Give up after more than this many restarts at SYNC0. 10.
    pub max_sync_restarts: u8,
    /// Give up after more than this many SYNC packets. 50.
    pub max_sync_attempts: u8,
    /// Repeat CONFIG this often while waiting for the CONFIG packet. 200 ms.
    pub config_retry: Duration,
    /// Stop waiting for the CONFIG packet this long after OPEN. 1000 ms.
    pub config_wait: Duration,
    /// Re-send the motion setpoints, or a PULSE if nothing else went out, this often.
    /// 500 ms (ARIA's state reflection refresh), well inside the 2 s watchdog.
    pub keepalive: Duration,
    /// Declare the server lost after this long without a SIP. 2000 ms (ARIA uses 8 s;
    /// aria-protocol.md §10.1 calls 1–2 s saner). Stopping on stale data is the Node's job and much
    /// quicker; this only decides when to start the handshake again.
    pub sip_timeout: Duration,
    /// A motion setpoint not renewed for this long is stale and becomes a stop. 600 ms.
    pub command_timeout: Duration,
    /// After giving up, try again this much later; `None` stays failed. 1000 ms.
    pub reconnect_delay: Option<Duration>,
    /// Send ENABLE 1 when ready.
    pub enable_motors: bool,
    /// Send SONAR 1 when ready.
    pub enable_sonar: bool,
    /// The model assumed until SYNC2 names one, and when its subtype is unknown (the Node
    /// drives with the model SYNC2 names).
    pub fallback_model: &'static RobotModel,
    /// Serial links: the HOSTBAUD code the port runs at now (0 = 9600 … 4 = 115200), and
    /// the code to switch to after CONFIG (ARIA's SwitchToBaudRate, 2 = 38400 on a P3).
    /// `None` on TCP: no switch.
    pub baud: Option<(u8, u8)>,
}

impl Default for LinkConfig {
    fn default() -> Self {
        LinkConfig {
            cycle: Duration::from_millis(100),
            sync_timeout: Duration::from_millis(1000),
            max_sync_timeouts: 5,
            max_sync_restarts: 10,
            max_sync_attempts: 50,
            config_retry: Duration::from_millis(200),
            config_wait: Duration::from_millis(1000),
            keepalive: Duration::from_millis(500),
            sip_timeout: Duration::from_millis(2000),
            command_timeout: Duration::from_millis(600),
            reconnect_delay: Some(Duration::from_millis(1000)),
            enable_motors: true,
            enable_sonar: true,
            fallback_model: &P3DX_SH,
            baud: None,
        }
    }
}

/// The connection state.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum State {
    /// Not connected and not trying.
    Idle,
    /// Discarding input before the handshake, until the deadline.
    Flushing {
        /// End of the flush.
        until: Instant,
    },
    /// SYNC `step` (0, 1 or 2) was sent at `sent_at`; waiting for the reply.
    Syncing {
        /// Which SYNC is outstanding.
        step: u8,
        /// When it was sent.
        sent_at: Instant,
    },
    /// The server was already open: CLOSE was sent; discarding input until the deadline.
    Draining {
        /// End of the drain.
        until: Instant,
    },
    /// SYNC2 answered; OPEN goes out at `at`.
    Opening {
        /// When to send OPEN.
        at: Instant,
    },
    /// OPEN sent at `since`; CONFIG last requested at `requested`.
    Configuring {
        /// When OPEN was sent.
        since: Instant,
        /// When CONFIG was last sent.
        requested: Instant,
    },
    /// HOSTBAUD sent and the port switched: waiting up to 900 ms for any packet at the new
    /// rate, else switching back.
    SwitchingBaud {
        /// When HOSTBAUD went out and the port switched (`None`: still queued).
        since: Option<Instant>,
        /// The code to fall back to.
        old: u8,
    },
    /// Connected: SIPs flow and motion commands go out.
    Ready {
        /// When the link became ready.
        since: Instant,
    },
    /// Disconnecting: motors disabled, CLOSE goes out at `at`.
    Closing {
        /// When to send CLOSE.
        at: Instant,
    },
    /// The handshake gave up; a new attempt starts at `retry_at`, if any.
    Failed {
        /// When to try again.
        retry_at: Option<Instant>,
    },
}

impl core::fmt::Display for State {
    fn fmt(&self, f: &mut core::fmt::Formatter<'_>) -> core::fmt::Result {
        match self {
            State::Idle => f.write_str("idle"),
            State::Flushing { .. } => f.write_str("flushing"),
            State::Syncing { step, .. } => write!(f, "syncing {step}"),
            State::Draining { .. } => f.write_str("draining"),
            State::Opening { .. } => f.write_str("opening"),
            State::Configuring { .. } => f.write_str("configuring"),
            State::SwitchingBaud { .. } => f.write_str("switching baud"),
            State::Ready { .. } => f.write_str("ready"),
            State::Closing { .. } => f.write_str("closing"),
            State::Failed { .. } => f.write_str("failed"),
        }
    }
}

/// Something the application may want to react to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Event {
    /// The handshake completed and the link is ready.
    Connected,
    /// No SIP for the SIP timeout: reconnecting.
    Lost,
    /// The handshake gave up.
    GaveUp,
    /// The link closed on request.
    Closed,
    /// The board must set its serial port to this HOSTBAUD code now (0 = 9600,
    /// 1 = 19200, 2 = 38400, 3 = 57600, 4 = 115200): after the bytes already handed out.
    SetBaud(u8),
}

/// What the application wants the robot to do.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Motion {
    /// Translational velocity, mm/s, + forward.
    pub vel_mm_s: i16,
    /// Rotational velocity, °/s, + counter-clockwise.
    pub rot_vel_deg_s: i16,
}

impl Motion {
    /// Standing still.
    pub const STOP: Motion = Motion {
        vel_mm_s: 0,
        rot_vel_deg_s: 0,
    };

    /// From SI units in thousandths (mm/s and mrad/s): ARIA's VEL in whole mm/s, RVEL in
    /// whole °/s (mrad × 57.296, rounded half away from zero). VEL is held within
    /// ±32 000 mm/s and RVEL within ±2 120 °/s (37 rad/s, the most the product in 32
    /// bits holds), both far beyond any Pioneer's top speed.
    pub fn from_milli(vel_mm_s: i32, rot_vel_mrad_s: i32) -> Motion {
        let w_mdeg = rot_vel_mrad_s.clamp(-37_000, 37_000) * 57_296 / 1000;
        let rot = (w_mdeg + if w_mdeg >= 0 { 500 } else { -500 }) / 1000;
        Motion {
            vel_mm_s: vel_mm_s.clamp(-32_000, 32_000) as i16,
            rot_vel_deg_s: rot as i16,
        }
    }
}

/// The latest reading of one sonar disc.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SonarSlot {
    /// Range from the transducer face, mm (5000 and above means no echo).
    pub range_mm: u16,
    /// When the reading arrived; `None` if this disc never reported.
    pub at: Option<Instant>,
}

impl SonarSlot {
    /// Return the reading's age, if there is a reading.
    pub fn age(&self, now: Instant) -> Option<Duration> {
        self.at.map(|t| now.saturating_since(t))
    }

    /// Return the range if the reading is at most `max_age` old.
    pub fn fresh(&self, now: Instant, max_age: Duration) -> Option<u16> {
        match self.age(now) {
            Some(age) if age <= max_age => Some(self.range_mm),
            _ => None,
        }
    }
}

/// Everything the link knows about the robot.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RobotState {
    /// The model selected by the SYNC2 subtype.
    pub model: &'static RobotModel,
    /// The robot's name from the SYNC2 reply (truncated to 32 bytes).
    pub name: String<32>,
    /// Limits from the CONFIG packet, or the model's defaults.
    pub limits: Limits,
    /// True once a CONFIG packet has arrived on this connection.
    pub have_config: bool,
    /// The front sonar array is fitted (CONFIG FrontSonar; assumed without CONFIG).
    pub front_sonar: bool,
    /// The rear sonar array is fitted (CONFIG RearSonar; assumed without CONFIG).
    pub rear_sonar: bool,
    /// When the latest SIP arrived.
    pub last_sip: Option<Instant>,
    /// Pose in the odometry frame (starts at (0, 0, 0) on each connection, as in ARIA).
    pub pose: Pose,
    /// Translational velocity, mm/s: (left + right) / 2.
    pub vel_mm_s: i16,
    /// Rotational velocity, 0.1 °/s: ROTVEL when the SIP has it, else from the wheels.
    pub rot_vel_ddeg_s: i32,
    /// Left wheel velocity, mm/s.
    pub left_vel_mm_s: i16,
    /// Right wheel velocity, mm/s.
    pub right_vel_mm_s: i16,
    /// Battery voltage, 0.1 V (BATTERYX10 when present).
    pub battery_dv: u16,
    /// Stall and bumper bits.
    pub stall_bumpers: StallBumpers,
    /// FLAGS.
    pub flags: Flags,
    /// Id 0x33: the controller says the robot is moving.
    pub moving: bool,
    /// The 16 sonar discs.
    pub sonar: [SonarSlot; 16],
    /// The discs with a reading since [`Link::take_sonar_updated`] last took these bits
    /// (bit `n`: disc `n`).
    pub sonar_updated: u16,
}

impl RobotState {
    fn new(model: &'static RobotModel) -> Self {
        RobotState {
            model,
            name: String::new(),
            limits: model.limits,
            have_config: false,
            front_sonar: true,
            rear_sonar: true,
            last_sip: None,
            pose: Pose::default(),
            vel_mm_s: 0,
            rot_vel_ddeg_s: 0,
            left_vel_mm_s: 0,
            right_vel_mm_s: 0,
            battery_dv: 0,
            stall_bumpers: StallBumpers(0),
            flags: Flags(0),
            moving: false,
            sonar: [SonarSlot::default(); 16],
            sonar_updated: 0,
        }
    }

    /// Return the age of the latest SIP.
    pub fn sip_age(&self, now: Instant) -> Option<Duration> {
        self.last_sip.map(|t| now.saturating_since(t))
    }
}

/// Counters.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct LinkStats {
    /// The stream receiver's counters.
    pub rx: ReceiverStats,
    /// SIPs decoded.
    pub sips: u32,
    /// Packets with a valid checksum whose data did not parse.
    pub malformed: u32,
    /// Sonar readings for disc numbers the model does not have.
    pub bad_sonar_numbers: u32,
    /// Completed handshakes.
    pub connects: u32,
    /// Servers lost while ready.
    pub losses: u32,
    /// Handshakes given up.
    pub give_ups: u32,
    /// SYNC timeouts, all attempts together.
    pub sync_timeouts: u32,
    /// Commands dropped because the transmit queue was full.
    pub tx_overflows: u32,
    /// Checksum-valid SIPs dropped because their odometry moved farther than the robot
    /// can since the SIP before (ARIA's checksum, a sum of words, misses some pairs of
    /// damaged bytes).
    pub implausible_sips: u32,
    /// SIPs held back: more than one SIP cycle's move (after lost SIPs), not taken until
    /// the next SIP agrees with it.
    pub held_sips: u32,
}

/// How many commands can wait to be sent.
pub const TX_QUEUE_LEN: usize = 16;

/// The client connection. See the module documentation.
#[derive(Debug, Clone)]
pub struct Link {
    cfg: LinkConfig,
    state: State,
    rx: Receiver,
    tx: Deque<Command<'static>, TX_QUEUE_LEN>,
    events: Deque<Event, 4>,
    odometry: Odometry,
    robot: RobotState,
    stats: LinkStats,
    // Handshake counters of the current attempt.
    sync_timeouts: u8,
    sync_restarts: u8,
    sync_attempts: u8,
    // Motion.
    setpoint: Option<(Motion, Instant)>,
    sent_vel: Option<(i16, Instant)>,
    sent_rot_vel: Option<(i16, Instant)>,
    last_tx: Option<Instant>,
    /// Where the controller's odometry frame starts in the link's frame: zero on a fresh
    /// connection; after a reconnection, the pose at the moment the controller zeroed its
    /// odometry again (on OPEN), so the reported pose carries on where it was.
    origin: Pose,
    /// A SIP since the odometry's reference agreed with it (a move within the robot's
    /// limits): until one does, the reference itself may be the damaged SIP.
    reference_confirmed: bool,
    /// A SIP whose move was too large to take alone, waiting for the next to agree: its
    /// raw XPOS, YPOS, THPOS and when it came.
    held: Option<((u16, u16, i16), Instant)>,
    /// SIPs of an open old session let through while syncing, for a held move's sake.
    held_waits: u8,
    /// Reconnecting after a loss: SIPs from the still-open session keep the pose current.
    resuming: bool,
    /// Resuming, and an OPEN has gone out since the loss: a SIP may now come from a new
    /// session, whose odometry started again at zero, so none moves the pose any more
    /// (the robot stands: the controller's watchdog stopped it long before).
    dislodged: bool,
    /// The SIP whose FLAGS were last checked against what we asked for.
    confirmed_at: Option<Instant>,
    /// Do not repeat ENABLE / SONAR before this.
    repeat_at: Option<Instant>,
    /// Frames received when OPEN went out: none since, and the OPEN may have been lost.
    frames_at_open: u32,
}

impl Link {
    /// Make an idle link.
    pub fn new(cfg: LinkConfig) -> Self {
        Link {
            cfg,
            state: State::Idle,
            rx: Receiver::new(),
            tx: Deque::new(),
            events: Deque::new(),
            odometry: Odometry::new(),
            robot: RobotState::new(cfg.fallback_model),
            stats: LinkStats::default(),
            sync_timeouts: 0,
            sync_restarts: 0,
            sync_attempts: 0,
            setpoint: None,
            sent_vel: None,
            sent_rot_vel: None,
            last_tx: None,
            origin: Pose::default(),
            reference_confirmed: false,
            held: None,
            held_waits: 0,
            resuming: false,
            dislodged: false,
            confirmed_at: None,
            repeat_at: None,
            frames_at_open: 0,
        }
    }

    /// Return the configuration.
    pub const fn config(&self) -> &LinkConfig {
        &self.cfg
    }

    /// Return the state.
    pub const fn state(&self) -> State {
        self.state
    }

    /// Return true when connected and ready for motion commands.
    pub const fn is_ready(&self) -> bool {
        matches!(self.state, State::Ready { .. })
    }

    /// Return what the link knows about the robot.
    pub const fn robot(&self) -> &RobotState {
        &self.robot
    }

    /// Return the discs with a reading since the last call (bit `n`: disc `n`), and clear
    /// those bits: a reader that polls [`RobotState::sonar`] learns which slots to look at
    /// afresh, without comparing every slot with a copy of its own.
    pub fn take_sonar_updated(&mut self) -> u16 {
        core::mem::take(&mut self.robot.sonar_updated)
    }

    /// Return the counters.
    pub fn stats(&self) -> LinkStats {
        LinkStats {
            rx: self.rx.stats(),
            ..self.stats
        }
    }

    /// Return the next event, if any.
    pub fn take_event(&mut self) -> Option<Event> {
        self.events.pop_front()
    }

    /// Start connecting (from any state; an open connection starts over).
    pub fn connect(&mut self, now: Instant) {
        self.resuming = false;
        self.dislodged = false;
        self.origin = Pose::default();
        self.retry(now);
    }

    /// Try the handshake again after giving up. Unlike [`Self::connect`], a link that was
    /// resuming a lost session still is: the robot has not moved since its last SIP, so
    /// its pose carries on from there rather than starting again at zero.
    fn retry(&mut self, now: Instant) {
        self.sync_timeouts = 0;
        self.sync_restarts = 0;
        self.sync_attempts = 0;
        self.start_flush(now);
    }

    /// Disconnect as ARIA does: VEL 0, RVEL 0, ENABLE 0, then CLOSE 100 ms later.
    pub fn disconnect(&mut self, now: Instant) {
        match self.state {
            State::Ready { .. }
            | State::Configuring { .. }
            | State::SwitchingBaud { .. }
            | State::Opening { .. } => {
                self.tx.clear();
                self.queue(Command::Vel { vel_mm_s: 0 });
                self.queue(Command::RotVel { rot_vel_deg_s: 0 });
                self.queue(Command::Enable(false));
                self.set_state(State::Closing {
                    at: now + Duration::from_millis(100),
                });
            }
            State::Closing { .. } => {}
            _ => {
                self.tx.clear();
                self.set_state(State::Idle);
            }
        }
        self.setpoint = None;
    }

    /// Set the motion the robot should follow. Renew it more often than the command
    /// timeout, or the link commands a stop.
    pub fn set_motion(&mut self, now: Instant, motion: Motion) {
        self.setpoint = Some((motion, now));
    }

    /// Stop as fast as possible: E_STOP now, and the setpoint becomes a stop.
    pub fn emergency_stop(&mut self, now: Instant) {
        self.setpoint = Some((Motion::STOP, now));
        if self.is_ready() {
            self.queue_front(Command::EStop);
        }
    }

    /// Queue any other command (SAY, HEAD, MOVE, ...) for the next transmission. Returns
    /// the command back if the queue is full or the link is not ready.
    pub fn send(&mut self, cmd: Command<'static>) -> Result<(), Command<'static>> {
        if !self.is_ready() {
            return Err(cmd);
        }
        self.tx.push_back(cmd)
    }

    /// Feed received bytes (any chunking) at time `now`.
    pub fn receive(&mut self, now: Instant, mut bytes: &[u8]) {
        while !bytes.is_empty() {
            let n = self.rx.feed(bytes);
            bytes = bytes.get(n..).unwrap_or_default();
            while let Some(frame) = self.rx.poll() {
                // A SIP, ten a second, is decoded straight from the receiver into a value
                // of its own.
                let bytes = frame.as_bytes();
                let id = bytes.get(3).copied().unwrap_or_default();
                if id == packet_id::SIP_STOPPED || id == packet_id::SIP_MOVING {
                    let data = bytes
                        .get(4..bytes.len().saturating_sub(2))
                        .unwrap_or_default();
                    match Sip::parse_data(id, data) {
                        Ok(sip) => self.on_packet(now, ServerPacket::Sip(sip)),
                        Err(_) => self.on_malformed(now, id),
                    }
                    continue;
                }
                // Any other packet borrows its bytes, and the frame borrows the receiver:
                // copy them out of it first.
                let mut copy = [0u8; crate::wire::MAX_PACKET_LEN];
                let len = frame.as_bytes().len().min(copy.len());
                // (One copy of `len` bytes, not a loop byte by byte.)
                if let (Some(d), Some(s)) = (copy.get_mut(..len), frame.as_bytes().get(..len)) {
                    d.copy_from_slice(s);
                }
                let id = copy[3];
                // A frame from the receiver holds header, id and checksum (len >= 6).
                let data = copy.get(4..len.saturating_sub(2)).unwrap_or_default();
                match ServerPacket::parse_parts(id, data) {
                    Ok(packet) => self.on_packet(now, packet),
                    Err(_) => self.on_malformed(now, id),
                }
            }
        }
        self.advance(now);
    }

    /// A packet with id `id` that did not decode.
    fn on_malformed(&mut self, now: Instant, id: u8) {
        self.stats.malformed = self.stats.malformed.wrapping_add(1);
        // A SIP-like packet we could not decode still tells the handshake that the server
        // is open.
        if packet_id::is_sip_like(id) {
            self.on_packet(now, ServerPacket::Raw { id, data: &[] });
        }
    }

    /// Write the bytes to send now into `out`; return how many. Call it at least at
    /// [`Self::poll_at`]. Commands that do not fit wait for the next call.
    pub fn poll_transmit(&mut self, now: Instant, out: &mut [u8]) -> usize {
        self.advance(now);
        let mut len = 0;
        while let Some(cmd) = self.tx.front() {
            let Some(free) = out.get_mut(len..) else {
                break;
            };
            match cmd.emit(free) {
                Ok(n) => {
                    len += n;
                    self.tx.pop_front();
                }
                Err(Error::Exhausted) => break,
                Err(_) => {
                    // Cannot be sent at all (an oversized string): drop it.
                    self.tx.pop_front();
                    self.stats.tx_overflows = self.stats.tx_overflows.wrapping_add(1);
                }
            }
        }
        if len > 0 {
            self.last_tx = Some(now);
        }
        // HOSTBAUD has gone out at the old rate: now the port switches, and a PULSE at the
        // new rate asks for an answer (ARIA's sequence).
        if let State::SwitchingBaud { since: None, old } = self.state
            && self.tx.is_empty()
            && len > 0
            && let Some((to, _)) = self.cfg.baud
        {
            self.event(Event::SetBaud(to));
            self.queue(Command::Pulse);
            self.set_state(State::SwitchingBaud {
                since: Some(now),
                old,
            });
        }
        len
    }

    /// Return when the link next needs [`Self::poll_transmit`], if it waits for a time.
    // (Inline on 64-bit hosts only, as `Receiver::poll`.)
    #[cfg_attr(target_pointer_width = "64", inline)]
    pub fn poll_at(&self) -> Option<Instant> {
        if !self.tx.is_empty() {
            return Some(Instant::ZERO);
        }
        match self.state {
            State::Idle | State::Failed { retry_at: None } => None,
            State::Failed { retry_at: Some(t) } => Some(t),
            State::Flushing { until } | State::Draining { until } => Some(until),
            State::Syncing { sent_at, .. } => Some(sent_at + self.cfg.sync_timeout),
            State::Opening { at } | State::Closing { at } => Some(at),
            State::SwitchingBaud { since: None, .. } => Some(Instant::ZERO),
            State::SwitchingBaud { since: Some(t), .. } => Some(t + Duration::from_millis(900)),
            State::Configuring { since, requested } => {
                Some((requested + self.cfg.config_retry).min(since + self.cfg.config_wait))
            }
            State::Ready { since } => {
                let last_sip = self.robot.last_sip.unwrap_or(since).max(since);
                let mut t = last_sip + self.cfg.sip_timeout;
                let last_tx = self.last_tx.unwrap_or(since);
                t = t.min(last_tx + self.cfg.keepalive);
                for sent in [self.sent_vel, self.sent_rot_vel].into_iter().flatten() {
                    t = t.min(sent.1 + self.cfg.keepalive);
                }
                if let Some((_, at)) = self.setpoint {
                    t = t.min(at + self.cfg.command_timeout + Duration::from_millis(1));
                }
                Some(t)
            }
        }
    }

    // ----- internals -----

    fn set_state(&mut self, state: State) {
        if core::mem::discriminant(&state) != core::mem::discriminant(&self.state) {
            debug!("link: {} -> {}", self.state, state);
        }
        self.state = state;
    }

    fn event(&mut self, e: Event) {
        if self.events.is_full() {
            self.events.pop_front();
        }
        let _ = self.events.push_back(e);
    }

    fn queue(&mut self, cmd: Command<'static>) {
        if self.tx.push_back(cmd).is_err() {
            self.stats.tx_overflows = self.stats.tx_overflows.wrapping_add(1);
        }
    }

    fn queue_front(&mut self, cmd: Command<'static>) {
        if self.tx.is_full() {
            self.tx.pop_back();
            self.stats.tx_overflows = self.stats.tx_overflows.wrapping_add(1);
        }
        let _ = self.tx.push_front(cmd);
    }

    fn start_flush(&mut self, now: Instant) {
        self.rx.clear();
        self.tx.clear();
        if !self.resuming {
            self.odometry.reset();
            self.reference_confirmed = false;
            self.held = None;
            self.robot = RobotState::new(self.cfg.fallback_model);
        }
        self.sent_vel = None;
        self.sent_rot_vel = None;
        self.confirmed_at = None;
        self.repeat_at = None;
        self.set_state(State::Flushing {
            until: now + self.cfg.cycle + self.cfg.cycle,
        });
    }

    fn send_sync(&mut self, now: Instant, step: u8) {
        self.sync_attempts = self.sync_attempts.saturating_add(1);
        if self.sync_attempts > self.cfg.max_sync_attempts {
            return self.give_up(now);
        }
        self.queue(match step {
            0 => Command::SYNC0,
            1 => Command::SYNC1,
            _ => Command::SYNC2,
        });
        self.set_state(State::Syncing { step, sent_at: now });
    }

    fn restart_sync(&mut self, now: Instant) {
        self.sync_restarts = self.sync_restarts.saturating_add(1);
        if self.sync_restarts > self.cfg.max_sync_restarts {
            return self.give_up(now);
        }
        self.send_sync(now, 0);
    }

    fn drain_and_restart(&mut self, now: Instant, close: bool) {
        self.held_waits = 0;
        self.sync_restarts = self.sync_restarts.saturating_add(1);
        if self.sync_restarts > self.cfg.max_sync_restarts {
            return self.give_up(now);
        }
        if close {
            self.queue(Command::Close(Some(1)));
        }
        self.set_state(State::Draining {
            until: now + self.cfg.cycle + self.cfg.cycle,
        });
    }

    fn give_up(&mut self, now: Instant) {
        warn!("link: handshake gave up");
        self.stats.give_ups = self.stats.give_ups.wrapping_add(1);
        self.event(Event::GaveUp);
        self.tx.clear();
        self.set_state(State::Failed {
            retry_at: self.cfg.reconnect_delay.map(|d| now + d),
        });
    }

    fn become_ready(&mut self, now: Instant) {
        let l = self.robot.limits;
        if self.cfg.enable_motors {
            self.queue(Command::Enable(true));
        }
        if self.cfg.enable_sonar {
            self.queue(Command::Sonar {
                enable: true,
                array: 0,
            });
        }
        let clamp = |v: u16| v.min(i16::MAX as u16) as i16;
        self.queue(Command::SetMaxVel {
            vel_mm_s: clamp(l.trans_vel_max_mm_s),
        });
        self.queue(Command::SetAccel {
            accel_mm_s2: clamp(l.trans_accel_mm_s2),
        });
        self.queue(Command::SetAccel {
            accel_mm_s2: -clamp(l.trans_decel_mm_s2),
        });
        self.queue(Command::SetMaxRotVel {
            rot_vel_deg_s: clamp(l.rot_vel_max_deg_s),
        });
        self.queue(Command::SetRotAccel {
            accel_deg_s2: clamp(l.rot_accel_deg_s2),
        });
        self.queue(Command::SetRotAccel {
            accel_deg_s2: -clamp(l.rot_decel_deg_s2),
        });
        // The first SIPs may predate ENABLE and SONAR; check their effect a cycle later.
        self.repeat_at = Some(now + self.cfg.keepalive);
        self.stats.connects = self.stats.connects.wrapping_add(1);
        self.event(Event::Connected);
        info!("link: connected");
        self.set_state(State::Ready { since: now });
    }

    fn apply_config(&mut self, c: &Config<'_>) {
        let l = &mut self.robot.limits;
        let keep = |new: u16, old: u16| if new == 0 { old } else { new };
        l.trans_vel_top_mm_s = keep(c.trans_vel_top_mm_s, l.trans_vel_top_mm_s);
        l.rot_vel_top_deg_s = keep(c.rot_vel_top_deg_s, l.rot_vel_top_deg_s);
        l.trans_acc_top_mm_s2 = keep(c.trans_acc_top_mm_s2, l.trans_acc_top_mm_s2);
        l.rot_acc_top_deg_s2 = keep(c.rot_acc_top_deg_s2, l.rot_acc_top_deg_s2);
        let cap = |v: u16, old: u16, top: u16| keep(v, old).min(top);
        l.trans_vel_max_mm_s = cap(
            c.trans_vel_max_mm_s,
            l.trans_vel_max_mm_s,
            l.trans_vel_top_mm_s,
        );
        l.rot_vel_max_deg_s = cap(
            c.rot_vel_max_deg_s,
            l.rot_vel_max_deg_s,
            l.rot_vel_top_deg_s,
        );
        l.trans_accel_mm_s2 = cap(
            c.trans_accel_mm_s2,
            l.trans_accel_mm_s2,
            l.trans_acc_top_mm_s2,
        );
        l.trans_decel_mm_s2 = cap(
            c.trans_decel_mm_s2,
            l.trans_decel_mm_s2,
            l.trans_acc_top_mm_s2,
        );
        l.rot_accel_deg_s2 = cap(c.rot_accel_deg_s2, l.rot_accel_deg_s2, l.rot_acc_top_deg_s2);
        l.rot_decel_deg_s2 = cap(c.rot_decel_deg_s2, l.rot_decel_deg_s2, l.rot_acc_top_deg_s2);
        self.robot.front_sonar = c.front_sonar != 0;
        self.robot.rear_sonar = c.rear_sonar != 0;
        self.robot.have_config = true;
    }

    fn on_sip(&mut self, now: Instant, sip: &Sip) {
        let raw = (sip.xpos, sip.ypos, sip.thpos_4096);
        let mut delta = self.odometry.delta(raw.0, raw.1, raw.2);
        let since_ms = |t: Instant| now.saturating_since(t).as_millis().min(10_000) as u32;
        let cycle_ms = self.cfg.cycle.as_millis().min(10_000) as u32;
        match (delta, self.robot.last_sip) {
            (Some(d), Some(last)) if !self.within(d, since_ms(last)) => {
                self.stats.implausible_sips = self.stats.implausible_sips.wrapping_add(1);
                self.held = None;
                if self.reference_confirmed {
                    // A damaged SIP (its checksum held by chance): dropped whole.
                    return;
                }
                // The session's reference and this SIP disagree, and no SIP has yet
                // agreed with the reference: it may be the damaged one (a checksum-valid
                // SIP 1.024 m off would otherwise offset every pose after it). Take this
                // SIP as the reference instead, with no move: the robot stands at a
                // (re)connection.
                self.odometry.reset();
                delta = None;
            }
            (Some(d), Some(_)) if !self.within(d, cycle_ms) => {
                // More than one SIP cycle's move, after SIPs were lost: plausible over the
                // gap, but so is a damaged SIP's. Believed only once the next SIP agrees
                // with this one (two damaged SIPs that agree do not happen).
                let agrees = self.held.is_some_and(|(h, at)| {
                    let step = (
                        delta15(raw.0, h.0),
                        delta15(raw.1, h.1),
                        i32::from(normalize_4096(i32::from(raw.2) - i32::from(h.2))),
                    );
                    self.within(step, since_ms(at))
                });
                if !agrees {
                    self.held = Some((raw, now));
                    self.stats.held_sips = self.stats.held_sips.wrapping_add(1);
                    return;
                }
                self.reference_confirmed = true;
            }
            (Some(_), _) => self.reference_confirmed = true,
            (None, _) => {}
        }
        self.held = None;
        self.stats.sips = self.stats.sips.wrapping_add(1);
        let r = &mut self.robot;
        self.odometry
            .apply(delta, sip.xpos, sip.ypos, sip.thpos_4096);
        r.pose = compose(&self.origin, &self.odometry.pose(r.model));
        r.last_sip = Some(now);
        r.left_vel_mm_s = sip.left_vel_mm_s;
        r.right_vel_mm_s = sip.right_vel_mm_s;
        r.vel_mm_s = ((i32::from(sip.left_vel_mm_s) + i32::from(sip.right_vel_mm_s)) / 2) as i16;
        r.rot_vel_ddeg_s = match sip.tail.rot_vel_ddeg_s {
            Some(v) => i32::from(v),
            None => r
                .model
                .wheel_rot_vel_ddeg_s(sip.left_vel_mm_s, sip.right_vel_mm_s),
        };
        r.battery_dv = sip.tail.battery_x10_dv.unwrap_or(u16::from(sip.battery_dv));
        r.stall_bumpers = sip.stall_bumpers;
        r.flags = sip.flags;
        r.moving = sip.moving;
        for s in &sip.sonar {
            match r.sonar.get_mut(usize::from(s.number)) {
                Some(slot) => {
                    *slot = SonarSlot {
                        range_mm: s.range_mm,
                        at: Some(now),
                    };
                    r.sonar_updated |= 1 << (s.number & 15);
                }
                None => self.stats.bad_sonar_numbers = self.stats.bad_sonar_numbers.wrapping_add(1),
            }
        }
    }

    // (Inline on 64-bit hosts only, as `Receiver::poll`.)
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn on_packet(&mut self, now: Instant, packet: ServerPacket<'_>) {
        let session_open = matches!(
            self.state,
            State::Configuring { .. } | State::SwitchingBaud { .. } | State::Ready { .. }
        );
        let old_session = self.resuming
            && !self.dislodged
            && matches!(
                self.state,
                State::Flushing { .. } | State::Syncing { .. } | State::Draining { .. }
            );
        if let ServerPacket::Sip(sip) = &packet
            && (session_open || old_session)
        {
            self.on_sip(now, sip);
        }
        match self.state {
            State::Syncing { step, .. } => {
                let id = packet.id();
                if packet_id::is_sip_like(id) {
                    // The server is already open: close it and start again. But a move
                    // the old session's SIP made (the robot went on after the line was
                    // lost) waits for the next SIP to confirm it first: closing now would
                    // leave the pose where the last SIP taken had it.
                    if self.held.is_some() && self.held_waits < MAX_HELD_WAITS {
                        self.held_waits += 1;
                    } else {
                        self.drain_and_restart(now, true);
                    }
                } else if id == packet_id::RESET {
                    self.drain_and_restart(now, false);
                } else if id != step {
                    self.restart_sync(now);
                } else if step < 2 {
                    self.send_sync(now, step + 1);
                } else if let ServerPacket::Sync2(reply) = packet {
                    self.robot.model =
                        RobotModel::from_subtype(reply.subclass).unwrap_or(self.cfg.fallback_model);
                    self.robot.limits = self.robot.model.limits;
                    self.robot.name.clear();
                    for c in reply.name.chars() {
                        if self.robot.name.push(c).is_err() {
                            break;
                        }
                    }
                    self.set_state(State::Opening {
                        at: now + self.cfg.cycle,
                    });
                } else {
                    // Id 2 whose strings did not parse.
                    self.restart_sync(now);
                }
            }
            State::Configuring { .. } => {
                if let ServerPacket::Config(c) = packet {
                    self.apply_config(&c);
                    match self.cfg.baud {
                        // ARIA switches only if the robot says it can (AUTOBAUD 2).
                        Some((cur, to)) if c.auto_baud == 2 && to > cur => {
                            self.tx.clear();
                            self.queue(Command::HostBaud(to));
                            self.cfg.baud = Some((to, to));
                            self.set_state(State::SwitchingBaud {
                                since: None,
                                old: cur,
                            });
                        }
                        _ => self.become_ready(now),
                    }
                }
            }
            // Any packet at the new rate confirms the switch.
            State::SwitchingBaud { since: Some(_), .. } => self.become_ready(now),
            _ => {}
        }
    }

    /// Run the timers.
    // (Inline on 64-bit hosts only, as `Receiver::poll`.)
    #[cfg_attr(target_pointer_width = "64", inline)]
    fn advance(&mut self, now: Instant) {
        match self.state {
            State::Idle | State::Failed { retry_at: None } => {}
            State::Failed { retry_at: Some(t) } => {
                if now >= t {
                    self.retry(now);
                }
            }
            State::Flushing { until } | State::Draining { until } => {
                if now >= until {
                    self.rx.clear();
                    self.send_sync(now, 0);
                }
            }
            State::Syncing { sent_at, step } => {
                if now.saturating_since(sent_at) >= self.cfg.sync_timeout {
                    self.sync_timeouts = self.sync_timeouts.saturating_add(1);
                    self.stats.sync_timeouts = self.stats.sync_timeouts.wrapping_add(1);
                    if self.sync_timeouts > self.cfg.max_sync_timeouts {
                        self.give_up(now);
                    } else {
                        // ARIA sends OPEN after the 4th timeout "to dislodge". We do
                        // also at once when SYNC2 went unanswered: on a noisy line its
                        // long reply is the packet most often lost, and the server then
                        // waits for OPEN, deaf to SYNC0. Opened, it answers with SIPs,
                        // which close it and start the handshake again.
                        if self.sync_timeouts >= 4 || step == 2 {
                            self.queue(Command::Open(Some(1)));
                            self.dislodged = self.resuming;
                        }
                        self.send_sync(now, 0);
                    }
                }
            }
            State::Opening { at } => {
                if now >= at {
                    // OPEN zeroes the controller's odometry: carry the pose on from here.
                    if self.resuming {
                        self.origin = self.robot.pose;
                        self.resuming = false;
                        self.dislodged = false;
                    }
                    self.odometry.reset();
                    self.reference_confirmed = false;
                    self.held = None;
                    self.queue(Command::Open(Some(1)));
                    self.queue(Command::Config(Some(1)));
                    self.frames_at_open = self.rx.stats().frames;
                    self.set_state(State::Configuring {
                        since: now,
                        requested: now,
                    });
                }
            }
            State::Configuring { since, requested } => {
                if now.saturating_since(since) >= self.cfg.config_wait {
                    self.become_ready(now);
                } else if now.saturating_since(requested) >= self.cfg.config_retry {
                    // Not a packet since OPEN (no SIP, no CONFIG): the OPEN may have
                    // been lost on the line, and a server not open ignores CONFIG.
                    // Again with it (an open server ignores a second OPEN).
                    if self.rx.stats().frames == self.frames_at_open {
                        self.queue(Command::Open(Some(1)));
                    }
                    self.queue(Command::Config(Some(1)));
                    self.set_state(State::Configuring {
                        since,
                        requested: now,
                    });
                }
            }
            State::SwitchingBaud { since: None, .. } => {}
            State::SwitchingBaud {
                since: Some(since),
                old,
            } => {
                if now.saturating_since(since) >= Duration::from_millis(900) {
                    // Nothing at the new rate: back to the old one, as ARIA does.
                    warn!("link: no answer at the new baud rate, switching back");
                    self.event(Event::SetBaud(old));
                    if let Some((_, to)) = self.cfg.baud {
                        self.cfg.baud = Some((old, to.min(old)));
                    }
                    self.become_ready(now);
                }
            }
            State::Closing { at } => {
                if now >= at {
                    self.queue(Command::Close(Some(1)));
                    self.event(Event::Closed);
                    self.set_state(State::Idle);
                }
            }
            State::Ready { since } => self.advance_ready(now, since),
        }
    }

    fn advance_ready(&mut self, now: Instant, since: Instant) {
        let last_sip = self.robot.last_sip.unwrap_or(since).max(since);
        if now.saturating_since(last_sip) >= self.cfg.sip_timeout {
            warn!("link: no SIP, server lost");
            self.stats.losses = self.stats.losses.wrapping_add(1);
            self.event(Event::Lost);
            self.setpoint = None;
            self.sync_timeouts = 0;
            self.sync_restarts = 0;
            self.sync_attempts = 0;
            self.resuming = true;
            self.dislodged = false;
            self.start_flush(now);
            // A stop first, in case the controller still listens (a board that stalled
            // past the timeout, a line that came back): its last command must not go on
            // while the link resyncs.
            self.queue(Command::Vel { vel_mm_s: 0 });
            self.queue(Command::RotVel { rot_vel_deg_s: 0 });
            return;
        }
        if let Some((motion, at)) = self.setpoint {
            let m = if now.saturating_since(at) > self.cfg.command_timeout {
                Motion::STOP
            } else {
                motion
            };
            let keepalive = self.cfg.keepalive;
            // A stop goes out again every cycle until a SIP newer than it shows the
            // wheels at rest: a stop lost on a bad line would otherwise leave the robot
            // driving on at its last speed until the keepalive.
            let at_rest = self.robot.left_vel_mm_s == 0 && self.robot.right_vel_mm_s == 0;
            let last_sip = self.robot.last_sip;
            let stop_unconfirmed = |t: Instant| !(at_rest && last_sip.is_some_and(|s| s > t));
            let cycle = self.cfg.cycle;
            let stopping = m == Motion::STOP;
            let due = |sent: Option<(i16, Instant)>, want: i16| match sent {
                Some((v, t)) => {
                    v != want
                        || now.saturating_since(t) >= keepalive
                        || (stopping && now.saturating_since(t) >= cycle && stop_unconfirmed(t))
                }
                None => true,
            };
            if due(self.sent_vel, m.vel_mm_s) {
                self.queue(Command::Vel {
                    vel_mm_s: m.vel_mm_s,
                });
                self.sent_vel = Some((m.vel_mm_s, now));
            }
            if due(self.sent_rot_vel, m.rot_vel_deg_s) {
                self.queue(Command::RotVel {
                    rot_vel_deg_s: m.rot_vel_deg_s,
                });
                self.sent_rot_vel = Some((m.rot_vel_deg_s, now));
            }
        }
        // Commands have no acknowledgement: confirm ENABLE and SONAR in the SIP's FLAGS
        // and repeat them while the robot says otherwise (a lost or corrupted packet).
        if self.robot.last_sip.is_some()
            && self.robot.last_sip != self.confirmed_at
            && self.repeat_at.is_none_or(|t| now >= t)
        {
            self.confirmed_at = self.robot.last_sip;
            let f = self.robot.flags;
            let mut repeated = false;
            if self.cfg.enable_motors && !f.motors_enabled() && !f.estop_pressed() {
                self.queue(Command::Enable(true));
                repeated = true;
            }
            if self.cfg.enable_sonar && !f.sonar_enabled() {
                self.queue(Command::Sonar {
                    enable: true,
                    array: 0,
                });
                repeated = true;
            }
            if repeated {
                self.repeat_at = Some(now + self.cfg.keepalive);
            }
        }
        let last_tx = self.last_tx.unwrap_or(since).max(since);
        if self.tx.is_empty() && now.saturating_since(last_tx) >= self.cfg.keepalive {
            self.queue(Command::Pulse);
        }
    }
}

impl Link {
    /// Could the robot have moved as an odometry change (from [`Odometry::delta`]) says
    /// in `dt_ms`: no farther than at its top speeds, with some slack? A damaged SIP that
    /// passed the checksum fails this (a flipped bit in XPOS's high byte moves it 4 m and
    /// more, and the 15-bit unwrapping can turn the jump and its return into a lasting
    /// 32.768 m), and is dropped whole: its other fields are as suspect.
    fn within(&self, (dx, dy, dth): (i32, i32, i32), dt_ms: u32) -> bool {
        // (Capped: after 10 s anything within the 15-bit counters' reach would pass; a
        // move that large is believed only once a second SIP agrees, see `on_sip`.)
        let dt_ms = dt_ms.min(10_000);
        let l = &self.robot.limits;
        // Compared as products in 32 bits (no division and no 64-bit multiply, library
        // calls on the M0): units × µm per unit against µm, and 4096ths × 22 500 against
        // °/s × ms × 256 (4096ths × 360 000 ≤ °/s × ms × 4096, over 16). The bounds keep
        // every product under 2^32: |Δ| < 2^15 units, a factor and a top speed of 16 bits,
        // 10 s, and no controller turning faster than 1 600 °/s.
        let reach_um = u32::from(l.trans_vel_top_mm_s) * dt_ms + PLAUSIBLE_SLACK_MM * 1000;
        let um_per_unit = self.robot.model.dist_conv_um.min(65_535);
        let turn =
            u32::from(l.rot_vel_top_deg_s.min(1600)) * dt_ms * 256 + PLAUSIBLE_SLACK_TH * 22_500;
        dx.unsigned_abs() * um_per_unit <= reach_um
            && dy.unsigned_abs() * um_per_unit <= reach_um
            && dth.unsigned_abs() * 22_500 <= turn
    }
}

/// SIPs of an open old session that syncing lets through before it closes the session,
/// for a move held back to be confirmed.
const MAX_HELD_WAITS: u8 = 3;

/// Slack over the top speed for a SIP's move: 100 mm, and 5° (57 4096ths of a turn).
const PLAUSIBLE_SLACK_MM: u32 = 100;
const PLAUSIBLE_SLACK_TH: u32 = 57;

/// `b` expressed in the frame whose origin is `a` (positions rotated by a's heading).
fn compose(a: &Pose, b: &Pose) -> Pose {
    use crate::math::{Fx, Real};
    if a.th_4096 == 0 {
        return Pose {
            x_mm: a.x_mm.saturating_add(b.x_mm),
            y_mm: a.y_mm.saturating_add(b.y_mm),
            th_4096: normalize_4096(i32::from(b.th_4096)),
        };
    }
    let round = |um: i32| (i64::from(um) + if um >= 0 { 500 } else { -500 }) / 1000;
    let th = Fx::from_int(i32::from(a.th_4096)) * Fx::PI / Fx::from_int(2048);
    let (c, s) = (th.cos(), th.sin());
    let (bx, by) = (Fx::from_int(b.x_mm), Fx::from_int(b.y_mm));
    // Fx holds ±32767: compose in metres-scale units (mm / 1000) for range.
    let k = Fx::from_int(1000);
    let (bx, by) = (bx / k, by / k);
    let x = (c * bx - s * by) * k;
    let y = (s * bx + c * by) * k;
    Pose {
        x_mm: a.x_mm.saturating_add(round(x.to_milli()) as i32),
        y_mm: a.y_mm.saturating_add(round(y.to_milli()) as i32),
        th_4096: normalize_4096(i32::from(a.th_4096) + i32::from(b.th_4096)),
    }
}

#[cfg(test)]
mod test {
    use super::*;
    use crate::wire::{Frame, SonarReading, Sync2Reply};
    use std::vec::Vec;

    fn ms(v: u64) -> Instant {
        Instant::from_millis(v)
    }

    /// A minimal scripted ARCOS server for the state-machine tests.
    struct FakeServer {
        rx: Receiver,
        /// Answer at all.
        alive: bool,
        /// Answer CONFIG.
        config: bool,
        /// Opened by OPEN; sends SIPs every 100 ms.
        open: bool,
        /// Reply to SYNC0 with a SIP (already open from an earlier client).
        stale_open: bool,
        /// Report the motors as disabled in the SIP.
        motors_off: bool,
        /// AUTOBAUD in the CONFIG reply.
        auto_baud: u8,
        /// Say nothing for a second after HOSTBAUD (the switch failed).
        silent_after_hostbaud: bool,
        /// Ignore SYNC0, SYNC1 and SYNC2 (yet still act on an OPEN).
        deaf_to_sync: bool,
        /// XOR the next SIP's XPOS with this (a damaged SIP that still passes the checksum).
        glitch_xpos: u16,
        /// Lose this many OPENs (a bad line) before one gets through.
        lose_opens: u8,
        silent_until: Option<Instant>,
        next_sip: Instant,
        x: u16,
        /// Every command received, with its time.
        log: Vec<(Instant, Vec<u8>)>,
    }

    impl FakeServer {
        fn new() -> Self {
            FakeServer {
                rx: Receiver::new(),
                alive: true,
                config: true,
                open: false,
                stale_open: false,
                motors_off: false,
                auto_baud: 0,
                silent_after_hostbaud: false,
                deaf_to_sync: false,
                glitch_xpos: 0,
                lose_opens: 0,
                silent_until: None,
                next_sip: Instant::ZERO,
                x: 0,
                log: Vec::new(),
            }
        }

        fn sip(&mut self) -> Vec<u8> {
            let mut sip = Sip {
                xpos: self.x ^ core::mem::take(&mut self.glitch_xpos),
                left_vel_mm_s: 100,
                right_vel_mm_s: 100,
                battery_dv: 128,
                flags: Flags(if self.motors_off { 0x1E } else { 0x1F }),
                ..Sip::default()
            };
            sip.sonar
                .push(SonarReading {
                    number: 3,
                    range_mm: 1234,
                })
                .unwrap();
            self.x = self.x.wrapping_add(10);
            let mut buf = [0u8; 200];
            let n = sip.emit(&mut buf).unwrap();
            buf[..n].to_vec()
        }

        /// Take the client's bytes; return the reply bytes.
        fn handle(&mut self, now: Instant, mut bytes: &[u8]) -> Vec<u8> {
            let mut out = Vec::new();
            while !bytes.is_empty() {
                let n = self.rx.feed(bytes);
                bytes = &bytes[n..];
                while let Some(f) = self.rx.poll() {
                    let raw = f.as_bytes().to_vec();
                    self.log.push((now, raw.clone()));
                    if !self.alive {
                        continue;
                    }
                    let frame = Frame::new_checked(&raw[..]).unwrap();
                    let mut buf = [0u8; 200];
                    let cmd = Command::parse(&frame).unwrap();
                    if self.deaf_to_sync
                        && matches!(
                            cmd,
                            Command::Pulse | Command::Open(None) | Command::Close(None)
                        )
                    {
                        continue;
                    }
                    match (cmd, self.open) {
                        (Command::Pulse, false) if self.stale_open => out.extend(self.sip()),
                        (Command::Pulse | Command::Open(None), false) => {
                            out.extend_from_slice(&raw)
                        }
                        (Command::Close(None), false) => {
                            let r = Sync2Reply {
                                name: "robot1",
                                class: "Pioneer",
                                subclass: "p3at-sh",
                            };
                            let n = r.emit(&mut buf).unwrap();
                            out.extend_from_slice(&buf[..n]);
                        }
                        (Command::Open(Some(_)), false) if self.lose_opens > 0 => {
                            self.lose_opens -= 1;
                        }
                        (Command::Open(Some(_)), false) => {
                            // ARCOS zeroes its odometry on OPEN.
                            self.open = true;
                            self.next_sip = now;
                            self.x = 0;
                        }
                        (Command::Close(Some(_)), _) => {
                            self.open = false;
                            self.stale_open = false;
                        }
                        (Command::HostBaud(_), true) if self.silent_after_hostbaud => {
                            self.silent_until = Some(now + Duration::from_millis(1200));
                        }
                        (Command::Config(_), true) if self.config => {
                            let c = Config {
                                trans_vel_top_mm_s: 1200,
                                rot_vel_top_deg_s: 300,
                                trans_acc_top_mm_s2: 1000,
                                rot_acc_top_deg_s2: 100,
                                trans_vel_max_mm_s: 750,
                                rot_vel_max_deg_s: 100,
                                trans_accel_mm_s2: 300,
                                trans_decel_mm_s2: 300,
                                rot_accel_deg_s2: 100,
                                rot_decel_deg_s2: 100,
                                front_sonar: 1,
                                rear_sonar: 0,
                                auto_baud: self.auto_baud,
                                ..Config::default()
                            };
                            let n = c.emit(&mut buf).unwrap();
                            out.extend_from_slice(&buf[..n]);
                        }
                        _ => {}
                    }
                }
            }
            out
        }

        fn tick(&mut self, now: Instant) -> Vec<u8> {
            if self.silent_until.is_some_and(|t| now < t) {
                return Vec::new();
            }
            if self.open && self.alive && now >= self.next_sip {
                self.next_sip = now + Duration::from_millis(100);
                return self.sip();
            }
            Vec::new()
        }

        fn commands(&self) -> Vec<(u64, Vec<u8>)> {
            self.log
                .iter()
                .map(|(t, b)| (t.as_millis(), b.clone()))
                .collect()
        }

        fn ids(&self) -> Vec<u8> {
            self.log.iter().map(|(_, b)| b[3]).collect()
        }
    }

    /// Run the link against the server in 10 ms steps over [from, to).
    fn run(link: &mut Link, srv: &mut FakeServer, from: u64, to: u64) {
        let mut buf = [0u8; 256];
        let mut t = from;
        while t < to {
            let now = ms(t);
            let n = link.poll_transmit(now, &mut buf);
            let reply = srv.handle(now, &buf[..n]);
            link.receive(now, &reply);
            let sip = srv.tick(now);
            link.receive(now, &sip);
            t += 10;
        }
    }

    /// A link connected to a fresh fake controller at 0 and run to `until_ms`, with the
    /// pose's x then.
    fn connected(until_ms: u64) -> (Link, FakeServer, i32) {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, until_ms);
        let x_mm = link.robot().pose.x_mm;
        (link, srv, x_mm)
    }

    #[test]
    fn an_open_lost_on_the_line_goes_again_with_the_config_request() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        srv.lose_opens = 2;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 1500);
        assert!(link.is_ready(), "{:?}", link.state());
        assert!(link.robot().last_sip.is_some());
        let opens = srv.ids().iter().filter(|&&id| id == 1).count();
        assert_eq!(opens, 4, "{:?}", srv.ids()); // SYNC1, the OPEN and 2 again
        // A server that heard the first OPEN gets no other.
        let (_, srv, _) = connected(1500);
        assert_eq!(srv.ids().iter().filter(|&&id| id == 1).count(), 2);
    }

    /// [`run`] from `from` in steps of 100 ms while `going` holds, to `limit` at most;
    /// return the time reached.
    fn run_while(
        link: &mut Link,
        srv: &mut FakeServer,
        from: u64,
        limit: u64,
        going: impl Fn(&Link, &FakeServer) -> bool,
    ) -> u64 {
        let mut t = from;
        while going(link, srv) && t < limit {
            run(link, srv, t, t + 100);
            t += 100;
        }
        t
    }

    fn emit(cmd: Command<'_>) -> Vec<u8> {
        let mut buf = [0u8; 64];
        let n = cmd.emit(&mut buf).unwrap();
        buf[..n].to_vec()
    }

    #[test]
    fn handshake_matches_aria_sequence() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 1500);
        assert!(link.is_ready(), "state {}", link.state());
        let log = srv.commands();
        // Spec §4.1, byte for byte.
        let expect: [&[u8]; 5] = [
            &[0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00],
            &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01],
            &[0xFA, 0xFB, 0x03, 0x02, 0x00, 0x02],
            &[0xFA, 0xFB, 0x06, 0x01, 0x3B, 0x01, 0x00, 0x02, 0x3B],
            &[0xFA, 0xFB, 0x06, 0x12, 0x3B, 0x01, 0x00, 0x13, 0x3B],
        ];
        for (i, e) in expect.iter().enumerate() {
            assert_eq!(log[i].1, *e, "packet {i}");
        }
        // Flush of two cycles, then one SYNC per echo; OPEN one cycle after SYNC2.
        assert_eq!(log[0].0, 200);
        assert_eq!(log[3].0 - log[2].0, 100);
        // Ready: ENABLE 1, SONAR 1, then the working limits from CONFIG.
        let after: Vec<Vec<u8>> = log[5..11].iter().map(|(_, b)| b.clone()).collect();
        assert_eq!(
            after,
            [
                emit(Command::Enable(true)),
                emit(Command::Sonar {
                    enable: true,
                    array: 0
                }),
                emit(Command::SetMaxVel { vel_mm_s: 750 }),
                emit(Command::SetAccel { accel_mm_s2: 300 }),
                emit(Command::SetAccel { accel_mm_s2: -300 }),
                emit(Command::SetMaxRotVel { rot_vel_deg_s: 100 }),
            ]
        );
        let r = link.robot();
        assert_eq!(r.model.subtype, "p3at-sh");
        assert_eq!(r.name.as_str(), "robot1");
        assert!(r.have_config && r.front_sonar && !r.rear_sonar);
        assert_eq!(r.limits.trans_vel_max_mm_s, 750);
        assert_eq!(link.take_event(), Some(Event::Connected));
        assert_eq!(link.stats().connects, 1);
    }

    #[test]
    fn robot_state_follows_sips() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        let r = link.robot();
        let sips = link.stats().sips;
        assert!(sips >= 15, "{sips}");
        // 10 mm per SIP from the reference SIP on.
        assert_eq!(r.pose.x_mm, 10 * (sips as i32 - 1));
        assert_eq!(r.vel_mm_s, 100);
        assert_eq!(r.rot_vel_ddeg_s, 0);
        assert_eq!(r.battery_dv, 128);
        assert!(r.flags.motors_enabled());
        assert_eq!(r.sonar[3].range_mm, 1234);
        let age = r.sonar[3].age(ms(2000)).unwrap();
        assert!(age <= Duration::from_millis(100), "{age}");
        assert_eq!(r.sonar[3].fresh(ms(2500), Duration::from_millis(300)), None);
        assert_eq!(r.sonar[4].at, None);
    }

    #[test]
    fn a_sip_too_short_to_decode_is_counted_and_moves_nothing() {
        let (mut link, mut srv, x_mm) = connected(2000);
        let (sips, malformed, state) = (link.stats().sips, link.stats().malformed, link.state());
        assert!(matches!(state, State::Ready { .. }), "{state:?}");
        // A SIP id with three data bytes and a good checksum.
        let mut buf = [0u8; 16];
        let mut w = crate::wire::PacketWriter::new(&mut buf, packet_id::SIP_MOVING);
        w.put_slice(&[1, 2, 3]);
        let n = w.finish().unwrap();
        link.receive(ms(2000), &buf[..n]);
        assert_eq!(link.stats().malformed, malformed + 1);
        assert_eq!(link.stats().sips, sips);
        assert_eq!(link.robot().pose.x_mm, x_mm);
        assert_eq!(link.state(), state);
        // The SIPs after it are taken as before.
        run(&mut link, &mut srv, 2000, 2300);
        assert!(link.stats().sips > sips);
        assert!(link.robot().pose.x_mm > x_mm);
    }

    #[test]
    fn each_sonar_update_is_told_once() {
        let (mut link, mut srv, _) = connected(2000);
        // The fake controller reports disc 3 in every SIP.
        assert_eq!(link.take_sonar_updated(), 1 << 3);
        assert_eq!(link.take_sonar_updated(), 0);
        run(&mut link, &mut srv, 2000, 2200);
        assert_eq!(link.take_sonar_updated(), 1 << 3);
        // A new connection starts with no readings, and no updates to tell.
        link.connect(ms(2200));
        assert_eq!(link.take_sonar_updated(), 0);
        assert_eq!(link.robot().sonar[3].at, None);
    }

    #[test]
    fn no_server_retries_then_gives_up_then_retries() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        srv.alive = false;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 6300);
        assert_eq!(
            link.state(),
            State::Failed {
                retry_at: Some(ms(7200))
            }
        );
        assert_eq!(link.take_event(), Some(Event::GaveUp));
        let ids = srv.ids();
        // Six SYNC0s a second apart; OPEN before the 5th and 6th ("to dislodge").
        assert_eq!(ids, [0, 0, 0, 0, 1, 0, 1, 0]);
        let times: Vec<u64> = srv.commands().iter().map(|c| c.0).collect();
        assert_eq!(times, [200, 1200, 2200, 3200, 4200, 4200, 5200, 5200]);
        assert_eq!(link.stats().sync_timeouts, 6);
        // The server comes back: the link reconnects after the reconnect delay.
        srv.alive = true;
        run(&mut link, &mut srv, 6300, 9000);
        assert!(link.is_ready(), "{}", link.state());
    }

    #[test]
    fn a_lost_session_keeps_its_pose_through_a_give_up_and_a_retry() {
        let (mut link, mut srv, before) = connected(6000);
        assert!(before > 400, "{before}");
        // The controller goes silent long enough for the link to lose it and then give
        // up its handshake; then it comes back, its odometry zeroed by the new OPEN.
        srv.alive = false;
        srv.open = false;
        let t = run_while(&mut link, &mut srv, 6000, 60_000, |l, _| {
            l.stats().give_ups == 0
        });
        assert_eq!(link.stats().losses, 1);
        assert!(
            matches!(link.state(), State::Failed { .. }),
            "{}",
            link.state()
        );
        srv.alive = true;
        run(&mut link, &mut srv, t, t + 3000);
        assert!(link.is_ready(), "{}", link.state());
        // The pose carries on from where it was (this fake controller reports 10 mm more
        // at each SIP), not from zero.
        let after = link.robot().pose.x_mm;
        assert!(
            after > before && after < before + 300,
            "{before} -> {after}"
        );
    }

    #[test]
    fn sips_after_a_dislodging_open_do_not_move_the_pose() {
        let (mut link, mut srv, before) = connected(6000);
        assert!(before > 400, "{before}");
        // The controller stops sending SIPs and ignores the SYNCs that follow, until the
        // link's OPEN "to dislodge" after the 4th timeout opens a new session: its SIPs
        // start again from zero.
        srv.open = false;
        srv.deaf_to_sync = true;
        let opens = |srv: &FakeServer| {
            srv.log
                .iter()
                .filter(|c| c.1 == emit(Command::Open(Some(1))))
                .count()
        };
        let opened = opens(&srv);
        let t = run_while(&mut link, &mut srv, 6000, 30_000, |_, s| opens(s) == opened);
        assert_eq!(link.stats().losses, 1);
        // (It sends SIPs until the link, seeing them while it syncs, closes it again.)
        run(&mut link, &mut srv, t, t + 500);
        srv.deaf_to_sync = false;
        run_while(&mut link, &mut srv, t + 500, 40_000, |l, _| !l.is_ready());
        assert!(link.is_ready(), "{}", link.state());
        // The pose carries on from where it was when the old session was lost (the new
        // session's first SIPs add 10 mm each here), not from the new session's zero.
        let after = link.robot().pose.x_mm;
        assert!(
            after >= before && after < before + 100,
            "{before} -> {after}"
        );
    }

    #[test]
    fn a_damaged_sip_that_passes_the_checksum_does_not_move_the_pose() {
        let (mut link, mut srv, before) = connected(3000);
        let sips = link.stats().sips;
        // XPOS's bit 12 flipped: 4.096 m away, where the 15-bit unwrapping turns the jump
        // and its return into 32.768 m for good; then sound SIPs again.
        srv.glitch_xpos = 0x1000;
        run(&mut link, &mut srv, 3000, 4000);
        assert_eq!(link.stats().implausible_sips, 1);
        assert_eq!(
            link.stats().sips,
            sips + 9,
            "the damaged SIP is dropped whole"
        );
        // 10 mm a SIP, the dropped one's included.
        assert_eq!(link.robot().pose.x_mm, before + 100);
        // A plausible move is believed, however it wraps the counters.
        srv.x = srv.x.wrapping_add(0x7FF0);
        run(&mut link, &mut srv, 4000, 4100);
        assert_eq!(link.stats().implausible_sips, 1);
        assert_eq!(link.robot().pose.x_mm, before + 100 - 0x10 + 10);
    }

    #[test]
    fn a_pose_that_jumps_for_good_is_never_taken_and_the_session_is_given_up() {
        let (mut link, mut srv, before) = connected(3000);
        // The controller's counters jump 8 m and stay there: every SIP from now on agrees
        // with the jump, none with the pose believed, and 8 m is beyond what the robot
        // can drive in the SIP timeout (2 s at its top speed; a smaller jump becomes
        // plausible over the gap, and is then taken once two SIPs agree on it).
        srv.x = srv.x.wrapping_add(8000);
        let t = run_while(&mut link, &mut srv, 3000, 20_000, |l, _| {
            l.stats().losses == 0
        });
        // No SIP was taken for the SIP timeout: the session is lost (the Node, with no
        // SIP for its much shorter age limit, has stopped the robot long before).
        assert_eq!(link.stats().losses, 1);
        assert!(link.stats().implausible_sips >= 15, "{:?}", link.stats());
        assert!(t >= 3000 + 2000, "lost at {t} ms");
        run_while(&mut link, &mut srv, t, 40_000, |l, _| !l.is_ready());
        assert!(link.is_ready(), "{}", link.state());
        // The new session (OPEN zeroes the counters) carries on from the pose believed
        // before the jump, not 8 m off.
        let after = link.robot().pose.x_mm;
        assert!(
            after >= before && after < before + 200,
            "{before} -> {after}"
        );
    }

    #[test]
    fn a_damaged_first_sip_of_a_session_does_not_offset_the_pose() {
        let (_, _, clean_x) = connected(3000);
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        // The session's first SIP, the odometry's reference, says XPOS 1.024 m off.
        srv.glitch_xpos = 0x400;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 3000);
        assert!(link.is_ready());
        assert_eq!(link.stats().implausible_sips, 1);
        // The next SIP disagreed and became the reference: 10 mm (one SIP) short of a
        // clean session, not 1.024 m off.
        assert_eq!(link.robot().pose.x_mm, clean_x - 10);
    }

    #[test]
    fn a_large_move_after_lost_sips_waits_for_the_next_sip_to_agree() {
        let (mut link, mut srv, before) = connected(3000);
        // 1.2 s of lost SIPs while the robot moves 0.5 m (within its top speed), and the
        // first SIP after the gap has XPOS's bit 10 flipped: 1.524 m, also within reach
        // over the gap.
        srv.silent_until = Some(ms(3000 + 1200));
        run(&mut link, &mut srv, 3000, 4200);
        srv.x = srv.x.wrapping_add(500);
        srv.glitch_xpos = 0x400;
        run(&mut link, &mut srv, 4200, 4210);
        assert_eq!(link.robot().pose.x_mm, before, "not taken alone");
        // The next SIP disagrees with it (−1.014 m in 0.1 s) and is held in turn; the
        // one after agrees with that, and the move is taken.
        run(&mut link, &mut srv, 4210, 5000);
        assert_eq!(link.stats().held_sips, 2);
        assert_eq!(link.stats().implausible_sips, 0);
        // The gap's 0.5 m, and 10 mm for each of the 8 SIPs from 4.2 s to 4.9 s (the
        // controller counts on through the damaged one).
        assert_eq!(link.robot().pose.x_mm, before + 500 + 8 * 10);
        // Moves that fit one SIP cycle are taken at once, as ever.
        run(&mut link, &mut srv, 5000, 6000);
        assert_eq!(link.stats().held_sips, 2);
        assert_eq!(link.robot().pose.x_mm, before + 500 + 18 * 10);
    }

    #[test]
    fn a_move_made_while_the_line_was_down_is_kept_across_the_reconnection() {
        let (mut link, mut srv, before) = connected(3000);
        // The line goes quiet for 3 s (the link gives the session up) while the robot,
        // its last command still on, rolls 0.3 m; the controller's session stays open.
        srv.silent_until = Some(ms(6000));
        run(&mut link, &mut srv, 3000, 6000);
        assert!(!link.is_ready());
        srv.x = srv.x.wrapping_add(300);
        run_while(&mut link, &mut srv, 6000, 20_000, |l, _| !l.is_ready());
        assert!(link.is_ready(), "{}", link.state());
        // The old session's SIPs, seen while syncing, carried the move (held until the
        // next one agreed) into the pose the new session starts from.
        let after = link.robot().pose.x_mm;
        assert!(
            after >= before + 300 && after < before + 400,
            "{before} -> {after}"
        );
        assert!(link.stats().held_sips >= 1);
    }

    #[test]
    fn no_retry_without_reconnect_delay() {
        let cfg = LinkConfig {
            reconnect_delay: None,
            ..LinkConfig::default()
        };
        let mut link = Link::new(cfg);
        let mut srv = FakeServer::new();
        srv.alive = false;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 20_000);
        assert_eq!(link.state(), State::Failed { retry_at: None });
        assert_eq!(link.poll_at(), None);
    }

    #[test]
    fn server_already_open_gets_closed() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        srv.stale_open = true;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        assert!(link.is_ready(), "{}", link.state());
        let cmds = srv.commands();
        assert_eq!(cmds[0], (200, emit(Command::SYNC0)));
        assert_eq!(cmds[1], (210, emit(Command::Close(Some(1)))));
        // Two cycles of draining, then SYNC0 again.
        assert_eq!(cmds[2], (400, emit(Command::SYNC0)));
    }

    #[test]
    fn wrong_reply_restarts_at_sync0_and_restarts_are_bounded() {
        let mut link = Link::new(LinkConfig::default());
        link.connect(ms(0));
        let mut buf = [0u8; 64];
        let mut sync0s = 0;
        let mut t = 0;
        // A server that always answers with the SYNC1 echo.
        while t < 5000 && !matches!(link.state(), State::Failed { .. }) {
            let n = link.poll_transmit(ms(t), &mut buf);
            if n > 0 {
                sync0s += buf[..n]
                    .windows(6)
                    .filter(|w| *w == [0xFA, 0xFB, 3, 0, 0, 0])
                    .count();
                link.receive(ms(t), &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01]);
            }
            t += 10;
        }
        assert_eq!(
            link.state(),
            State::Failed {
                retry_at: Some(ms(t - 10 + 1000))
            }
        );
        assert_eq!(sync0s, 11, "the first SYNC0 and 10 restarts");
    }

    #[test]
    fn config_missing_uses_model_defaults_after_one_second() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        srv.config = false;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2500);
        assert!(link.is_ready());
        let cmds = srv.commands();
        let config_times: Vec<u64> = cmds.iter().filter(|c| c.1[3] == 18).map(|c| c.0).collect();
        let open = cmds
            .iter()
            .find(|c| c.1[3] == 1 && c.1.len() == 9)
            .unwrap()
            .0;
        assert_eq!(
            config_times,
            [open, open + 200, open + 400, open + 600, open + 800]
        );
        let r = link.robot();
        assert!(!r.have_config);
        assert_eq!(r.limits, crate::model::P3AT_SH.limits);
    }

    #[test]
    fn keepalive_never_lets_the_watchdog_fire() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 20_000);
        assert!(link.is_ready());
        let times: Vec<u64> = srv.commands().iter().map(|c| c.0).collect();
        let max_gap = times.windows(2).map(|w| w[1] - w[0]).max().unwrap();
        assert!(max_gap <= 500, "gap {max_gap} ms");
        // Idle and ready: PULSEs, about two a second, not a flood.
        let pulses = srv
            .commands()
            .iter()
            .filter(|c| c.0 > 5000 && c.1 == emit(Command::Pulse))
            .count();
        assert!((28..=31).contains(&pulses), "{pulses}");
    }

    #[test]
    fn motion_is_sent_refreshed_and_stops_when_stale() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        let start = srv.log.len();
        // The application renews its setpoint every 100 ms until t = 4000, then dies.
        for t in (2000..4000).step_by(100) {
            link.set_motion(
                ms(t),
                Motion {
                    vel_mm_s: 300,
                    rot_vel_deg_s: -20,
                },
            );
            run(&mut link, &mut srv, t, t + 100);
        }
        run(&mut link, &mut srv, 4000, 6000);
        let cmds: Vec<(u64, Command<'_>)> = srv.log[start..]
            .iter()
            .map(|(t, b)| (t.as_millis(), b.as_slice()))
            .map(|(t, b)| {
                let f = Frame::new_checked(b).unwrap();
                (t, Command::parse_parts(f.id(), &b[4..b.len() - 2]).unwrap())
            })
            .collect();
        let vels: Vec<(u64, i16)> = cmds
            .iter()
            .filter_map(|(t, c)| match c {
                Command::Vel { vel_mm_s } => Some((*t, *vel_mm_s)),
                _ => None,
            })
            .collect();
        assert_eq!(vels[0], (2000, 300));
        // Refreshed every 500 ms while the setpoint holds.
        assert_eq!(vels[1], (2500, 300));
        // The last setpoint was at 3900: stale after 600 ms, VEL 0 at 4510 at the latest.
        let stop = vels.iter().find(|v| v.1 == 0).unwrap();
        assert!(stop.0 > 4400 && stop.0 <= 4510, "{stop:?}");
        assert!(vels.iter().filter(|v| v.0 > stop.0).all(|v| v.1 == 0));
        assert!(cmds.contains(&(2000, Command::RotVel { rot_vel_deg_s: -20 })));
    }

    #[test]
    fn lost_server_is_detected_and_reconnected() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        assert!(link.is_ready());
        assert_eq!(link.take_event(), Some(Event::Connected));
        link.set_motion(
            ms(2000),
            Motion {
                vel_mm_s: 200,
                rot_vel_deg_s: 0,
            },
        );
        // The server resets: it stops sending SIPs and waits for SYNC0.
        srv.open = false;
        let lost_from = srv.log.len();
        run(&mut link, &mut srv, 2000, 4200);
        assert_eq!(link.take_event(), Some(Event::Lost));
        assert!(
            srv.log[lost_from..]
                .iter()
                .any(|c| c.1 == emit(Command::SYNC0))
        );
        let before = link.robot().pose.x_mm;
        run(&mut link, &mut srv, 4200, 6000);
        assert!(link.is_ready());
        assert_eq!(link.take_event(), Some(Event::Connected));
        // The controller restarted its odometry at zero; the link's pose carries on.
        let after = link.robot().pose.x_mm;
        assert!(
            after > before && after < before + 400,
            "{before} -> {after}"
        );
        // The old setpoint does not survive the reconnection.
        let after: Vec<&Vec<u8>> = srv.log[lost_from..].iter().map(|c| &c.1).collect();
        assert!(
            !after
                .iter()
                .rev()
                .take(10)
                .any(|b| **b == emit(Command::Vel { vel_mm_s: 200 }))
        );
        assert_eq!(link.stats().losses, 1);
        assert_eq!(link.stats().connects, 2);
    }

    #[test]
    fn disconnect_like_aria() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        let start = srv.log.len();
        link.disconnect(ms(2000));
        run(&mut link, &mut srv, 2000, 2500);
        let tail: Vec<(u64, Vec<u8>)> = srv.commands()[start..].to_vec();
        assert_eq!(
            tail,
            [
                (2000, emit(Command::Vel { vel_mm_s: 0 })),
                (2000, emit(Command::RotVel { rot_vel_deg_s: 0 })),
                (2000, emit(Command::Enable(false))),
                (2100, emit(Command::Close(Some(1)))),
            ]
        );
        assert_eq!(link.state(), State::Idle);
        assert!(!srv.open);
    }

    #[test]
    fn lost_enable_is_repeated_until_the_flags_confirm_it() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 1500);
        assert!(link.is_ready());
        // The robot reports motors off (say ENABLE was corrupted on the way).
        srv.motors_off = true;
        let from = srv.log.len();
        run(&mut link, &mut srv, 1500, 3000);
        let enables: Vec<u64> = srv.log[from..]
            .iter()
            .filter(|c| c.1 == emit(Command::Enable(true)))
            .map(|c| c.0.as_millis())
            .collect();
        assert!((2..=4).contains(&enables.len()), "{enables:?}");
        assert!(
            enables.windows(2).all(|w| w[1] - w[0] >= 480),
            "{enables:?}"
        );
        // Once the flags say on, no more.
        srv.motors_off = false;
        run(&mut link, &mut srv, 3000, 3700);
        let from = srv.log.len();
        run(&mut link, &mut srv, 3700, 6000);
        assert!(
            !srv.log[from..]
                .iter()
                .any(|c| c.1 == emit(Command::Enable(true)))
        );
    }

    #[test]
    fn serial_link_switches_baud_after_config_like_aria() {
        let cfg = LinkConfig {
            baud: Some((0, 2)),
            ..LinkConfig::default()
        };
        let mut link = Link::new(cfg);
        let mut srv = FakeServer::new();
        srv.auto_baud = 2;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 1500);
        assert!(link.is_ready(), "{}", link.state());
        let cmds = srv.commands();
        let hostbaud = cmds
            .iter()
            .position(|c| c.1 == emit(Command::HostBaud(2)))
            .expect("HOSTBAUD sent");
        assert_eq!(cmds[hostbaud + 1].1, emit(Command::Pulse));
        let mut events = Vec::new();
        while let Some(e) = link.take_event() {
            events.push(e);
        }
        assert_eq!(events, [Event::SetBaud(2), Event::Connected]);
        // A robot that cannot switch (AUTOBAUD 0) is left alone; so is TCP (baud None).
        let mut link = Link::new(cfg);
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 1500);
        assert!(link.is_ready());
        assert!(
            !srv.commands()
                .iter()
                .any(|c| c.1[3] == crate::wire::command_id::HOSTBAUD)
        );
    }

    #[test]
    fn silent_after_the_baud_switch_falls_back() {
        let cfg = LinkConfig {
            baud: Some((0, 2)),
            ..LinkConfig::default()
        };
        let mut link = Link::new(cfg);
        let mut srv = FakeServer::new();
        srv.auto_baud = 2;
        srv.silent_after_hostbaud = true;
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 3000);
        let mut events = Vec::new();
        while let Some(e) = link.take_event() {
            events.push(e);
        }
        assert_eq!(
            events.get(..3),
            Some(&[Event::SetBaud(2), Event::SetBaud(0), Event::Connected][..]),
            "{events:?}"
        );
    }

    #[test]
    fn motion_takes_si_thousandths_to_arias_units() {
        let m = |v, w| {
            let m = Motion::from_milli(v, w);
            (m.vel_mm_s, m.rot_vel_deg_s)
        };
        // 1 rad/s is 57.296 °/s: 57; half a degree rounds away from zero.
        assert_eq!(m(400, 1000), (400, 57));
        assert_eq!(m(-400, -1000), (-400, -57));
        assert_eq!(m(0, 9), (0, 1));
        assert_eq!(m(0, -9), (0, -1));
        assert_eq!(m(0, 8), (0, 0));
        // Beyond reach: held at the bounds, never wrapped.
        assert_eq!(m(i32::MAX, i32::MAX), (32_000, 2_120));
        assert_eq!(m(i32::MIN, i32::MIN), (-32_000, -2_120));
    }

    #[test]
    fn compose_rotates_into_the_origin_frame() {
        let a = Pose {
            x_mm: 1000,
            y_mm: 0,
            th_4096: 1024,
        };
        let b = Pose {
            x_mm: 100,
            y_mm: -20,
            th_4096: 100,
        };
        assert_eq!(
            compose(&a, &b),
            Pose {
                x_mm: 1020,
                y_mm: 100,
                th_4096: 1124
            }
        );
        let half = Pose {
            x_mm: 0,
            y_mm: 0,
            th_4096: 2048,
        };
        assert_eq!(
            compose(&half, &b),
            Pose {
                x_mm: -100,
                y_mm: 20,
                th_4096: -1948
            }
        );
    }

    #[test]
    fn a_stop_goes_out_every_cycle_until_a_sip_shows_the_wheels_at_rest() {
        let (mut link, mut srv, _) = connected(2000);
        link.set_motion(
            ms(2000),
            Motion {
                vel_mm_s: 300,
                rot_vel_deg_s: 0,
            },
        );
        run(&mut link, &mut srv, 2000, 2500);
        let vels_from = |srv: &FakeServer, from: u64| -> Vec<(u64, i16)> {
            srv.commands()
                .into_iter()
                .filter(|(t, b)| *t >= from && b[3] == 11)
                .map(|(t, b)| (t, i16::from_le_bytes([b[5], b[6]])))
                .collect()
        };
        // A stop, while the SIPs (the fake controller's wheels turn at 100 mm/s) say the
        // robot still moves: repeated every 100 ms, not once per 500 ms keepalive (a lost
        // stop would leave the robot driving on).
        link.set_motion(ms(2500), Motion::STOP);
        run(&mut link, &mut srv, 2500, 3000);
        let stops = vels_from(&srv, 2500);
        assert!(stops.iter().all(|v| v.1 == 0), "{stops:?}");
        assert!(stops.len() >= 4, "{stops:?}");
        // A motion that is not a stop is refreshed at the keepalive only.
        link.set_motion(
            ms(3000),
            Motion {
                vel_mm_s: 200,
                rot_vel_deg_s: 0,
            },
        );
        run(&mut link, &mut srv, 3000, 3400);
        assert_eq!(vels_from(&srv, 3000), vec![(3000, 200)]);
    }

    #[test]
    fn a_lost_server_is_told_to_stop_before_the_link_resyncs() {
        let (mut link, mut srv, _) = connected(2000);
        for t in (2000..5000).step_by(100) {
            link.set_motion(
                ms(t),
                Motion {
                    vel_mm_s: 300,
                    rot_vel_deg_s: 20,
                },
            );
            if t == 2500 {
                // No SIP from here on (the line, or this board, stalled).
                srv.silent_until = Some(ms(60_000));
            }
            run(&mut link, &mut srv, t, t + 100);
        }
        assert!(!link.is_ready());
        let after_loss: Vec<Vec<u8>> = srv
            .commands()
            .into_iter()
            .filter(|(t, _)| *t >= 4400)
            .map(|(_, b)| b)
            .collect();
        let first_sync = after_loss.iter().position(|b| b[3] == 0).unwrap();
        let stops = &after_loss[..first_sync];
        let vel0 = [0xFA, 0xFB, 0x06, 0x0B, 0x3B, 0x00, 0x00, 0x0B, 0x3B];
        assert!(stops.iter().any(|b| b[..] == vel0), "{after_loss:02X?}");
        assert!(
            stops.iter().any(|b| b[3] == 21 && b[5] == 0 && b[6] == 0),
            "{after_loss:02X?}"
        );
    }

    #[test]
    fn emergency_stop_jumps_the_queue() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        link.set_motion(
            ms(2000),
            Motion {
                vel_mm_s: 500,
                rot_vel_deg_s: 0,
            },
        );
        link.emergency_stop(ms(2000));
        let mut buf = [0u8; 64];
        let n = link.poll_transmit(ms(2000), &mut buf);
        assert_eq!(&buf[..6], &emit(Command::EStop)[..]);
        assert_eq!(
            &buf[6..n],
            &[
                emit(Command::Vel { vel_mm_s: 0 }),
                emit(Command::RotVel { rot_vel_deg_s: 0 })
            ]
            .concat()[..]
        );
    }

    #[test]
    fn small_output_buffer_keeps_commands_for_later() {
        let mut link = Link::new(LinkConfig::default());
        let mut srv = FakeServer::new();
        link.connect(ms(0));
        run(&mut link, &mut srv, 0, 2000);
        link.set_motion(
            ms(2000),
            Motion {
                vel_mm_s: 100,
                rot_vel_deg_s: 5,
            },
        );
        let mut buf = [0u8; 10];
        assert_eq!(link.poll_transmit(ms(2000), &mut buf), 9);
        assert_eq!(link.poll_transmit(ms(2000), &mut buf), 9);
        assert_eq!(link.poll_transmit(ms(2000), &mut buf), 0);
        assert_eq!(link.poll_transmit(ms(2000), &mut [0u8; 3]), 0);
    }
}

//! Server → client packets: SYNC replies (aria-protocol.md §4.2), the standard SIP (§5.1, §5.2) and
//! the CONFIG packet (§5.4). Other packet ids surface as [`ServerPacket::Raw`].

use heapless::Vec;

use super::{Error, Frame, PacketWriter, Reader, Result};

/// Server packet ids.
pub mod packet_id {
    /// SYNC0 echo.
    pub const SYNC0: u8 = 0x00;
    /// SYNC1 echo.
    pub const SYNC1: u8 = 0x01;
    /// SYNC2 reply with the three strings.
    pub const SYNC2: u8 = 0x02;
    /// CONFIG packet.
    pub const CONFIG: u8 = 0x20;
    /// Standard SIP, motors stopped.
    pub const SIP_STOPPED: u8 = 0x32;
    /// Standard SIP, robot moving.
    pub const SIP_MOVING: u8 = 0x33;
    /// Encoder packet.
    pub const ENCODER: u8 = 0x90;
    /// Microcontroller reset notification.
    pub const RESET: u8 = 0xFF;

    /// Return true for ids ARIA treats as a SIP when synchronising (`(id & 0xF0) == 0x30`).
    pub const fn is_sip_like(id: u8) -> bool {
        id & 0xF0 == 0x30
    }
}

/// The most sonar readings one SIP may carry here (MobileSim's default cap).
pub const MAX_SONAR_PER_SIP: usize = 32;

/// The SYNC2 reply: robot name, class and subclass (aria-protocol.md §4.2 step 3).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Sync2Reply<'a> {
    /// Robot name, e.g. `"MobileSim"`.
    pub name: &'a str,
    /// Robot class, normally `"Pioneer"`.
    pub class: &'a str,
    /// Subclass (subtype), e.g. `"p3dx-sh"`; selects the parameters.
    pub subclass: &'a str,
}

impl<'a> Sync2Reply<'a> {
    /// Parse the data of an id-0x02 packet: three NUL-terminated strings.
    pub fn parse_data(data: &'a [u8]) -> Result<Self> {
        let mut r = Reader::new(data);
        Ok(Sync2Reply {
            name: r.cstr()?,
            class: r.cstr()?,
            subclass: r.cstr()?,
        })
    }

    /// Emit the packet; return its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize> {
        let mut w = PacketWriter::new(buf, packet_id::SYNC2);
        for s in [self.name, self.class, self.subclass] {
            if s.as_bytes().contains(&0) {
                return Err(Error::Malformed);
            }
            w.put_cstr(s);
        }
        w.finish()
    }
}

/// FLAGS of the SIP (aria-protocol.md §5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Flags(pub u16);

impl Flags {
    /// Bit 0: motors enabled.
    pub const MOTORS: u16 = 1 << 0;
    /// Bits 1–4: sonar arrays 1–4 enabled.
    pub const SONAR_ALL: u16 = 0b1111 << 1;
    /// Bit 5: STOP (e-stop) button pressed.
    pub const ESTOP: u16 = 1 << 5;
    /// Bit 6: E-stall engaged.
    pub const E_STALL: u16 = 1 << 6;

    /// Return true if the motors are enabled.
    pub const fn motors_enabled(self) -> bool {
        self.0 & Self::MOTORS != 0
    }

    /// Return true if sonar array `n` (1–4) is enabled.
    pub const fn sonar_array(self, n: u8) -> bool {
        n >= 1 && n <= 4 && self.0 & (1 << n) != 0
    }

    /// Return true if any sonar array is enabled (ARIA's "legacy sonar enabled").
    pub const fn sonar_enabled(self) -> bool {
        self.0 & Self::SONAR_ALL != 0
    }

    /// Return true if the STOP button is pressed.
    pub const fn estop_pressed(self) -> bool {
        self.0 & Self::ESTOP != 0
    }

    /// Return true if the E-stall is engaged.
    pub const fn e_stall(self) -> bool {
        self.0 & Self::E_STALL != 0
    }

    /// Return true if the far ledge sensor (IR) fired.
    pub const fn far_ledge(self) -> bool {
        self.0 & (1 << 7) != 0
    }

    /// Return true if the near ledge sensor (IR) fired.
    pub const fn near_ledge(self) -> bool {
        self.0 & (1 << 8) != 0
    }

    /// Return true if joystick button 1 is pressed.
    pub const fn joystick_button(self) -> bool {
        self.0 & (1 << 9) != 0
    }

    /// Return true if the charger reports "power good".
    pub const fn charging_power_good(self) -> bool {
        self.0 & (1 << 10) != 0
    }
}

/// STALL_AND_BUMPERS of the SIP (aria-protocol.md §5.2).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct StallBumpers(pub u16);

impl StallBumpers {
    /// Both stall bits, as MobileSim sets them on a collision.
    pub const BOTH_STALLED: u16 = (1 << 0) | (1 << 8);

    /// Return true if the left wheel is stalled (bit 0).
    pub const fn left_stalled(self) -> bool {
        self.0 & 1 != 0
    }

    /// Return true if the right wheel is stalled (bit 8).
    pub const fn right_stalled(self) -> bool {
        self.0 & (1 << 8) != 0
    }

    /// Return true if either wheel is stalled.
    pub const fn stalled(self) -> bool {
        self.left_stalled() || self.right_stalled()
    }

    /// Return the front bumper segments (bits 9–15; bit 0 of the result is segment 1),
    /// as ARIA and ROSARIA read them.
    pub const fn front_bumpers(self) -> u8 {
        ((self.0 >> 9) & 0x7F) as u8
    }

    /// Return the rear bumper segments (bits 1–7; bit 0 of the result is segment 1).
    pub const fn rear_bumpers(self) -> u8 {
        ((self.0 >> 1) & 0x7F) as u8
    }
}

/// One new sonar reading in a SIP.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct SonarReading {
    /// 0-based disc number, 0–31.
    pub number: u8,
    /// Range from the transducer face, mm (RangeConvFactor 1.0).
    pub range_mm: u16,
}

/// The grip/analog/digital group that opens the SIP tail.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SipIo {
    /// Gripper state (0 if none).
    pub grip_state: u8,
    /// Selected analog port.
    pub anport: u8,
    /// User analog input, 0–255 = 0–5 V.
    pub analog: u8,
    /// User digital inputs.
    pub digin: u8,
    /// User digital outputs.
    pub digout: u8,
}

/// The optional trailing groups of a SIP (aria-protocol.md §5.1). A sender may stop after any group,
/// so [`Sip::emit`] writes the groups in order up to the first `None`; [`Sip::parse_data`]
/// reads each group while bytes remain and ignores a partial last group.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct SipTail {
    /// Grip, analog and digital I/O.
    pub io: Option<SipIo>,
    /// Real battery voltage, 0.1 V.
    pub battery_x10_dv: Option<u16>,
    /// 0 not charging, 1 bulk, 2 overcharge, 3 float, 4 balance, 255 unknown.
    pub charge_stage: Option<u8>,
    /// Rotational velocity, 0.1 °/s.
    pub rot_vel_ddeg_s: Option<i16>,
    /// Internal fault bits.
    pub fault_flags: Option<u16>,
    /// Lateral velocity, mm/s (Seekur only).
    pub lat_vel_mm_s: Option<i16>,
    /// Temperature, °C; −128 not available (MobileSim sends −127).
    pub temperature_c: Option<i8>,
    /// State of charge, percent; 0 = none.
    pub state_of_charge_pct: Option<u8>,
    /// Microcontroller timestamp, µs (MTX firmware only).
    pub timestamp_us: Option<u32>,
    /// FLAGS3 (MTX only).
    pub flags3: Option<u32>,
}

/// The standard SIP, ids 0x32 (stopped) and 0x33 (moving).
#[derive(Debug, Clone, PartialEq, Eq, Default)]
pub struct Sip {
    /// Id 0x33 (moving) rather than 0x32 (stopped).
    pub moving: bool,
    /// XPOS in DistConvFactor units; only the low 15 bits count.
    pub xpos: u16,
    /// YPOS in DistConvFactor units; only the low 15 bits count.
    pub ypos: u16,
    /// Heading, 4096ths of a turn (any 4096-periodic representation).
    pub thpos_4096: i16,
    /// Left wheel velocity, mm/s.
    pub left_vel_mm_s: i16,
    /// Right wheel velocity, mm/s.
    pub right_vel_mm_s: i16,
    /// Battery, 0.1 V (normalised to 12 V by ARCOS).
    pub battery_dv: u8,
    /// Stall and bumper bits.
    pub stall_bumpers: StallBumpers,
    /// Legacy heading-servo setpoint, heading units.
    pub control: i16,
    /// FLAGS.
    pub flags: Flags,
    /// Compass heading, 2° units (0 if none).
    pub compass_2deg: u8,
    /// The new sonar readings in this SIP.
    pub sonar: Vec<SonarReading, MAX_SONAR_PER_SIP>,
    /// The optional tail.
    pub tail: SipTail,
}

impl Sip {
    /// Parse a SIP from its id and data.
    pub fn parse_data(id: u8, data: &[u8]) -> Result<Self> {
        let moving = match id {
            packet_id::SIP_STOPPED => false,
            packet_id::SIP_MOVING => true,
            _ => return Err(Error::WrongId),
        };
        let mut r = Reader::new(data);
        let mut sip = Sip {
            moving,
            xpos: r.u16()?,
            ypos: r.u16()?,
            thpos_4096: r.i16()?,
            left_vel_mm_s: r.i16()?,
            right_vel_mm_s: r.i16()?,
            battery_dv: r.u8()?,
            stall_bumpers: StallBumpers(r.u16()?),
            control: r.i16()?,
            flags: Flags(r.u16()?),
            compass_2deg: r.u8()?,
            sonar: Vec::new(),
            tail: SipTail::default(),
        };
        let n = r.u8()?;
        for _ in 0..n {
            let reading = SonarReading {
                number: r.u8()?,
                range_mm: r.u16()?,
            };
            sip.sonar.push(reading).map_err(|_| Error::Malformed)?;
        }
        sip.tail = SipTail::parse(&mut r);
        Ok(sip)
    }

    /// Return the packet id this SIP is sent with.
    pub const fn id(&self) -> u8 {
        if self.moving {
            packet_id::SIP_MOVING
        } else {
            packet_id::SIP_STOPPED
        }
    }

    /// Emit the SIP; return its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize> {
        let mut w = PacketWriter::new(buf, self.id());
        w.put_u16(self.xpos);
        w.put_u16(self.ypos);
        w.put_i16(self.thpos_4096);
        w.put_i16(self.left_vel_mm_s);
        w.put_i16(self.right_vel_mm_s);
        w.put_u8(self.battery_dv);
        w.put_u16(self.stall_bumpers.0);
        w.put_i16(self.control);
        w.put_u16(self.flags.0);
        w.put_u8(self.compass_2deg);
        w.put_u8(self.sonar.len() as u8);
        for s in &self.sonar {
            w.put_u8(s.number);
            w.put_u16(s.range_mm);
        }
        self.tail.emit(&mut w);
        w.finish()
    }
}

impl SipTail {
    /// Every group up to the state of charge, as MobileSim sends it: no gripper or analog,
    /// digital I/O 0xFF, not charging, no faults, no lateral speed, no temperature (−127),
    /// no state of charge; with the given battery voltage (0.1 V) and turn rate (0.1 °/s).
    pub const fn mobilesim(battery_x10_dv: u16, rot_vel_ddeg_s: i16) -> Self {
        SipTail {
            io: Some(SipIo {
                grip_state: 0,
                anport: 0,
                analog: 0,
                digin: 0xFF,
                digout: 0xFF,
            }),
            battery_x10_dv: Some(battery_x10_dv),
            charge_stage: Some(0),
            rot_vel_ddeg_s: Some(rot_vel_ddeg_s),
            fault_flags: Some(0),
            lat_vel_mm_s: Some(0),
            temperature_c: Some(-127),
            state_of_charge_pct: Some(0),
            timestamp_us: None,
            flags3: None,
        }
    }

    fn parse(r: &mut Reader<'_>) -> Self {
        let mut t = SipTail::default();
        // Each group is read only while its bytes are there (ARIA's rule).
        let Ok(io) = r.take(5) else { return t };
        t.io = Some(SipIo {
            grip_state: io[0],
            anport: io[1],
            analog: io[2],
            digin: io[3],
            digout: io[4],
        });
        let Ok(v) = r.u16() else { return t };
        t.battery_x10_dv = Some(v);
        let Ok(v) = r.u8() else { return t };
        t.charge_stage = Some(v);
        let Ok(v) = r.i16() else { return t };
        t.rot_vel_ddeg_s = Some(v);
        let Ok(v) = r.u16() else { return t };
        t.fault_flags = Some(v);
        let Ok(v) = r.i16() else { return t };
        t.lat_vel_mm_s = Some(v);
        let Ok(v) = r.i8() else { return t };
        t.temperature_c = Some(v);
        let Ok(v) = r.u8() else { return t };
        t.state_of_charge_pct = Some(v);
        let Ok(v) = r.u32() else { return t };
        t.timestamp_us = Some(v);
        let Ok(v) = r.u32() else { return t };
        t.flags3 = Some(v);
        t
    }

    fn emit(&self, w: &mut PacketWriter<'_>) {
        let Some(io) = self.io else { return };
        w.put_array([io.grip_state, io.anport, io.analog, io.digin, io.digout]);
        let Some(v) = self.battery_x10_dv else { return };
        w.put_u16(v);
        let Some(v) = self.charge_stage else { return };
        w.put_u8(v);
        let Some(v) = self.rot_vel_ddeg_s else { return };
        w.put_i16(v);
        let Some(v) = self.fault_flags else { return };
        w.put_u16(v);
        let Some(v) = self.lat_vel_mm_s else { return };
        w.put_i16(v);
        let Some(v) = self.temperature_c else { return };
        w.put_i8(v);
        let Some(v) = self.state_of_charge_pct else {
            return;
        };
        w.put_u8(v);
        let Some(v) = self.timestamp_us else { return };
        w.put_u32(v);
        let Some(v) = self.flags3 else { return };
        w.put_u32(v);
    }
}

/// The CONFIG packet (id 0x20), fields 1–57 in the order ARIA reads them (aria-protocol.md §5.4).
///
/// A truncated CONFIG is fine: missing numbers read as 0 and missing strings as empty, as
/// ARIA does. [`Config::emit`] always writes all 57 fields (what MobileSim sends).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
#[allow(missing_docs)] // each field is documented by its name and unit; see aria-protocol.md §5.4
pub struct Config<'a> {
    pub robot_class: &'a str,
    pub subclass: &'a str,
    pub serial_number: &'a str,
    pub four_mots: u8,
    pub rot_vel_top_deg_s: u16,
    pub trans_vel_top_mm_s: u16,
    pub rot_acc_top_deg_s2: u16,
    pub trans_acc_top_mm_s2: u16,
    pub pwm_max: u16,
    pub name: &'a str,
    pub sip_cycle_ms: u8,
    pub host_baud: u8,
    pub aux1_baud: u8,
    pub has_gripper: u16,
    pub front_sonar: u16,
    pub rear_sonar: u8,
    pub low_battery_dv: u16,
    pub rev_count: u16,
    pub watchdog_ms: u16,
    pub normal_mpacs: u8,
    pub stall_val: u16,
    pub stall_count_ms: u16,
    pub joy_vel_mm_s: u16,
    pub joy_rvel_deg_s: u16,
    pub rot_vel_max_deg_s: u16,
    pub trans_vel_max_mm_s: u16,
    pub rot_accel_deg_s2: u16,
    pub rot_decel_deg_s2: u16,
    pub rot_kp: u16,
    pub rot_kv: u16,
    pub rot_ki: u16,
    pub trans_accel_mm_s2: u16,
    pub trans_decel_mm_s2: u16,
    pub trans_kp: u16,
    pub trans_kv: u16,
    pub trans_ki: u16,
    pub front_bumps: u8,
    pub rear_bumps: u8,
    pub charger: u8,
    pub sonar_cycle_ms: u8,
    pub auto_baud: u8,
    pub has_gyro: u8,
    pub drift_factor: i16,
    pub aux2_baud: u8,
    pub aux3_baud: u8,
    pub ticks_mm: u16,
    pub shutdown_volts_dv: u16,
    pub firmware_version: &'a str,
    pub gyro_cw: u16,
    pub gyro_ccw: u16,
    pub kinematics_delay_ms: u8,
    pub lat_vel_top_mm_s: u16,
    pub lat_acc_top_mm_s2: u16,
    pub lat_vel_max_mm_s: u16,
    pub lat_accel_mm_s2: u16,
    pub lat_decel_mm_s2: u16,
    pub powerbot_charge_threshold: u16,
}

/// A lenient reader for CONFIG: a missing field is 0 or "" (ARIA's rule).
struct Lenient<'a>(Reader<'a>);

impl<'a> Lenient<'a> {
    fn u8(&mut self) -> u8 {
        self.0.u8().unwrap_or(0)
    }
    fn i16(&mut self) -> i16 {
        self.0.i16().unwrap_or(0)
    }
    fn u16(&mut self) -> u16 {
        self.0.u16().unwrap_or(0)
    }
    fn str(&mut self) -> Result<&'a str> {
        match self.0.cstr() {
            Ok(s) => Ok(s),
            // A string cut off by the end of the packet: the rest is missing.
            Err(Error::Malformed) if !self.0.rest().contains(&0) => {
                self.0 = Reader::new(&[]);
                Ok("")
            }
            Err(e) => Err(e),
        }
    }
}

impl<'a> Config<'a> {
    /// Parse the data of a CONFIG packet.
    pub fn parse_data(data: &'a [u8]) -> Result<Self> {
        let mut r = Lenient(Reader::new(data));
        Ok(Config {
            robot_class: r.str()?,
            subclass: r.str()?,
            serial_number: r.str()?,
            four_mots: r.u8(),
            rot_vel_top_deg_s: r.u16(),
            trans_vel_top_mm_s: r.u16(),
            rot_acc_top_deg_s2: r.u16(),
            trans_acc_top_mm_s2: r.u16(),
            pwm_max: r.u16(),
            name: r.str()?,
            sip_cycle_ms: r.u8(),
            host_baud: r.u8(),
            aux1_baud: r.u8(),
            has_gripper: r.u16(),
            front_sonar: r.u16(),
            rear_sonar: r.u8(),
            low_battery_dv: r.u16(),
            rev_count: r.u16(),
            watchdog_ms: r.u16(),
            normal_mpacs: r.u8(),
            stall_val: r.u16(),
            stall_count_ms: r.u16(),
            joy_vel_mm_s: r.u16(),
            joy_rvel_deg_s: r.u16(),
            rot_vel_max_deg_s: r.u16(),
            trans_vel_max_mm_s: r.u16(),
            rot_accel_deg_s2: r.u16(),
            rot_decel_deg_s2: r.u16(),
            rot_kp: r.u16(),
            rot_kv: r.u16(),
            rot_ki: r.u16(),
            trans_accel_mm_s2: r.u16(),
            trans_decel_mm_s2: r.u16(),
            trans_kp: r.u16(),
            trans_kv: r.u16(),
            trans_ki: r.u16(),
            front_bumps: r.u8(),
            rear_bumps: r.u8(),
            charger: r.u8(),
            sonar_cycle_ms: r.u8(),
            auto_baud: r.u8(),
            has_gyro: r.u8(),
            drift_factor: r.i16(),
            aux2_baud: r.u8(),
            aux3_baud: r.u8(),
            ticks_mm: r.u16(),
            shutdown_volts_dv: r.u16(),
            firmware_version: r.str()?,
            gyro_cw: r.u16(),
            gyro_ccw: r.u16(),
            kinematics_delay_ms: r.u8(),
            lat_vel_top_mm_s: r.u16(),
            lat_acc_top_mm_s2: r.u16(),
            lat_vel_max_mm_s: r.u16(),
            lat_accel_mm_s2: r.u16(),
            lat_decel_mm_s2: r.u16(),
            powerbot_charge_threshold: r.u16(),
        })
    }

    /// Emit the CONFIG packet; return its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize> {
        let strings = [
            self.robot_class,
            self.subclass,
            self.serial_number,
            self.name,
            self.firmware_version,
        ];
        if strings.iter().any(|s| s.as_bytes().contains(&0)) {
            return Err(Error::Malformed);
        }
        let mut w = PacketWriter::new(buf, packet_id::CONFIG);
        w.put_cstr(self.robot_class);
        w.put_cstr(self.subclass);
        w.put_cstr(self.serial_number);
        w.put_u8(self.four_mots);
        for v in [
            self.rot_vel_top_deg_s,
            self.trans_vel_top_mm_s,
            self.rot_acc_top_deg_s2,
            self.trans_acc_top_mm_s2,
            self.pwm_max,
        ] {
            w.put_u16(v);
        }
        w.put_cstr(self.name);
        w.put_array([self.sip_cycle_ms, self.host_baud, self.aux1_baud]);
        w.put_u16(self.has_gripper);
        w.put_u16(self.front_sonar);
        w.put_u8(self.rear_sonar);
        w.put_u16(self.low_battery_dv);
        w.put_u16(self.rev_count);
        w.put_u16(self.watchdog_ms);
        w.put_u8(self.normal_mpacs);
        for v in [
            self.stall_val,
            self.stall_count_ms,
            self.joy_vel_mm_s,
            self.joy_rvel_deg_s,
            self.rot_vel_max_deg_s,
            self.trans_vel_max_mm_s,
            self.rot_accel_deg_s2,
            self.rot_decel_deg_s2,
            self.rot_kp,
            self.rot_kv,
            self.rot_ki,
            self.trans_accel_mm_s2,
            self.trans_decel_mm_s2,
            self.trans_kp,
            self.trans_kv,
            self.trans_ki,
        ] {
            w.put_u16(v);
        }
        w.put_array([
            self.front_bumps,
            self.rear_bumps,
            self.charger,
            self.sonar_cycle_ms,
            self.auto_baud,
            self.has_gyro,
        ]);
        w.put_i16(self.drift_factor);
        w.put_array([self.aux2_baud, self.aux3_baud]);
        w.put_u16(self.ticks_mm);
        w.put_u16(self.shutdown_volts_dv);
        w.put_cstr(self.firmware_version);
        w.put_u16(self.gyro_cw);
        w.put_u16(self.gyro_ccw);
        w.put_u8(self.kinematics_delay_ms);
        for v in [
            self.lat_vel_top_mm_s,
            self.lat_acc_top_mm_s2,
            self.lat_vel_max_mm_s,
            self.lat_accel_mm_s2,
            self.lat_decel_mm_s2,
            self.powerbot_charge_threshold,
        ] {
            w.put_u16(v);
        }
        w.finish()
    }
}

/// Any packet a server sends, typed where this crate knows it.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum ServerPacket<'a> {
    /// The echo of SYNC0 (0) or SYNC1 (1).
    SyncEcho(u8),
    /// The SYNC2 reply.
    Sync2(Sync2Reply<'a>),
    /// A standard SIP.
    Sip(Sip),
    /// A CONFIG packet.
    Config(Config<'a>),
    /// Any other packet, with its data verbatim.
    Raw {
        /// Packet id.
        id: u8,
        /// Everything between ID and checksum.
        data: &'a [u8],
    },
}

impl<'a> ServerPacket<'a> {
    /// Parse a checked server packet (the checksum is the caller's business).
    pub fn parse<T: AsRef<[u8]>>(frame: &'a Frame<T>) -> Result<Self> {
        Self::parse_parts(frame.id(), frame.data())
    }

    /// Parse a server packet from its id and data.
    // (Inline on 64-bit hosts only, as `Receiver::poll`.)
    #[cfg_attr(target_pointer_width = "64", inline)]
    pub fn parse_parts(id: u8, data: &'a [u8]) -> Result<Self> {
        Ok(match id {
            packet_id::SYNC0 | packet_id::SYNC1 if data.is_empty() => ServerPacket::SyncEcho(id),
            packet_id::SYNC2 => ServerPacket::Sync2(Sync2Reply::parse_data(data)?),
            packet_id::SIP_STOPPED | packet_id::SIP_MOVING => {
                ServerPacket::Sip(Sip::parse_data(id, data)?)
            }
            packet_id::CONFIG => ServerPacket::Config(Config::parse_data(data)?),
            _ => ServerPacket::Raw { id, data },
        })
    }

    /// Return the packet id.
    pub fn id(&self) -> u8 {
        match self {
            ServerPacket::SyncEcho(id) => *id,
            ServerPacket::Sync2(_) => packet_id::SYNC2,
            ServerPacket::Sip(s) => s.id(),
            ServerPacket::Config(_) => packet_id::CONFIG,
            ServerPacket::Raw { id, .. } => *id,
        }
    }

    /// Emit the packet; return its length.
    pub fn emit(&self, buf: &mut [u8]) -> Result<usize> {
        match self {
            ServerPacket::SyncEcho(id) => PacketWriter::new(buf, *id).finish(),
            ServerPacket::Sync2(s) => s.emit(buf),
            ServerPacket::Sip(s) => s.emit(buf),
            ServerPacket::Config(c) => c.emit(buf),
            ServerPacket::Raw { id, data } => {
                let mut w = PacketWriter::new(buf, *id);
                w.put_slice(data);
                w.finish()
            }
        }
    }
}

#[cfg(test)]
mod test {
    use super::*;

    /// Spec §5.3, verified against ARIA.
    #[rustfmt::skip]
    pub const SIP_EXAMPLE: [u8; 47] = [
        0xFA, 0xFB, 0x2C, 0x32, 0xE8, 0x03, 0xF4, 0x01, 0x00, 0x04, 0x5F, 0x00, 0x69, 0x00,
        0x82, 0x00, 0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x02, 0x00, 0xDC, 0x05, 0x01, 0x88,
        0x13, 0x00, 0x00, 0x00, 0xFF, 0xFF, 0x82, 0x00, 0x00, 0x10, 0x00, 0x00, 0x00, 0x00,
        0x00, 0x81, 0x00, 0x7B, 0x99,
    ];

    /// Spec §2.1: SYNC2 reply from MobileSim / Pioneer / p3dx-sh.
    #[rustfmt::skip]
    const SYNC2_EXAMPLE: [u8; 32] = [
        0xFA, 0xFB, 0x1D, 0x02, 0x4D, 0x6F, 0x62, 0x69, 0x6C, 0x65, 0x53, 0x69, 0x6D, 0x00,
        0x50, 0x69, 0x6F, 0x6E, 0x65, 0x65, 0x72, 0x00, 0x70, 0x33, 0x64, 0x78, 0x2D, 0x73,
        0x68, 0x00, 0x06, 0xDA,
    ];

    fn sip_example() -> Sip {
        let mut sonar = Vec::new();
        sonar
            .push(SonarReading {
                number: 0,
                range_mm: 1500,
            })
            .unwrap();
        sonar
            .push(SonarReading {
                number: 1,
                range_mm: 5000,
            })
            .unwrap();
        Sip {
            moving: false,
            xpos: 1000,
            ypos: 500,
            thpos_4096: 1024,
            left_vel_mm_s: 95,
            right_vel_mm_s: 105,
            battery_dv: 130,
            stall_bumpers: StallBumpers(0),
            control: 0,
            flags: Flags(0x001F),
            compass_2deg: 0,
            sonar,
            tail: SipTail::mobilesim(130, 16),
        }
    }

    #[test]
    fn test_parse_sip_example() {
        let frame = Frame::new_checked(&SIP_EXAMPLE[..]).unwrap();
        assert!(frame.verify_checksum());
        assert_eq!(frame.total_len(), 47);
        let ServerPacket::Sip(sip) = ServerPacket::parse(&frame).unwrap() else {
            panic!("not a SIP");
        };
        assert_eq!(sip, sip_example());
        assert!(sip.flags.motors_enabled());
        assert!((1..=4).all(|n| sip.flags.sonar_array(n)));
        assert!(!sip.flags.estop_pressed());
        assert!(!sip.stall_bumpers.stalled());
    }

    #[test]
    fn test_emit_sip_example() {
        let mut buf = [0xA5u8; 64];
        let n = sip_example().emit(&mut buf).unwrap();
        assert_eq!(&buf[..n], &SIP_EXAMPLE);
        assert_eq!(buf[n], 0xA5);
    }

    #[test]
    fn test_sync2_both_ways() {
        let frame = Frame::new_checked(&SYNC2_EXAMPLE[..]).unwrap();
        assert!(frame.verify_checksum());
        let reply = Sync2Reply {
            name: "MobileSim",
            class: "Pioneer",
            subclass: "p3dx-sh",
        };
        assert_eq!(ServerPacket::parse(&frame), Ok(ServerPacket::Sync2(reply)));
        let mut buf = [0xA5u8; 40];
        let n = reply.emit(&mut buf).unwrap();
        assert_eq!(&buf[..n], &SYNC2_EXAMPLE);
    }

    #[test]
    fn test_sync_echoes() {
        for (id, bytes) in [
            (0u8, [0xFA, 0xFB, 3, 0, 0, 0]),
            (1, [0xFA, 0xFB, 3, 1, 0, 1]),
        ] {
            let frame = Frame::new_checked(&bytes[..]).unwrap();
            assert_eq!(ServerPacket::parse(&frame), Ok(ServerPacket::SyncEcho(id)));
            let mut buf = [0u8; 8];
            let n = ServerPacket::SyncEcho(id).emit(&mut buf).unwrap();
            assert_eq!(&buf[..n], &bytes);
        }
    }

    #[test]
    fn sip_tail_stops_at_any_group() {
        let full = sip_example();
        let mut buf = [0u8; 64];
        let n = full.emit(&mut buf).unwrap();
        let data = &buf[4..n - 2];
        // Cut the data after the fixed part and each group; each prefix parses.
        let fixed = 19 + 3 * 2;
        for cut in fixed..=data.len() {
            let sip = Sip::parse_data(0x32, &data[..cut]).unwrap();
            assert_eq!(sip.xpos, 1000);
            assert_eq!(sip.tail.io.is_some(), cut >= fixed + 5);
            assert_eq!(sip.tail.state_of_charge_pct.is_some(), cut == data.len());
        }
        assert_eq!(
            Sip::parse_data(0x32, &data[..fixed - 1]),
            Err(Error::Truncated)
        );
    }

    #[test]
    fn sip_bits() {
        let sb = StallBumpers(StallBumpers::BOTH_STALLED | (0b10101 << 9) | (0b11 << 1));
        assert!(sb.left_stalled() && sb.right_stalled());
        assert_eq!(sb.front_bumpers(), 0b10101);
        assert_eq!(sb.rear_bumpers(), 0b11);
        let f = Flags(Flags::MOTORS | (1 << 1) | Flags::ESTOP);
        assert!(f.motors_enabled() && f.sonar_array(1) && !f.sonar_array(2));
        assert!(f.estop_pressed() && !f.e_stall() && !f.sonar_array(0) && !f.sonar_array(5));
    }

    #[test]
    fn too_many_sonar_readings() {
        let mut data = [0u8; 18 + 1 + 3 * 33];
        data[18] = 33;
        assert_eq!(Sip::parse_data(0x32, &data), Err(Error::Malformed));
    }

    pub fn config_example() -> Config<'static> {
        Config {
            robot_class: "Pioneer",
            subclass: "p3dx-sh",
            serial_number: "SIM",
            rot_vel_top_deg_s: 500,
            trans_vel_top_mm_s: 2200,
            rot_acc_top_deg_s2: 100,
            trans_acc_top_mm_s2: 1000,
            pwm_max: 1000,
            name: "robot1",
            sip_cycle_ms: 100,
            front_sonar: 1,
            rear_sonar: 1,
            watchdog_ms: 2000,
            rot_vel_max_deg_s: 100,
            trans_vel_max_mm_s: 1000,
            rot_accel_deg_s2: 100,
            rot_decel_deg_s2: 100,
            trans_accel_mm_s2: 300,
            trans_decel_mm_s2: 600,
            sonar_cycle_ms: 40,
            auto_baud: 2,
            drift_factor: -12,
            firmware_version: "S.0",
            powerbot_charge_threshold: 7,
            ..Config::default()
        }
    }

    #[test]
    fn config_round_trip_and_truncation() {
        let cfg = config_example();
        let mut buf = [0xA5u8; 200];
        let n = cfg.emit(&mut buf).unwrap();
        let frame = Frame::new_checked(&buf[..n]).unwrap();
        assert!(frame.verify_checksum());
        assert_eq!(ServerPacket::parse(&frame), Ok(ServerPacket::Config(cfg)));
        // Truncated anywhere: still parses, missing fields are 0 / "".
        let data = frame.data();
        for cut in 0..data.len() {
            let c = Config::parse_data(&data[..cut]).unwrap();
            if cut < 8 {
                assert_eq!(c.trans_vel_top_mm_s, 0);
            }
        }
        let c = Config::parse_data(&data[..data.len() - 2]).unwrap();
        assert_eq!(c.powerbot_charge_threshold, 0);
        assert_eq!(c.trans_decel_mm_s2, 600);
        assert_eq!(c.subclass, "p3dx-sh");
    }

    #[test]
    fn unknown_packets_are_raw() {
        let data = [1, 2, 3, 4, 5, 6, 7, 8];
        assert_eq!(
            ServerPacket::parse_parts(0x90, &data),
            Ok(ServerPacket::Raw {
                id: 0x90,
                data: &data
            })
        );
        // SYNC0 id with data is not an echo.
        assert!(matches!(
            ServerPacket::parse_parts(0, &[1]),
            Ok(ServerPacket::Raw { .. })
        ));
    }
}

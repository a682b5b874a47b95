//! The messages. Variant and field order is the wire schema (postcard is not
//! self-describing): append only, and bump [`crate::PROTOCOL_VERSION`] on any change.

use postcard::experimental::max_size::MaxSize;
use serde::{Deserialize, Serialize};

/// The most robots a mission can hold.
pub const MAX_ROBOTS: usize = 8;

/// The sender id of an operator station (robots use 1..=255).
pub const OPERATOR_ID: u8 = 0;

/// A point in the world frame, millimetres.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PointMm {
    /// mm.
    pub x_mm: i32,
    /// mm.
    pub y_mm: i32,
}

/// A point in the world frame, micrometres (consensus estimates, exact to 1 µm).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct PointUm {
    /// µm.
    pub x_um: i32,
    /// µm.
    pub y_um: i32,
}

/// What a robot is doing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum Phase {
    /// Connecting to its Pioneer.
    Connecting,
    /// Agreeing on goals with its neighbours.
    Agreeing,
    /// Driving to its goal under P control.
    Driving,
    /// Driving with obstacle avoidance active.
    Avoiding,
    /// At its goal, holding.
    Arrived,
    /// Stopped on command.
    Stopped,
    /// Stopped for a fault (stale or implausible inputs).
    Fault,
}

/// A robot's broadcast of its own state. Sender and sequence are in the frame header.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct NeighbourState {
    /// The sender's clock when the state was taken, ms.
    pub time_ms: u32,
    /// Position of the centre of rotation, world frame.
    pub pose_mm: PointMm,
    /// Heading, world frame, milliradians counter-clockwise from +x.
    pub heading_mrad: i16,
    /// The hand point `r + L (cos θ, sin θ)`, world frame.
    pub hand_mm: PointMm,
    /// Linear velocity, mm/s.
    pub vel_mm_s: i16,
    /// Angular velocity, milliradians/s, counter-clockwise.
    pub rot_vel_mrad_s: i16,
    /// What the robot is doing.
    pub phase: Phase,
    /// The goal it is driving to, once agreed.
    pub goal_mm: Option<PointMm>,
}

/// One round of the distributed goal agreement.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct ConsensusGoal {
    /// The mission revision (formation and graph) this round belongs to.
    pub revision: u32,
    /// Round number k of `x[k]`.
    pub round: u32,
    /// The sender's estimate `x_i[k]` of its own goal.
    pub estimate_um: PointUm,
    /// The sender considers the agreement converged.
    pub converged: bool,
}

/// Per-robot controller gains.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Gains {
    /// k_v of `v = k_v Δr cos Δθ`, 1/s × 1000.
    pub k_v_milli: u16,
    /// k_ω of `ω = k_ω Δθ`, 1/s × 1000.
    pub k_w_milli: u16,
}

/// A formation and its communication graph, sent by an operator station so a new
/// formation needs no reflashing.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Mission {
    /// Revision; higher replaces lower.
    pub revision: u32,
    /// How many of the slots below are used (1..=[`MAX_ROBOTS`]).
    pub robot_count: u8,
    /// Robot ids, slot order (1..=255, distinct).
    pub robot_ids: [u8; MAX_ROBOTS],
    /// Weighted directed adjacency, × 1000: `adjacency_milli[i][j] = a_ij > 0` means robot
    /// in slot i hears the robot in slot j (an edge j → i). The diagonal must be 0.
    pub adjacency_milli: [[u16; MAX_ROBOTS]; MAX_ROBOTS],
    /// Formation offsets δ_i, world frame.
    pub offsets_mm: [PointMm; MAX_ROBOTS],
    /// Hand distance L, mm (100 in the paper).
    pub hand_distance_mm: u16,
    /// Controller gains, slot order.
    pub gains: [Gains; MAX_ROBOTS],
    /// Operating speed limit below the robot's own, mm/s (0 = the robot's).
    pub max_vel_mm_s: u16,
    /// Operating turn-rate limit below the robot's own, mrad/s (0 = the robot's).
    pub max_rot_vel_mrad_s: u16,
    /// Consensus step ε × 10⁶ (0 = let each robot pick `1 / (2 Δmax)`).
    pub epsilon_micro: u32,
}

impl Mission {
    /// A mission of these robots, in slot order (the first [`MAX_ROBOTS`]), with nothing
    /// else chosen yet: no edges, zero offsets, the paper's hand distance (100 mm),
    /// default gains, the robots' own speed limits, and ε left to each robot. Fill in
    /// what differs.
    pub fn of_robots(revision: u32, ids: &[u8]) -> Mission {
        let mut robot_ids = [0; MAX_ROBOTS];
        let n = ids.len().min(MAX_ROBOTS);
        robot_ids[..n].copy_from_slice(&ids[..n]);
        Mission {
            revision,
            robot_count: n as u8,
            robot_ids,
            adjacency_milli: [[0; MAX_ROBOTS]; MAX_ROBOTS],
            offsets_mm: [PointMm::default(); MAX_ROBOTS],
            hand_distance_mm: 100,
            gains: [Gains::default(); MAX_ROBOTS],
            max_vel_mm_s: 0,
            max_rot_vel_mrad_s: 0,
            epsilon_micro: 0,
        }
    }

    /// Check the invariants a decoder cannot: slot count, distinct non-zero ids, zero
    /// diagonal, no edges to unused slots.
    pub fn validate(&self) -> bool {
        let n = usize::from(self.robot_count);
        if n == 0 || n > MAX_ROBOTS {
            return false;
        }
        let ids = &self.robot_ids[..n];
        if ids.contains(&OPERATOR_ID) || (0..n).any(|i| ids[i + 1..].contains(&ids[i])) {
            return false;
        }
        (0..MAX_ROBOTS).all(|i| {
            (0..MAX_ROBOTS).all(|j| {
                let w = self.adjacency_milli[i][j];
                w == 0 || (i != j && i < n && j < n)
            })
        })
    }

    /// Return the slot of a robot id.
    pub fn slot_of(&self, id: u8) -> Option<usize> {
        self.robot_ids[..usize::from(self.robot_count).min(MAX_ROBOTS)]
            .iter()
            .position(|&r| r == id)
    }
}

/// An operator's fleet-wide command.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize, MaxSize)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub enum FleetCommand {
    /// Start the mission of this revision.
    Start {
        /// Mission revision to run.
        revision: u32,
    },
    /// Stop every robot now (fleet-wide emergency stop).
    StopAll,
}

/// The message kinds, as carried in the header.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[repr(u8)]
pub enum Kind {
    /// [`NeighbourState`].
    NeighbourState = 1,
    /// [`ConsensusGoal`].
    ConsensusGoal = 2,
    /// [`Mission`].
    Mission = 3,
    /// [`FleetCommand`].
    FleetCommand = 4,
}

impl Kind {
    /// Return the kind for a header byte.
    pub const fn from_u8(v: u8) -> Option<Kind> {
        match v {
            1 => Some(Kind::NeighbourState),
            2 => Some(Kind::ConsensusGoal),
            3 => Some(Kind::Mission),
            4 => Some(Kind::FleetCommand),
            _ => None,
        }
    }
}

/// Any message.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
#[allow(clippy::large_enum_variant)] // one message at a time, on the stack
pub enum Message {
    /// A robot's state.
    NeighbourState(NeighbourState),
    /// A consensus round.
    ConsensusGoal(ConsensusGoal),
    /// A mission.
    Mission(Mission),
    /// A fleet command.
    FleetCommand(FleetCommand),
}

impl Message {
    /// Return the kind.
    pub const fn kind(&self) -> Kind {
        match self {
            Message::NeighbourState(_) => Kind::NeighbourState,
            Message::ConsensusGoal(_) => Kind::ConsensusGoal,
            Message::Mission(_) => Kind::Mission,
            Message::FleetCommand(_) => Kind::FleetCommand,
        }
    }
}

/// The longest payload of any kind.
pub const MAX_PAYLOAD: usize = max(
    max(
        NeighbourState::POSTCARD_MAX_SIZE,
        ConsensusGoal::POSTCARD_MAX_SIZE,
    ),
    max(Mission::POSTCARD_MAX_SIZE, FleetCommand::POSTCARD_MAX_SIZE),
);

const fn max(a: usize, b: usize) -> usize {
    if a > b { a } else { b }
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn a_mission_of_robots_is_valid_and_takes_at_most_the_slots_there_are() {
        let m = Mission::of_robots(2, &[4, 7, 9]);
        assert_eq!((m.revision, m.robot_count), (2, 3));
        assert_eq!(&m.robot_ids[..4], &[4, 7, 9, 0]);
        assert_eq!(m.slot_of(9), Some(2));
        assert!(m.validate());
        let ids: [u8; 10] = core::array::from_fn(|i| i as u8 + 1);
        let m = Mission::of_robots(1, &ids);
        assert_eq!(usize::from(m.robot_count), MAX_ROBOTS);
        assert_eq!(m.slot_of(9), None);
        assert!(m.validate());
    }
}

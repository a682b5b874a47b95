//! The trace: every robot's true pose, speeds and phase every 100 ms, in chunks that
//! are never moved.

use super::*;

/// Every robot's samples, time-major: row `k` holds each robot's `k`-th sample, in
/// robot order ([`Traces::of`] gives one robot's).
///
/// The rows go into chunks of about 1 MiB that are never moved: a thousand traces grown
/// one vector each would all double in the same step (at 12.8 s, 25.6 s, ...: megabytes
/// copied and as many fresh pages faulted in at once, 10 to 100 ms each time),
/// and each sample time would write a cache line in each of them. Here a sample time
/// writes one run of memory, and a new chunk comes every few seconds.
#[derive(Debug, Clone)]
pub struct Traces {
    /// Robots per row.
    pub(super) robots: usize,
    /// Rows per chunk.
    pub(super) rows_per_chunk: usize,
    pub(super) chunks: Vec<Vec<Sample>>,
}

impl Traces {
    /// The chunks' size, in samples (of 64 bytes).
    const CHUNK_SAMPLES: usize = 16 * 1024;

    /// Empty, for `robots` robots; `rows` is how many sample times there will be at most
    /// (a chunk holds no more).
    pub(super) fn new(robots: usize, rows: usize) -> Self {
        let rows_per_chunk = (Self::CHUNK_SAMPLES / robots.max(1)).clamp(1, rows.max(1));
        Self::with_rows_per_chunk(robots, rows_per_chunk)
    }

    pub(super) fn with_rows_per_chunk(robots: usize, rows_per_chunk: usize) -> Self {
        Traces {
            robots,
            rows_per_chunk,
            chunks: Vec::new(),
        }
    }

    /// Append the next sample: each row's, robot by robot in robot order.
    pub(super) fn push(&mut self, s: Sample) {
        let per_chunk = self.rows_per_chunk * self.robots;
        match self.chunks.last_mut() {
            Some(c) if c.len() < per_chunk => c.push(s),
            _ => {
                let mut c = Vec::with_capacity(per_chunk);
                c.push(s);
                self.chunks.push(c);
            }
        }
    }

    /// How many sample times.
    pub fn len(&self) -> usize {
        let samples: usize = self.chunks.iter().map(Vec::len).sum();
        samples / self.robots.max(1)
    }

    /// No samples yet.
    pub fn is_empty(&self) -> bool {
        self.chunks.is_empty()
    }

    /// Robot `i`'s samples, in time order (none for a robot that is not there: a row's
    /// stride would otherwise run into the next row's robots).
    pub fn of(&self, i: usize) -> impl Iterator<Item = &Sample> + Clone + '_ {
        let n = self.robots;
        let chunks = if i < n { &self.chunks[..] } else { &[] };
        chunks.iter().flat_map(move |c| c.iter().skip(i).step_by(n))
    }
}

/// One sample of one robot.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize)]
pub struct Sample {
    /// Time, s.
    pub t_s: f64,
    /// True pose: x m, y m, heading rad.
    pub x_m: f64,
    /// m.
    pub y_m: f64,
    /// rad.
    pub th_rad: f64,
    /// Actual forward speed, m/s.
    pub v_m_s: f64,
    /// Actual turn rate, rad/s.
    pub w_rad_s: f64,
    /// The Node's phase.
    pub phase: Phase,
    /// FO membership of the last avoidance step.
    pub front: f64,
}

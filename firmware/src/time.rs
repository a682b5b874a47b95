//! Time as a value: the firmware never reads a clock. Boards and host-sim pass the current
//! [`Instant`] into every call, so the same code runs on a Cortex-M timer, in lockstep
//! virtual time, and on a fake clock in tests.

use core::fmt;
use core::ops::{Add, Sub};

/// A point in time, in milliseconds since an arbitrary epoch (usually boot).
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Instant {
    ms: u64,
}

/// A span of time in milliseconds.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, Hash, Default)]
#[cfg_attr(feature = "defmt", derive(defmt::Format))]
pub struct Duration {
    ms: u64,
}

impl Instant {
    /// The epoch.
    pub const ZERO: Instant = Instant { ms: 0 };

    /// Make an instant from milliseconds since the epoch.
    pub const fn from_millis(ms: u64) -> Self {
        Instant { ms }
    }

    /// Return the milliseconds since the epoch.
    pub const fn as_millis(self) -> u64 {
        self.ms
    }

    /// Return the time elapsed from `earlier` to `self`, or zero if `earlier` is later.
    pub const fn saturating_since(self, earlier: Instant) -> Duration {
        Duration {
            ms: self.ms.saturating_sub(earlier.ms),
        }
    }

    /// Return the instant `d` before `self`, or the epoch if that is earlier. A time `t`
    /// is at most `d` before `self` (`self.saturating_since(t) <= d`) exactly when
    /// `t >= self.saturating_sub(d)`.
    pub const fn saturating_sub(self, d: Duration) -> Instant {
        Instant {
            ms: self.ms.saturating_sub(d.ms),
        }
    }
}

impl Duration {
    /// No time.
    pub const ZERO: Duration = Duration { ms: 0 };

    /// Make a duration from milliseconds.
    pub const fn from_millis(ms: u64) -> Self {
        Duration { ms }
    }

    /// Make a duration from seconds.
    pub const fn from_secs(s: u64) -> Self {
        Duration {
            ms: s.saturating_mul(1000),
        }
    }

    /// Return the duration in milliseconds.
    pub const fn as_millis(self) -> u64 {
        self.ms
    }
}

impl Add<Duration> for Instant {
    type Output = Instant;
    fn add(self, d: Duration) -> Instant {
        Instant {
            ms: self.ms.saturating_add(d.ms),
        }
    }
}

impl Sub<Instant> for Instant {
    type Output = Duration;
    fn sub(self, earlier: Instant) -> Duration {
        self.saturating_since(earlier)
    }
}

impl Add for Duration {
    type Output = Duration;
    fn add(self, d: Duration) -> Duration {
        Duration {
            ms: self.ms.saturating_add(d.ms),
        }
    }
}

impl fmt::Display for Instant {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}.{:03}s", self.ms / 1000, self.ms % 1000)
    }
}

impl fmt::Display for Duration {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(f, "{}ms", self.ms)
    }
}

#[cfg(test)]
mod test {
    use super::*;

    #[test]
    fn arithmetic_saturates() {
        let a = Instant::from_millis(100);
        let b = Instant::from_millis(250);
        assert_eq!(b - a, Duration::from_millis(150));
        assert_eq!(a - b, Duration::ZERO);
        assert_eq!(
            Instant::from_millis(u64::MAX) + Duration::from_secs(1),
            Instant::from_millis(u64::MAX)
        );
    }

    #[test]
    fn at_most_d_before_is_at_or_after_the_saturating_sub() {
        let ms = [0, 1, 99, 100, 101, 250, 1000, u64::MAX - 1, u64::MAX];
        for now in ms.map(Instant::from_millis) {
            for d in ms.map(Duration::from_millis) {
                for t in ms.map(Instant::from_millis) {
                    assert_eq!(
                        now.saturating_since(t) <= d,
                        t >= now.saturating_sub(d),
                        "{now} {d} {t}"
                    );
                }
            }
        }
    }
}

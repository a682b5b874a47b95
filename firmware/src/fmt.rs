//! Logging facade (embassy style): forwards to `defmt` when the `defmt` feature is on and
//! compiles to nothing otherwise, so the library never needs a logger on the host.
#![allow(unused_macros)]

macro_rules! trace {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")]
        ::defmt::trace!($($t)*);
    }};
}

macro_rules! debug {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")]
        ::defmt::debug!($($t)*);
    }};
}

macro_rules! info {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")]
        ::defmt::info!($($t)*);
    }};
}

macro_rules! warn {
    ($($t:tt)*) => {{
        #[cfg(feature = "defmt")]
        ::defmt::warn!($($t)*);
    }};
}

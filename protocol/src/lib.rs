//! Robot-to-robot messages. Not implemented yet (issue 3): this crate is empty so the
//! workspace layout is in place.
#![cfg_attr(not(test), no_std)]
#![deny(unsafe_code)]

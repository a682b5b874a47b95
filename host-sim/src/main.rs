//! `host-sim`: run the paper's experiments against simulated Pioneers, and ARIA tools.
//! The command line lives in [`cli`]; the work in the `host_sim` library.
use std::process::ExitCode;

mod cli;

/// jemalloc on Linux (see host-sim/Cargo.toml for why).
#[cfg(target_os = "linux")]
#[global_allocator]
static ALLOC: tikv_jemallocator::Jemalloc = tikv_jemallocator::Jemalloc;

fn main() -> ExitCode {
    cli::main()
}

//! host-sim command-line tool.
fn main() {}

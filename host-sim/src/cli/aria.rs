//! `host-sim aria`: decode and encode ARIA packets by hand.
use std::io::Read;

use host_sim::aria::{self, Direction};

use super::Outcome;

#[derive(clap::Subcommand)]
pub enum Cmd {
    /// Decode a byte stream given as hex (arguments, or stdin when there are none).
    Decode {
        /// Who sent the bytes: ids mean different things in each direction.
        #[arg(long, value_enum, default_value = "server")]
        from: Direction,
        /// Hex bytes, e.g. `FA FB 03 00 00 00`.
        hex: Vec<String>,
    },
    /// Encode a command, e.g. `"VEL 300"`, and print its bytes as hex.
    Encode {
        /// The command and its argument.
        command: Vec<String>,
    },
}

pub fn main(cmd: Cmd) -> Result<Outcome, String> {
    match cmd {
        Cmd::Decode { from, hex } => {
            let text = if hex.is_empty() {
                let mut s = String::new();
                std::io::stdin()
                    .read_to_string(&mut s)
                    .map_err(|e| e.to_string())?;
                s
            } else {
                hex.join(" ")
            };
            let bytes = aria::parse_hex(&aria::select_log(&text, from))?;
            print!("{}", aria::decode(&bytes, from));
        }
        Cmd::Encode { command } => {
            let bytes = aria::encode(&command.join(" "))?;
            println!("{}", aria::hex(&bytes));
        }
    }
    Ok(Outcome::Done)
}

//! `host-sim`: the desktop command-line tool.
use std::io::Read;
use std::process::ExitCode;

use clap::{Parser, Subcommand};
use host_sim::aria::{self, Direction};

#[derive(Parser)]
#[command(
    name = "host-sim",
    version,
    about = "Pioneer simulation and ARIA tools"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// ARIA packet tools.
    Aria {
        #[command(subcommand)]
        cmd: AriaCmd,
    },
}

#[derive(Subcommand)]
enum AriaCmd {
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

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match cli.cmd {
        Cmd::Aria {
            cmd: AriaCmd::Decode { from, hex },
        } => {
            let text = if hex.is_empty() {
                let mut s = String::new();
                std::io::stdin()
                    .read_to_string(&mut s)
                    .map(|_| s)
                    .map_err(|e| e.to_string())
            } else {
                Ok(hex.join(" "))
            };
            text.and_then(|t| aria::parse_hex(&t))
                .map(|b| print!("{}", aria::decode(&b, from)))
        }
        Cmd::Aria {
            cmd: AriaCmd::Encode { command },
        } => aria::encode(&command.join(" ")).map(|b| println!("{}", aria::hex(&b))),
    };
    match result {
        Ok(()) => ExitCode::SUCCESS,
        Err(e) => {
            eprintln!("host-sim: {e}");
            ExitCode::from(2)
        }
    }
}

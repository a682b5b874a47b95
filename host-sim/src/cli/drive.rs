//! `host-sim drive`: one robot's firmware on this machine against a real Pioneer or an
//! ARCOS TCP endpoint.
use std::path::PathBuf;

use host_sim::drive::{self, DriveOptions, Endpoint};
use host_sim::scenario::Scenario;

use super::{Outcome, make_dir, write};

#[derive(clap::Args)]
pub struct Args {
    /// The scenario the robot belongs to (start pose, goal or formation).
    scenario: String,
    /// Which robot of the scenario this is.
    #[arg(long, default_value_t = 1)]
    id: u8,
    /// ARCOS TCP endpoint, HOST:PORT.
    #[arg(long, conflicts_with = "serial")]
    tcp: Option<String>,
    /// Serial port of the Pioneer (e.g. /dev/ttyUSB0).
    #[arg(long)]
    serial: Option<String>,
    /// Serial baud rate.
    #[arg(long, default_value_t = 9600)]
    baud: u32,
    /// UDP address for neighbour frames (e.g. 0.0.0.0:9101).
    #[arg(long)]
    udp: Option<String>,
    /// A neighbour's UDP address (repeat; a broadcast address works too).
    #[arg(long)]
    peer: Vec<String>,
    /// Give up after this many seconds.
    #[arg(long, default_value_t = 300.0)]
    duration: f64,
    /// Output folder for the report and trace.
    #[arg(long, default_value = "out")]
    out: PathBuf,
    /// Record every byte both ways (readable by `aria decode`).
    #[arg(long)]
    log_bytes: Option<PathBuf>,
    /// The fleet's radio key: 32 raw bytes or 64 hex digits (the file the robots were
    /// built with). Required for a serial port or a TCP endpoint off loopback; without
    /// it a loopback simulator is driven with the public simulation key.
    #[arg(long)]
    key_file: Option<PathBuf>,
}

pub fn main(a: Args) -> Result<Outcome, String> {
    let sc = Scenario::load(&a.scenario)?;
    let endpoint = match (a.tcp, a.serial) {
        (Some(t), _) => Endpoint::Tcp(t),
        (None, Some(s)) => Endpoint::Serial(s, a.baud),
        (None, None) => Endpoint::Tcp("127.0.0.1:8101".into()),
    };
    let key = drive::fleet_key(&endpoint, a.key_file.as_deref())?;
    if a.key_file.is_none() {
        println!("radio: the public simulation key ({endpoint} is loopback)");
    }
    let id = a.id;
    let opts = DriveOptions {
        scenario: sc.clone(),
        id,
        endpoint,
        key,
        udp_listen: a.udp,
        peers: a.peer,
        duration_s: a.duration,
        log_bytes: a.log_bytes,
        verbose: true,
    };
    let rep = drive::drive(&opts, || false)?;
    make_dir(&a.out)?;
    let base = a.out.join(format!("{}-robot{id}", sc.name));
    let json = serde_json::to_string_pretty(&rep).map_err(|e| e.to_string())?;
    write(&base.with_extension("json"), &json)?;
    write(
        &a.out.join(format!("{}-robot{id}-trace.csv", sc.name)),
        &drive::trace_csv(&rep),
    )?;
    let Some(r) = rep.robots.first() else {
        return Err("the drive report holds no robot".into());
    };
    println!(
        "robot {id}: {} in {:.1} s, goal {:?}, final {:?} (by odometry); {} bad packet(s) on the line; radio in/refused/out {:?}{}",
        if rep.success {
            "arrived"
        } else {
            "did not arrive"
        },
        rep.duration_s,
        r.agreed_goal,
        r.final_pos,
        rep.bad_packets,
        rep.radio_frames,
        if rep.radio_refused.is_empty() {
            String::new()
        } else {
            format!(
                " (refused or dropped: {})",
                host_sim::report::counts_text(&rep.radio_refused, "")
            )
        }
    );
    // (Not arriving is a drive that ran and failed, exit 1, like a run that fails; bad
    // input and I/O errors are exit 2.)
    Ok(if rep.success {
        Outcome::Done
    } else {
        Outcome::Failed("the robot did not arrive")
    })
}

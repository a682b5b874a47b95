//! `host-sim serve`: a real-time simulation in which every robot listens on TCP the way
//! MobileSim does (127.0.0.1:8101, 8102, … for robots 1, 2, …) and behaves like a real
//! ARCOS robot to any client: handshake, CONFIG, SIPs every 100 ms, the watchdog, CLOSE.
//! Robots with no client run the firmware Node internally, so ARIA programs and our
//! controller share one world. When a client connects, its robot's session starts afresh
//! (the internal Node is set aside); when the client's socket drops, the controller ends
//! the session (motors off, the robot stops) and the robot waits for the next client.
//!
//! An ARIA program connects with `-rh 127.0.0.1 -rrtp 8101`.

use std::cell::RefCell;
use std::io::{ErrorKind, Read, Write};
use std::net::{TcpListener, TcpStream};
use std::rc::Rc;
use std::time::{Duration as WallDuration, Instant as WallInstant};

use firmware::time::Instant;
use protocol::Phase;

use crate::sim::{Brain, Sim};

/// Bytes between a TCP client and its robot's simulated controller.
#[derive(Debug, Default)]
struct Pipe {
    /// From the client, for the controller.
    to_robot: Vec<u8>,
    /// From the controller, for the client.
    to_client: Vec<u8>,
}

/// A robot driven from outside: the Brain slot passes bytes to and from a socket.
struct External {
    pipe: Rc<RefCell<Pipe>>,
}

impl Brain for External {
    fn handle_aria(&mut self, _now: Instant, bytes: &[u8]) {
        self.pipe.borrow_mut().to_client.extend_from_slice(bytes);
    }
    fn poll_aria(&mut self, _now: Instant, out: &mut [u8]) -> usize {
        let mut p = self.pipe.borrow_mut();
        let n = p.to_robot.len().min(out.len());
        out[..n].copy_from_slice(&p.to_robot[..n]);
        p.to_robot.drain(..n);
        n
    }
    fn phase(&self) -> Phase {
        Phase::Driving
    }
    fn poll_at(&self) -> Instant {
        Instant::ZERO
    }
}

/// A robot whose client left: it says nothing until the next client.
struct Idle;

impl Brain for Idle {
    fn handle_aria(&mut self, _now: Instant, _bytes: &[u8]) {}
    fn poll_aria(&mut self, _now: Instant, _out: &mut [u8]) -> usize {
        0
    }
    fn phase(&self) -> Phase {
        Phase::Stopped
    }
    fn poll_at(&self) -> Instant {
        Instant::from_millis(u64::MAX)
    }
}

/// Options of `serve`.
#[derive(Debug, Clone)]
pub struct ServeOptions {
    /// Address to listen on.
    pub host: String,
    /// Port of robot 1; robot k listens on `port + k − 1`.
    pub port: u16,
    /// Stop after this much simulated time (None: run until killed).
    pub duration_s: Option<f64>,
    /// Simulated seconds per wall second (1 = real time).
    pub speed: f64,
    /// Record every client's bytes both ways in `FILE.<robot id>` (`aria decode` reads it).
    pub log_bytes: Option<std::path::PathBuf>,
}

struct Slot {
    listener: TcpListener,
    client: Option<TcpStream>,
    pipe: Rc<RefCell<Pipe>>,
    log: Option<std::fs::File>,
}

/// What happened during a serve run (for tests and the final summary).
#[derive(Debug, Clone, Default)]
pub struct ServeStats {
    /// Clients accepted, per robot.
    pub clients: Vec<u32>,
    /// Bytes from clients, per robot.
    pub bytes_in: Vec<u64>,
    /// Extra clients refused while one was connected.
    pub refused: u32,
}

/// Bind every robot's port; return the listeners' actual ports (useful with port 0).
pub fn bind(sim: &Sim, opts: &ServeOptions) -> std::io::Result<Vec<TcpListener>> {
    (0..sim.robots.len())
        .map(|k| {
            let port = if opts.port == 0 {
                0
            } else {
                opts.port + k as u16
            };
            let l = TcpListener::bind((opts.host.as_str(), port))?;
            l.set_nonblocking(true)?;
            Ok(l)
        })
        .collect()
}

/// Run the served simulation on already-bound listeners until the duration is up (or
/// `stop` returns true).
pub fn run(
    sim: &mut Sim,
    listeners: Vec<TcpListener>,
    opts: &ServeOptions,
    mut stop: impl FnMut(&Sim) -> bool,
) -> ServeStats {
    let n = sim.robots.len();
    let mut slots: Vec<Slot> = listeners
        .into_iter()
        .enumerate()
        .map(|(k, listener)| Slot {
            listener,
            client: None,
            pipe: Rc::new(RefCell::new(Pipe::default())),
            log: opts.log_bytes.as_ref().and_then(|p| {
                let mut name = p.as_os_str().to_owned();
                name.push(format!(".{}", sim.robots[k].id));
                std::fs::File::create(name).ok()
            }),
        })
        .collect();
    let mut stats = ServeStats {
        clients: vec![0; n],
        bytes_in: vec![0; n],
        refused: 0,
    };
    let start = WallInstant::now();
    let mut buf = [0u8; 4096];
    loop {
        if opts
            .duration_s
            .is_some_and(|d| sim.now_ms as f64 >= d * 1000.0)
            || stop(sim)
        {
            return stats;
        }
        for (k, slot) in slots.iter_mut().enumerate() {
            // New clients: one per robot, as MobileSim.
            while let Ok((stream, _)) = slot.listener.accept() {
                if slot.client.is_some() {
                    stats.refused += 1;
                    drop(stream);
                    continue;
                }
                let _ = stream.set_nonblocking(true);
                let _ = stream.set_nodelay(true);
                slot.client = Some(stream);
                *slot.pipe.borrow_mut() = Pipe::default();
                stats.clients[k] += 1;
                sim.robots[k].pioneer.disconnect();
                sim.replace_brain(
                    k,
                    Box::new(External {
                        pipe: slot.pipe.clone(),
                    }),
                );
            }
            // Client bytes in; a closed or broken socket ends the session.
            let mut gone = false;
            if let Some(c) = slot.client.as_mut() {
                loop {
                    match c.read(&mut buf) {
                        Ok(0) => {
                            gone = true;
                            break;
                        }
                        Ok(m) => {
                            stats.bytes_in[k] += m as u64;
                            if let Some(f) = slot.log.as_mut() {
                                let _ = writeln!(f, "C: {}", crate::aria::hex(&buf[..m]));
                            }
                            slot.pipe.borrow_mut().to_robot.extend_from_slice(&buf[..m]);
                        }
                        Err(e) if e.kind() == ErrorKind::WouldBlock => break,
                        Err(e) if e.kind() == ErrorKind::Interrupted => continue,
                        Err(_) => {
                            gone = true;
                            break;
                        }
                    }
                }
            }
            if gone {
                slot.client = None;
                sim.robots[k].pioneer.disconnect();
                sim.replace_brain(k, Box::new(Idle));
            }
        }
        sim.step();
        for slot in &mut slots {
            let out = std::mem::take(&mut slot.pipe.borrow_mut().to_client);
            if let Some(c) = slot.client.as_mut()
                && !out.is_empty()
            {
                if let Some(f) = slot.log.as_mut() {
                    let _ = writeln!(f, "S: {}", crate::aria::hex(&out));
                }
                // A client too slow to read loses bytes, as a serial line would.
                let _ = c.write(&out);
            }
        }
        // Keep pace with the wall clock.
        let due = WallDuration::from_secs_f64(sim.now_ms as f64 / 1000.0 / opts.speed.max(1e-3));
        let elapsed = start.elapsed();
        if due > elapsed {
            std::thread::sleep(due - elapsed);
        }
    }
}

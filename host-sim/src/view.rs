//! The browser view: `serve --view HOST:PORT` serves a page that draws the world live (walls,
//! boxes, map lines and points, the robots with their phase, sonar cones, laser rays),
//! pushed to it as server-sent events every 100 ms of simulated time; `run --html` writes
//! one self-contained HTML replay of a run (play, pause, scrub, speed, trails, and the speed
//! plots of the paper's Fig. 10). Both are the same page (`view/page.html`), fed live or
//! from the run's trace.
//!
//! The HTTP server is tiny_http (small, synchronous, no async runtime in a simulator that
//! steps in one thread): a thread accepts requests; each event stream has a thread of its
//! own that writes what the simulation publishes.

use std::io::Write;
use std::net::SocketAddr;
use std::sync::mpsc::{self, Receiver, SyncSender};
use std::sync::{Arc, Mutex};

use serde_json::{Value, json};

use crate::sim::Sim;
use crate::world::Shape;

/// The page: a canvas, the controls, and the script that draws. `/*DATA*/` is replaced by
/// the replay's data (or `null`, live).
const PAGE: &str = include_str!("view/page.html");

/// Frames queued for a slow browser at most: past that it misses frames, not the server's
/// memory.
const QUEUED_FRAMES: usize = 16;

/// The world that does not move: obstacles, and each robot's id, body and sensor mounts.
pub fn world_json(sim: &Sim) -> Value {
    let obstacles: Vec<Value> = sim
        .obstacles()
        .iter()
        .map(|o| match o {
            Shape::Circle { c, r } => json!({ "circle": [c.x, c.y, r] }),
            Shape::Poly(p) => json!({ "poly": p.iter().map(|q| [q.x, q.y]).collect::<Vec<_>>() }),
        })
        .collect();
    let robots: Vec<Value> = sim
        .robots
        .iter()
        .map(|r| {
            let m = r.model;
            let mm = |v: u16| f64::from(v) / 1000.0;
            let sonar: Vec<[f64; 3]> = m
                .sonar
                .iter()
                .map(|s| {
                    [
                        f64::from(s.x_mm) / 1000.0,
                        f64::from(s.y_mm) / 1000.0,
                        f64::from(s.heading_deg).to_radians(),
                    ]
                })
                .collect();
            let laser = crate::mobilesim::LaserMount::of(m);
            json!({
                "id": r.id,
                "model": m.subtype,
                "radius": mm(m.footprint_radius_mm),
                "half_length": mm(m.footprint_half_length_mm),
                "half_width": mm(m.footprint_half_width_mm),
                "goal": r.goal,
                "sonar": sonar,
                "laser": [laser.x_mm / 1000.0, laser.y_mm / 1000.0],
            })
        })
        .collect();
    json!({ "obstacles": obstacles, "robots": robots })
}

/// The world now: each robot's pose, phase, speeds, sonar ranges and laser scan.
pub fn frame_json(sim: &Sim) -> Value {
    let robots: Vec<Value> = sim
        .robots
        .iter()
        .enumerate()
        .map(|(i, r)| {
            let (v, w) = r.pioneer.actual_velocity();
            let sonar: Vec<f64> = r
                .pioneer
                .latest_sonar_mm()
                .iter()
                .take(r.model.sonar.len().min(r.pioneer.sonar_count))
                .map(|&mm| f64::from(mm) / 1000.0)
                .collect();
            let laser = r.pioneer.last_scan().map(|(s, ranges)| {
                let bearings: Vec<f64> = (0..ranges.len())
                    .map(|k| s.bearing_deg(k).to_radians())
                    .collect();
                let ranges: Vec<f64> = ranges.iter().map(|&mm| f64::from(mm) / 1000.0).collect();
                json!({ "bearings": bearings, "ranges": ranges })
            });
            json!({
                "x": r.pose.0, "y": r.pose.1, "th": r.pose.2,
                "v": v, "w": w,
                "phase": format!("{:?}", sim.brains[i].phase()),
                "sonar": sonar,
                "laser": laser,
            })
        })
        .collect();
    json!({ "t": sim.now_ms as f64 / 1000.0, "robots": robots })
}

/// The most samples a replay embeds (robots × times); a longer run is thinned in time.
const MAX_REPLAY_SAMPLES: usize = 2_000_000;

/// A self-contained HTML replay of a finished run: the page with the world and the trace
/// inside it (no network, no other file).
pub fn replay_html(sim: &Sim) -> String {
    let n = sim.robots.len().max(1);
    let times = sim.traces.of(0).count();
    let stride = (n * times).div_ceil(MAX_REPLAY_SAMPLES).max(1);
    let robots: Vec<Value> = (0..sim.robots.len())
        .map(|k| {
            // t, x, y, θ, v, ω, phase: arrays, not objects, to keep the file small.
            let samples: Vec<Value> = sim
                .traces
                .of(k)
                .step_by(stride)
                .map(|p| {
                    let r3 = |v: f64| (v * 1000.0).round() / 1000.0;
                    json!([
                        r3(p.t_s),
                        r3(p.x_m),
                        r3(p.y_m),
                        r3(p.th_rad),
                        r3(p.v_m_s),
                        r3(p.w_rad_s),
                        format!("{:?}", p.phase)
                    ])
                })
                .collect();
            json!(samples)
        })
        .collect();
    let data = json!({
        "name": sim.scenario.name,
        "world": world_json(sim),
        "samples": robots,
    });
    // (`</` inside a script would end it: JSON strings never need it escaped otherwise.)
    let data = data.to_string().replace("</", "<\\/");
    PAGE.replacen("/*DATA*/null", &data, 1)
}

/// The live view's server: the page at `/`, the world and then a frame every 100 ms of
/// simulated time as server-sent events at `/events`.
pub struct View {
    addr: SocketAddr,
    shared: Arc<Shared>,
}

struct Shared {
    /// The latest world, for a browser that connects later.
    world: Mutex<Arc<String>>,
    /// One queue per open event stream.
    streams: Mutex<Vec<SyncSender<Arc<String>>>>,
}

impl std::fmt::Debug for View {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("View").field("addr", &self.addr).finish()
    }
}

impl View {
    /// Listen on `addr` (port 0: any free port) and serve in a thread of its own.
    pub fn bind(addr: &str) -> Result<View, String> {
        let server = tiny_http::Server::http(addr).map_err(|e| format!("--view {addr}: {e}"))?;
        let addr = server
            .server_addr()
            .to_ip()
            .ok_or_else(|| format!("--view {addr}: not an IP address"))?;
        let shared = Arc::new(Shared {
            world: Mutex::new(Arc::new("{}".into())),
            streams: Mutex::new(Vec::new()),
        });
        let for_thread = shared.clone();
        std::thread::spawn(move || accept(&server, &for_thread));
        Ok(View { addr, shared })
    }

    /// The address it listens on.
    pub fn local_addr(&self) -> SocketAddr {
        self.addr
    }

    /// Is any browser watching?
    pub fn watched(&self) -> bool {
        self.shared
            .streams
            .lock()
            .map(|s| !s.is_empty())
            .unwrap_or(false)
    }

    /// Set the world (sent to every browser, and to each that connects later).
    pub fn set_world(&self, world: &Value) {
        let text = Arc::new(format!("event: world\ndata: {world}\n\n"));
        if let Ok(mut w) = self.shared.world.lock() {
            *w = text.clone();
        }
        self.send(text);
    }

    /// Send a frame to every browser watching.
    pub fn publish(&self, frame: &Value) {
        self.send(Arc::new(format!("data: {frame}\n\n")));
    }

    fn send(&self, text: Arc<String>) {
        if let Ok(mut streams) = self.shared.streams.lock() {
            // A closed stream's queue refuses: it goes. A full one misses this frame.
            streams.retain(|s| {
                !matches!(
                    s.try_send(text.clone()),
                    Err(mpsc::TrySendError::Disconnected(_))
                )
            });
        }
    }
}

/// Answer requests until the process ends: the page, or an event stream.
fn accept(server: &tiny_http::Server, shared: &Arc<Shared>) {
    for request in server.incoming_requests() {
        match request.url() {
            "/" | "/index.html" => {
                let page = PAGE.replacen("/*DATA*/null", "null", 1);
                let header =
                    tiny_http::Header::from_bytes("Content-Type", "text/html; charset=utf-8")
                        .expect("a valid header");
                let _ = request.respond(tiny_http::Response::from_string(page).with_header(header));
            }
            "/events" => {
                let (tx, rx) = mpsc::sync_channel(QUEUED_FRAMES);
                let world = shared.world.lock().map(|w| w.clone()).ok();
                if let Some(w) = world {
                    let _ = tx.try_send(w);
                }
                if let Ok(mut s) = shared.streams.lock() {
                    s.push(tx);
                }
                let writer = request.into_writer();
                std::thread::spawn(move || stream(writer, rx));
            }
            _ => {
                let _ = request
                    .respond(tiny_http::Response::from_string("not found").with_status_code(404));
            }
        }
    }
}

/// Write an event stream: the header, then each text as it comes, until the browser goes.
fn stream(mut w: Box<dyn Write + Send>, rx: Receiver<Arc<String>>) {
    let head = "HTTP/1.1 200 OK\r\nContent-Type: text/event-stream\r\nCache-Control: no-cache\r\nConnection: keep-alive\r\n\r\n";
    if w.write_all(head.as_bytes())
        .and_then(|_| w.flush())
        .is_err()
    {
        return;
    }
    for text in rx {
        if w.write_all(text.as_bytes())
            .and_then(|_| w.flush())
            .is_err()
        {
            return;
        }
    }
}

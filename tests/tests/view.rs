//! The browser view in a real headless Chromium (`--features browser`; Debian's
//! `/usr/bin/chromium`): `serve --view`'s page loads with no console error and its robots
//! move between two screenshots; `run --html`'s replay loads with no console error, and
//! clicking the scrubber and the play button changes what is drawn. The screenshots are
//! left in `target/view-screenshots/` to be looked at.
#![cfg(feature = "browser")]
#![allow(missing_docs)]

use std::io::Write;
use std::net::TcpStream;
use std::path::PathBuf;
use std::sync::{Arc, Mutex, mpsc};
use std::time::Duration;

use headless_chrome::protocol::cdp::Page::CaptureScreenshotFormatOption;
use headless_chrome::protocol::cdp::types::Event;
use headless_chrome::{Browser, LaunchOptions, Tab};
use host_sim::scenario::Scenario;
use host_sim::serve::{self, ServeOptions};
use host_sim::sim::Sim;

fn browser() -> Browser {
    let path = PathBuf::from("/usr/bin/chromium");
    assert!(
        path.exists(),
        "the browser tests need Debian's chromium (apt-get install chromium)"
    );
    // (As root in a closed network: no sandbox, and none of Chromium's own connections.)
    let args: Vec<&std::ffi::OsStr> = [
        "--disable-gpu",
        "--disable-quic",
        "--no-first-run",
        "--disable-background-networking",
        "--disable-component-update",
        "--disable-sync",
    ]
    .iter()
    .map(std::ffi::OsStr::new)
    .collect();
    let opts = LaunchOptions::default_builder()
        .path(Some(path))
        .sandbox(false)
        .headless(true)
        .window_size(Some((960, 900)))
        .args(args)
        .idle_browser_timeout(Duration::from_secs(120))
        .build()
        .expect("launch options");
    Browser::new(opts).expect("chromium starts")
}

/// A tab whose console errors and uncaught exceptions are collected.
fn tab(browser: &Browser) -> (Arc<Tab>, Arc<Mutex<Vec<String>>>) {
    let tab = browser.new_tab().expect("a tab");
    let errors = Arc::new(Mutex::new(Vec::new()));
    let sink = errors.clone();
    tab.enable_runtime().expect("runtime events");
    tab.enable_log().expect("log events");
    tab.add_event_listener(Arc::new(move |e: &Event| {
        let text = match e {
            Event::RuntimeExceptionThrown(x) => Some(format!("{:?}", x.params.exception_details)),
            Event::RuntimeConsoleAPICalled(c)
                if format!("{:?}", c.params.Type)
                    .to_lowercase()
                    .contains("error") =>
            {
                Some(format!("console.error: {:?}", c.params.args))
            }
            Event::LogEntryAdded(l)
                if format!("{:?}", l.params.entry.level)
                    .to_lowercase()
                    .contains("error") =>
            {
                Some(format!("log: {}", l.params.entry.text))
            }
            _ => None,
        };
        if let Some(t) = text {
            sink.lock().unwrap().push(t);
        }
    }))
    .expect("a listener");
    (tab, errors)
}

fn shot(tab: &Tab, name: &str) -> Vec<u8> {
    let png = tab
        .capture_screenshot(CaptureScreenshotFormatOption::Png, None, None, true)
        .expect("a screenshot");
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../target/view-screenshots"
    ));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(dir.join(name), &png).unwrap();
    png
}

/// `window.view` as the page keeps it: frames drawn, time, robots' (x, y).
fn state(tab: &Tab) -> (u64, f64, Vec<(f64, f64)>) {
    let v = tab
        .evaluate(
            "JSON.stringify([view.frames, view.t, view.robots.map(r => [r[0], r[1]])])",
            false,
        )
        .expect("evaluate")
        .value
        .expect("a value");
    let s = v.as_str().expect("a string").to_string();
    let parsed: (u64, f64, Vec<(f64, f64)>) = serde_json::from_str(&s).expect("json");
    parsed
}

/// Robot 1 stands for an ARIA client with its laser on; robots 2 and 3 (our firmware) swap
/// past a box, their goals given.
const LIVE: &str = r#"
name = "live-view"
time_limit_s = 600
[controller]
algorithm = "nav"
[[robots]]
id = 1
model = "p3dx-sh"
start = [0.0, 0.0, 90.0]
goal = [0.0, 0.0]
[[robots]]
id = 2
model = "p3dx-sh"
start = [-2.0, 2.0, 0.0]
goal = [3.0, 2.2]
[[robots]]
id = 3
model = "p3at-sh"
start = [3.0, 2.0, 180.0]
goal = [-2.0, 1.8]
[[obstacles]]
type = "box"
center = [0.5, 3.2]
size = [0.6, 0.4]
"#;

#[test]
fn the_live_view_shows_the_robots_moving() {
    let (tx, rx) = mpsc::channel();
    let server = std::thread::spawn(move || {
        let sc = Scenario::from_toml(LIVE).unwrap();
        let mut sim = Sim::new(sc, 1).unwrap();
        let opts = ServeOptions {
            port: 0,
            duration_s: Some(14.0),
            view: Some("127.0.0.1:0".into()),
            ..ServeOptions::default()
        };
        let listeners = serve::bind(&sim, &opts).unwrap();
        let aria = listeners.ports().0[0];
        tx.send((listeners.view.as_ref().unwrap().local_addr(), aria))
            .unwrap();
        serve::run(&mut sim, listeners, &opts, |_| false);
    });
    let (addr, aria) = rx.recv().unwrap();
    // A client takes robot 1 and turns its laser on as ARIA does (the packets as the
    // protocol describes them): the view draws its rays.
    let mut client = TcpStream::connect(("127.0.0.1", aria)).unwrap();
    for p in [
        &[0xFA, 0xFB, 0x03, 0x00, 0x00, 0x00][..], // SYNC0
        &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01],     // SYNC1
        &[0xFA, 0xFB, 0x03, 0x02, 0x00, 0x02],     // SYNC2
        &[0xFA, 0xFB, 0x03, 0x01, 0x00, 0x01],     // OPEN
        &[0xFA, 0xFB, 0x06, 0x24, 0x1B, 0x5A, 0x00, 0x7E, 0x1B], // 36: −90°
        &[0xFA, 0xFB, 0x06, 0x25, 0x3B, 0x5A, 0x00, 0x7F, 0x3B], // 37: +90°
        &[0xFA, 0xFB, 0x06, 0x26, 0x3B, 0x64, 0x00, 0x8A, 0x3B], // 38: 1°
        &[0xFA, 0xFB, 0x06, 0x23, 0x3B, 0x02, 0x00, 0x25, 0x3B], // 35: on, extended
    ] {
        client.write_all(p).unwrap();
        std::thread::sleep(Duration::from_millis(150));
    }
    let browser = browser();
    let (tab, errors) = tab(&browser);
    tab.navigate_to(&format!("http://{addr}/"))
        .and_then(|t| t.wait_until_navigated())
        .expect("the page loads");
    std::thread::sleep(Duration::from_secs(3));
    let (frames1, t1, robots1) = state(&tab);
    let lasers = tab.evaluate("view.lasers", false).unwrap().value.unwrap();
    assert_eq!(lasers.as_u64(), Some(1), "robot 1's laser is drawn");
    let png1 = shot(&tab, "live-1.png");
    std::thread::sleep(Duration::from_secs(2));
    let (frames2, t2, robots2) = state(&tab);
    let png2 = shot(&tab, "live-2.png");
    assert!(frames1 >= 10, "{frames1} frames in 3 s");
    assert!(
        frames2 >= frames1 + 10 && t2 > t1 + 1.5,
        "{frames1}/{t1} → {frames2}/{t2}"
    );
    assert_eq!(robots1.len(), 3);
    let moved = robots1
        .iter()
        .zip(&robots2)
        .map(|(a, b)| (a.0 - b.0).hypot(a.1 - b.1))
        .fold(0.0, f64::max);
    assert!(
        moved > 0.3,
        "the robots moved {moved} m between the screenshots"
    );
    assert_ne!(png1, png2, "the two screenshots differ");
    assert!(
        errors.lock().unwrap().is_empty(),
        "{:?}",
        errors.lock().unwrap()
    );
    drop(client);
    server.join().unwrap();
}

#[test]
fn the_replay_scrubs_and_plays() {
    let sc = Scenario::load("case3").unwrap();
    let mut sim = Sim::new(sc, 1).unwrap();
    sim.run(|_| {});
    let html = host_sim::view::replay_html(&sim);
    let dir = PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../target/view-screenshots"
    ));
    std::fs::create_dir_all(&dir).unwrap();
    let file = dir.join("case3.html");
    std::fs::write(&file, html).unwrap();
    let browser = browser();
    let (tab, errors) = tab(&browser);
    tab.navigate_to(&format!("file://{}", file.display()))
        .and_then(|t| t.wait_until_navigated())
        .expect("the replay loads");
    // Pause at once, then go back to the start: a known first picture.
    tab.find_element("#play").unwrap().click().unwrap();
    tab.evaluate(
        "const s = document.getElementById('scrub'); s.value = 0; s.dispatchEvent(new Event('input'));",
        false,
    )
    .unwrap();
    let (_, t0, at0) = state(&tab);
    let png0 = shot(&tab, "replay-start.png");
    assert!(t0 < 0.5, "at the start: {t0}");
    // A click in the middle of the scrubber moves the replay to about half-way.
    tab.find_element("#scrub").unwrap().click().unwrap();
    std::thread::sleep(Duration::from_millis(300));
    let (_, t1, at1) = state(&tab);
    let png1 = shot(&tab, "replay-middle.png");
    assert!(t1 > 5.0, "the scrubber moved the replay to {t1} s");
    assert_ne!(at0, at1, "the robots are drawn elsewhere");
    assert_ne!(png0, png1, "the picture changed");
    // Play: time goes on by itself.
    tab.find_element("#play").unwrap().click().unwrap();
    std::thread::sleep(Duration::from_millis(1500));
    let (_, t2, _) = state(&tab);
    assert!(t2 > t1 + 0.5, "playing: {t1} → {t2}");
    shot(&tab, "replay-playing.png");
    assert!(
        errors.lock().unwrap().is_empty(),
        "{:?}",
        errors.lock().unwrap()
    );
}

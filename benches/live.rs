//! Live-node benchmark: event-to-estimate latency (p50, p99) and sustained events per second
//! with no loss, over iceoryx2 and over ROS 2 (RustDDS on loopback), with a 1000-point grid,
//! each beside the raw round trip of the same messages through a process that answers every
//! event with an estimate and a 1000-point likelihood without computing anything (the "pong").
//!
//!     cargo bench --bench live             (as root: the ROS 2 part enters its own network
//!                                           namespace; without it, only iceoryx2 is measured)
//!
//! Prints a table; the ratios estimator / pong are the transport-independent cost of the
//! analysis per event.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gbar::config::Config;
use gbar::event::{Event, Surface};
use gbar::live::{EstimateInput, EstimateSink, EventInput, EventSink, Incoming};
use gbar::msg::{AnnihilationEvent, GravityEstimate, Likelihood, Time};
use gbar::simulate::Simulator;
use gbar::transport::{iox2::Iox2, ros2::Ros2};

const GRID_POINTS: u32 = 1000;
const LATENCY_EVENTS: usize = 1000;
const WARMUP_EVENTS: usize = 50;
const THROUGHPUT_EVENTS: usize = 40_000;

fn config_text(domain: u16) -> String {
    let base = std::fs::read_to_string(Path::new(env!("CARGO_MANIFEST_DIR")).join("launch_configs/paper-walls.toml"))
        .unwrap()
        .replace("grid_points = 601", &format!("grid_points = {GRID_POINTS}"));
    format!("{base}\n[transport]\nros_domain_id = {domain}\n")
}

fn config(domain: u16) -> Config {
    Config::from_toml_str(&config_text(domain), gbar::config::Origin::Inline).unwrap()
}

#[derive(Clone, Copy, PartialEq)]
enum Kind {
    Iox2,
    Ros2,
}

/// The other process: `pong` (answers each event) or the real estimator.
fn start_peer(kind: Kind, pong: bool, tag: &str, dir: &Path) -> Child {
    let cfg = dir.join(format!("{tag}.toml"));
    std::fs::write(&cfg, config_text(domain(tag))).unwrap();
    let t = match kind {
        Kind::Iox2 => "iox2",
        Kind::Ros2 => "ros2",
    };
    let mut c = if pong {
        let mut c = Command::new(std::env::current_exe().unwrap());
        c.args(["--pong", t]);
        c
    } else {
        let mut c = Command::new(env!("CARGO_BIN_EXE_gbar"));
        c.args([
            "estimator",
            "--input",
            t,
            "--publish",
            t,
            "--exit-when-idle",
            "30",
            "--status-every",
            "0",
        ]);
        c
    };
    c.arg("--config")
        .arg(&cfg)
        .args(["--iox2-prefix", &format!("bench_{tag}_")])
        .stdin(Stdio::null())
        .stdout(Stdio::null())
        .stderr(Stdio::inherit())
        .spawn()
        .unwrap()
}

fn domain(tag: &str) -> u16 {
    40 + (tag.bytes().map(u16::from).sum::<u16>() % 50)
}

struct Client {
    sink: Box<dyn EventSink>,
    estimates: Box<dyn EstimateInput>,
    _iox: Option<Iox2>,
    _ros: Option<Ros2>,
}

fn client(kind: Kind, tag: &str) -> Client {
    match kind {
        Kind::Iox2 => {
            let n = Iox2::new(&format!("bench_{tag}_"), "bench_client").unwrap();
            Client {
                sink: Box::new(n.event_publisher().unwrap()),
                estimates: Box::new(n.estimate_subscriber().unwrap()),
                _iox: Some(n),
                _ros: None,
            }
        }
        Kind::Ros2 => {
            let mut n = Ros2::new(&config(domain(tag)), "/", "bench_client", Default::default()).unwrap();
            let sink = Box::new(n.event_publisher().unwrap());
            let estimates = Box::new(n.estimate_subscriber().unwrap());
            Client {
                sink,
                estimates,
                _iox: None,
                _ros: Some(n),
            }
        }
    }
}

/// Wait for an estimate that has received at least `n` events (Ok), or give the last one seen
/// after `timeout` of silence (Err).
#[allow(clippy::result_large_err)] // a test helper: the estimate last seen, returned on timeout
fn await_received(c: &mut Client, n: u64, timeout: Duration) -> Result<GravityEstimate, Option<GravityEstimate>> {
    let mut deadline = Instant::now() + timeout;
    let mut last = None;
    while Instant::now() < deadline {
        if let Some(e) = c.estimates.estimates(Duration::from_millis(50)).unwrap().last() {
            if e.n_received >= n {
                return Ok(*e);
            }
            last = Some(*e);
            deadline = Instant::now() + timeout;
        }
    }
    Err(last)
}

fn wall_events(n: usize) -> Vec<Event> {
    let (events, _) = Simulator::from_config(&config(0)).simulate(5, 4 * n as u64);
    let v: Vec<Event> = events
        .iter()
        .map(|e| e.event)
        .filter(|e| e.surface == Surface::Wall)
        .take(n)
        .collect();
    assert_eq!(v.len(), n);
    v
}

fn wait_for_peer(c: &mut Client) {
    let start = Instant::now();
    while c.sink.readers() < 1 {
        assert!(start.elapsed() < Duration::from_secs(30), "the peer did not connect");
        std::thread::sleep(Duration::from_millis(10));
    }
    // The state topics too (latched initial estimate).
    await_received(c, 0, Duration::from_secs(30)).expect("the peer publishes");
}

/// Latencies (µs) of one event → its estimate, one at a time.
fn latencies(c: &mut Client, events: &[Event]) -> Vec<f64> {
    let mut out = Vec::with_capacity(events.len());
    for (i, e) in events.iter().enumerate() {
        let t0 = Instant::now();
        c.sink
            .event(&AnnihilationEvent::from_event(1, i as u64, Time::now(), e))
            .unwrap();
        c.sink.flush().unwrap();
        await_received(c, i as u64 + 1, Duration::from_secs(10)).expect("an answer");
        if i >= WARMUP_EVENTS {
            out.push(t0.elapsed().as_secs_f64() * 1e6);
        }
    }
    out.sort_by(f64::total_cmp);
    out
}

fn pct(v: &[f64], p: f64) -> f64 {
    v[((v.len() - 1) as f64 * p).round() as usize]
}

/// Events per second sustained: all sent as fast as accepted, until the peer has them all.
fn throughput(c: &mut Client, events: &[Event]) -> (f64, GravityEstimate) {
    let t0 = Instant::now();
    for (i, e) in events.iter().enumerate() {
        c.sink
            .event(&AnnihilationEvent::from_event(1, i as u64, Time::now(), e))
            .unwrap();
        if i % 64 == 63 {
            c.sink.flush().unwrap();
        }
    }
    c.sink.flush().unwrap();
    // Lost events never arrive: stop after 5 s without progress and report what was received.
    let last = match await_received(c, events.len() as u64, Duration::from_secs(5)) {
        Ok(e) => e,
        Err(Some(e)) => e,
        Err(None) => panic!("no estimate at all"),
    };
    (last.n_received as f64 / t0.elapsed().as_secs_f64(), last)
}

fn measure(kind: Kind, id: &str, name: &str, dir: &Path) {
    let lat_events = wall_events(LATENCY_EVENTS + WARMUP_EVENTS);
    let thr_events = wall_events(THROUGHPUT_EVENTS);
    let mut rows = Vec::new();
    for pong in [true, false] {
        let who = if pong { "pong (raw transport)" } else { "gbar estimator" };
        let tag = format!("{id}_{}_lat", if pong { "pong" } else { "est" });
        let mut peer = start_peer(kind, pong, &tag, dir);
        let mut c = client(kind, &tag);
        wait_for_peer(&mut c);
        let l = latencies(&mut c, &lat_events);
        let _ = peer.kill();
        let _ = peer.wait();
        drop(c);
        let tag = format!("{id}_{}_thr", if pong { "pong" } else { "est" });
        let mut peer = start_peer(kind, pong, &tag, dir);
        let mut c = client(kind, &tag);
        wait_for_peer(&mut c);
        let (rate, last) = throughput(&mut c, &thr_events);
        let _ = peer.kill();
        let _ = peer.wait();
        rows.push((who, pct(&l, 0.5), pct(&l, 0.99), rate, last.n_received, last.n_missing));
    }
    println!(
        "\n{name}: {GRID_POINTS}-point grid, exact mode; latency over {LATENCY_EVENTS} events, throughput over {THROUGHPUT_EVENTS}"
    );
    println!(
        "  {:<22} {:>10} {:>10} {:>14} {:>10} {:>8}",
        "peer", "p50 µs", "p99 µs", "events/s", "received", "missing"
    );
    for (who, p50, p99, rate, n, miss) in &rows {
        println!("  {who:<22} {p50:>10.1} {p99:>10.1} {rate:>14.0} {n:>10} {miss:>8}");
    }
    let (p, e) = (&rows[0], &rows[1]);
    println!(
        "  ratio estimator/pong: p50 {:.2}, p99 {:.2}, throughput {:.3}",
        e.1 / p.1,
        e.2 / p.2,
        e.3 / p.3
    );
}

/// The pong process: answers each event with an estimate (n_received = events so far) and a
/// likelihood of the grid's size, computing nothing.
fn pong(kind: &str, config_path: &Path, prefix: &str) {
    let text = std::fs::read_to_string(config_path).unwrap();
    let cfg = Config::from_toml_str(&text, gbar::config::Origin::Inline).unwrap();
    type Ports = (Option<Iox2>, Option<Ros2>, Box<dyn EventInput>, Box<dyn EstimateSink>);
    let (_i, _r, mut input, mut sink): Ports = if kind == "iox2" {
        let n = Iox2::new(prefix, "bench_pong").unwrap();
        let i = Box::new(n.event_subscriber().unwrap());
        let s = Box::new(n.estimate_publisher(GRID_POINTS as usize).unwrap());
        (Some(n), None, i, s)
    } else {
        let mut n = Ros2::new(&cfg, "/", "bench_pong", Default::default()).unwrap();
        let i = Box::new(n.event_subscriber().unwrap());
        let s = Box::new(n.estimate_publisher().unwrap());
        (None, Some(n), i, s)
    };
    let mut count = 0u64;
    let mut e = GravityEstimate::empty(Time::now(), 1);
    let mut l = Likelihood {
        stamp: Time::now(),
        run_id: 1,
        n_used: 0,
        g_first_m_s2: 8.81,
        g_step_m_s2: 0.002,
        likelihood: vec![0.0; GRID_POINTS as usize],
    };
    sink.publish(&e, &l).unwrap();
    let mut buf = Vec::new();
    let mut idle = Instant::now();
    while idle.elapsed() < Duration::from_secs(30) {
        buf.clear();
        input.wait(Duration::from_millis(100), &mut buf).unwrap();
        let n = buf.iter().filter(|m| matches!(m, Incoming::Event(_))).count() as u64;
        if n > 0 {
            idle = Instant::now();
            count += n;
            e.n_received = count;
            e.stamp = Time::now();
            l.n_used = count;
            sink.publish(&e, &l).unwrap();
        }
    }
}

fn enter_private_network() -> bool {
    if unsafe { libc::unshare(libc::CLONE_NEWNET) } != 0 {
        return false;
    }
    Command::new("ip")
        .args(["link", "set", "lo", "up"])
        .status()
        .is_ok_and(|s| s.success())
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    if args.get(1).map(String::as_str) == Some("--pong") {
        let kind = &args[2];
        let get = |flag: &str| {
            args.iter()
                .position(|a| a == flag)
                .map(|i| args[i + 1].clone())
                .unwrap()
        };
        pong(kind, &PathBuf::from(get("--config")), &get("--iox2-prefix"));
        return;
    }
    if args.iter().any(|a| a == "--list") {
        return; // `cargo bench -- --list`
    }
    let dir = tempfile::tempdir().unwrap();
    measure(Kind::Iox2, "iox2", "iceoryx2", dir.path());
    if enter_private_network() {
        measure(
            Kind::Ros2,
            "ros2",
            "ROS 2 (RustDDS, loopback, own network namespace)",
            dir.path(),
        );
    } else {
        println!("\nROS 2: skipped (needs root for a private network namespace: DDS is never run on real interfaces)");
    }
}

//! The helpers every test area shares: the shipped presets, quadrature and χ² checks, the
//! `gbar` binary and the node commands, processes with their output in files, unique iceoryx2
//! prefixes, private network namespaces for DDS, and the reference estimate of a simulation.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

use gbar::config::Config;
use gbar::estimate::Accumulator;
use gbar::event::Event;
use gbar::msg::{AnnihilationEvent, Time};
use gbar::simulate::Simulator;

/// The `gbar` binary built for these tests, as a command.
pub(crate) fn gbar() -> Command {
    Command::new(gbar_bin())
}

/// Path of a shipped preset in launch_configs/.
pub(crate) fn preset_path(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("launch_configs")
        .join(name)
}

/// A shipped preset, validated.
pub(crate) fn preset(name: &str) -> Config {
    Config::load(&preset_path(name)).unwrap_or_else(|e| panic!("{e}"))
}

/// Gauss–Legendre rule on [a, b].
pub(crate) fn gl(n: usize, a: f64, b: f64) -> Vec<(f64, f64)> {
    let (x, w) = gbar::numerics::gauss_legendre(n);
    x.iter()
        .zip(&w)
        .map(|(x, w)| (0.5 * (a + b) + 0.5 * (b - a) * x, 0.5 * (b - a) * w))
        .collect()
}

/// Pearson χ² of observed counts against expected counts; bins expected below 5 are pooled
/// into one. Returns (χ², degrees of freedom).
/// Composite Simpson's weight of lattice point `k` of `n` (even) intervals, in units of h/3.
pub(crate) fn simpson_weight(k: usize, n: usize) -> f64 {
    if k == 0 || k == n {
        1.0
    } else if k % 2 == 1 {
        4.0
    } else {
        2.0
    }
}

pub(crate) fn chi2(observed: &[f64], expected: &[f64]) -> (f64, usize) {
    let (mut o_pool, mut e_pool) = (0.0, 0.0);
    let mut chi2 = 0.0;
    let mut bins = 0usize;
    for (&o, &e) in observed.iter().zip(expected) {
        if e < 5.0 {
            o_pool += o;
            e_pool += e;
        } else {
            chi2 += (o - e) * (o - e) / e;
            bins += 1;
        }
    }
    if e_pool >= 5.0 {
        chi2 += (o_pool - e_pool) * (o_pool - e_pool) / e_pool;
        bins += 1;
    }
    (chi2, bins.saturating_sub(1))
}

/// Upper bound for a χ² with `dof` degrees of freedom that a correct model exceeds with
/// probability below about 1e-4 (normal approximation plus margin: dof + 4.5 √(2 dof)).
pub(crate) fn chi2_limit(dof: usize) -> f64 {
    dof as f64 + 4.5 * (2.0 * dof as f64).sqrt()
}

pub(crate) fn gbar_bin() -> &'static str {
    env!("CARGO_BIN_EXE_gbar")
}

/// The project venv's Python with the peers' packages (installed by ./scripts/test).
pub(crate) fn python() -> PathBuf {
    let p = std::env::var_os("GBAR_PYTHON")
        .map(PathBuf::from)
        .unwrap_or_else(|| Path::new(env!("CARGO_MANIFEST_DIR")).join(".venv/bin/python"));
    assert!(
        p.exists(),
        "{} not found: run ./scripts/test, which installs the Python peers (python/requirements.txt) into .venv",
        p.display()
    );
    p
}

pub(crate) fn peer(name: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("python/peers").join(name)
}

/// Move this test (and every process it starts) into a network namespace of its own with only
/// loopback up: DDS discovery then cannot reach any real interface.
pub(crate) fn enter_private_network() {
    let r = unsafe { libc::unshare(libc::CLONE_NEWNET) };
    assert_eq!(
        r,
        0,
        "DDS tests need a network namespace of their own (unshare(CLONE_NEWNET), as root): {}",
        std::io::Error::last_os_error()
    );
    let st = Command::new("ip")
        .args(["link", "set", "lo", "up"])
        .status()
        .expect("ip runs");
    assert!(st.success(), "ip link set lo up failed");
}

/// `gbar echo WHAT --count COUNT --timeout TIMEOUT_S` over iceoryx2 prefix `p`.
pub(crate) fn echo_cmd(what: &str, count: &str, timeout_s: &str, p: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args([
        "echo",
        what,
        "--count",
        count,
        "--timeout",
        timeout_s,
        "--iox2-prefix",
        p,
    ]);
    c
}

/// A unique iceoryx2 prefix per test and process.
pub(crate) fn prefix(test: &str) -> String {
    format!("gbt_{test}_{}_", std::process::id())
}

/// A process whose stdout and stderr go to files (no pipe can fill up and block it).
pub(crate) struct Proc {
    name: String,
    child: Child,
    out: PathBuf,
    err: PathBuf,
}

impl Proc {
    pub(crate) fn start(dir: &Path, name: &str, cmd: &mut Command) -> Proc {
        let out = dir.join(format!("{name}.out"));
        let err = dir.join(format!("{name}.err"));
        let child = cmd
            .stdin(Stdio::null())
            .stdout(std::fs::File::create(&out).unwrap())
            .stderr(std::fs::File::create(&err).unwrap())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {name}: {e}"));
        Proc {
            name: name.to_string(),
            child,
            out,
            err,
        }
    }

    /// Wait for a successful exit within `timeout`; returns stdout. Kills and panics (with
    /// stderr) otherwise.
    pub(crate) fn finish(mut self, timeout: Duration) -> String {
        let status = self.wait(timeout);
        let err = std::fs::read_to_string(&self.err).unwrap_or_default();
        assert!(
            status.success(),
            "{} failed ({status}):\n{err}{}",
            self.name,
            self.others_stderr()
        );
        std::fs::read_to_string(&self.out).unwrap()
    }

    /// Wait for the exit within `timeout` (killed and panics otherwise); (exit code, stdout,
    /// stderr), for a test of what a failure says.
    pub(crate) fn finish_any(mut self, timeout: Duration) -> (Option<i32>, String, String) {
        let status = self.wait(timeout);
        let out = std::fs::read_to_string(&self.out).unwrap_or_default();
        let err = std::fs::read_to_string(&self.err).unwrap_or_default();
        (status.code(), out, err)
    }

    /// The exit status within `timeout`; kills and panics (with stderr) otherwise.
    fn wait(&mut self, timeout: Duration) -> std::process::ExitStatus {
        let deadline = Instant::now() + timeout;
        loop {
            if let Some(status) = self.child.try_wait().unwrap() {
                return status;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                let _ = self.child.wait();
                let err = std::fs::read_to_string(&self.err).unwrap_or_default();
                panic!("{} did not finish within {timeout:?}:\n{err}", self.name);
            }
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// SIGKILL, and wait for the end.
    /// Wait until the process's stderr contains `text` (a peer's `ready`), at most `timeout`.
    pub(crate) fn wait_for_stderr(&self, text: &str, timeout: Duration) {
        let start = std::time::Instant::now();
        while !self.stderr_contains(&[text]) {
            assert!(
                start.elapsed() < timeout,
                "{} did not print `{text}` within {timeout:?}",
                self.name
            );
            std::thread::sleep(Duration::from_millis(20));
        }
    }

    /// Whether the process has printed one of `texts` on stderr.
    pub(crate) fn stderr_contains(&self, texts: &[&str]) -> bool {
        let err = std::fs::read_to_string(&self.err).unwrap_or_default();
        texts.iter().any(|t| err.contains(t))
    }

    /// Whether the process is still running.
    pub(crate) fn running(&mut self) -> bool {
        matches!(self.child.try_wait(), Ok(None))
    }

    pub(crate) fn kill(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }

    /// The process id.
    pub(crate) fn pid(&self) -> u32 {
        self.child.id()
    }

    /// Send `signal` (e.g. `libc::SIGTERM`).
    pub(crate) fn signal(&self, signal: i32) {
        // SAFETY: kill(2) on our own child's pid.
        unsafe {
            libc::kill(self.child.id() as i32, signal);
        }
    }

    /// The stderr so far of the other processes started in the same directory (for a failure
    /// message: what the peers saw).
    fn others_stderr(&self) -> String {
        let mut out = String::new();
        let Some(dir) = self.err.parent() else { return out };
        let Ok(entries) = std::fs::read_dir(dir) else {
            return out;
        };
        let mut paths: Vec<PathBuf> = entries
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| p.extension().is_some_and(|x| x == "err") && *p != self.err)
            .collect();
        paths.sort();
        for p in paths {
            let text = std::fs::read_to_string(&p).unwrap_or_default();
            let tail: Vec<&str> = text.lines().rev().take(12).collect();
            out += &format!("\n--- {} (last lines) ---\n", p.display());
            for l in tail.iter().rev() {
                out += l;
                out += "\n";
            }
        }
        out
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

/// The events `gbar simulate --seed S --atoms N` writes, and `gbar estimate`'s result on them.
pub(crate) fn reference(config: &Config, seed: u64, atoms: u64) -> (Vec<Event>, Accumulator) {
    let (events, _) = Simulator::from_config(config).simulate(seed, atoms);
    let events: Vec<Event> = events.iter().map(|e| e.event).collect();
    let mut acc = Accumulator::from_config(config);
    acc.add_batch(&events);
    (events, acc)
}

pub(crate) fn write_csv(dir: &Path, config: &Config, seed: u64, atoms: u64) -> PathBuf {
    let (events, _) = Simulator::from_config(config).simulate(seed, atoms);
    let path = dir.join("events.csv");
    let mut f = std::fs::File::create(&path).unwrap();
    gbar::io::csv::write_events(&mut f, &events).unwrap();
    path
}

/// The checks every final estimate passes against its reference: the counts of used and disk
/// events, nothing missing, ǧ to 1e-12. Returns the JSON for further checks.
pub(crate) fn assert_estimate_matches(json: &str, reference: &Accumulator) -> serde_json::Value {
    let v: serde_json::Value = serde_json::from_str(json.trim()).unwrap_or_else(|e| panic!("{e}: {json}"));
    let c = reference.counts();
    let e = reference.estimate().unwrap();
    assert_eq!(v["n_used"], c.used, "{v}");
    assert_eq!(v["n_disk"], c.disk, "{v}");
    assert_eq!(v["n_missing"], 0, "{v}");
    let g = v["g_mean_m_s2"].as_f64().unwrap();
    assert!(
        (g - e.g_mean_m_s2).abs() <= 1e-12 * e.g_mean_m_s2.abs(),
        "{g} vs {}",
        e.g_mean_m_s2
    );
    v
}

/// The estimator's final JSON equals the reference: same counts, no duplicate, ǧ and σ to 1e-12.
pub(crate) fn assert_same_estimate(json: &str, reference: &Accumulator) {
    let v = assert_estimate_matches(json, reference);
    let e = reference.estimate().unwrap();
    assert_eq!(v["n_duplicate"], 0, "{v}");
    let s = v["g_std_m_s2"].as_f64().unwrap();
    assert!(
        (s - e.g_std_m_s2).abs() <= 1e-12 * e.g_std_m_s2,
        "{s} vs {}",
        e.g_std_m_s2
    );
}

pub(crate) fn message(run_id: u32, event_id: u64, e: &Event) -> AnnihilationEvent {
    AnnihilationEvent::from_event(run_id, event_id, Time::now(), e)
}

pub(crate) const ATOMS: u64 = 3000;
pub(crate) const SEED: u64 = 77;

/// `gbar estimator --config path` reading and publishing on iceoryx2 under `prefix`, leaving
/// `idle_s` seconds after its last event and printing its final report as JSON.
pub(crate) fn iox2_estimator_cmd(path: &Path, prefix: &str, idle_s: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["estimator", "--config"]).arg(path).args([
        "--input",
        "iox2",
        "--publish",
        "iox2",
        "--exit-when-idle",
        idle_s,
        "--json",
        "--iox2-prefix",
        prefix,
    ]);
    c
}

/// `gbar source --config path` of `atoms` atoms of the run `seed` on iceoryx2 under `prefix`,
/// waiting up to `wait_s` seconds for one reader.
pub(crate) fn iox2_source_cmd(path: &Path, prefix: &str, atoms: u64, seed: u64, wait_s: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["source", "--config"]).arg(path).args([
        "--atoms",
        &atoms.to_string(),
        "--seed",
        &seed.to_string(),
        "--transport",
        "iox2",
        "--wait-for-readers",
        "1",
        "--wait-timeout",
        wait_s,
        "--iox2-prefix",
        prefix,
    ]);
    c
}

pub(crate) fn estimator_cmd(input: &str, publish: &str) -> Command {
    estimator_cmd_idle(input, publish, "2")
}

/// [`estimator_cmd`] that leaves after `idle_s` seconds without events.
pub(crate) fn estimator_cmd_idle(input: &str, publish: &str, idle_s: &str) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["estimator", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args([
            "--input",
            input,
            "--publish",
            publish,
            "--exit-when-idle",
            idle_s,
            "--json",
        ]);
    c
}

pub(crate) fn source_cmd(transport: &str, readers: usize) -> Command {
    source_cmd_atoms(transport, readers, ATOMS)
}

pub(crate) fn source_cmd_atoms(transport: &str, readers: usize, atoms: u64) -> Command {
    let mut c = Command::new(gbar_bin());
    c.args(["source", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .args(["--atoms", &atoms.to_string(), "--seed", &SEED.to_string()])
        .args(["--transport", transport, "--wait-for-readers", &readers.to_string()])
        .args(["--wait-timeout", "20"]);
    c
}

/// The estimator fed by a peer that sends no end of run (the Python publishers): it stops on
/// its own with the run still open, says so and exits with code 4; returns its JSON.
pub(crate) fn finish_open_run(est: Proc) -> String {
    let (code, out, err) = est.finish_any(Duration::from_secs(60));
    let j: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}\n{err}"));
    assert!(j["run_state"].as_str().unwrap().starts_with("RUN OPEN"), "{j}");
    assert_eq!(j["complete"], false);
    assert_eq!(code, Some(4), "{err}");
    out
}

/// A Cyclone DDS reader of /rosout in `domain` (the Python peer), printing each Log line as JSON
/// until one contains `until`. Inside a private network namespace only.
pub(crate) fn rosout_reader(dir: &Path, domain: &str, until: &str) -> Proc {
    Proc::start(
        dir,
        "py_rosout",
        Command::new(python()).arg(peer("dds_peer.py")).args([
            "read-rosout",
            "--domain",
            domain,
            "--until",
            until,
            "--timeout",
            "40",
        ]),
    )
}

/// The /rosout line whose message is `msg`, from the JSON lines of [`rosout_reader`].
pub(crate) fn rosout_line(lines: &str, msg: &str) -> serde_json::Value {
    let logs: Vec<serde_json::Value> = lines.lines().map(|l| serde_json::from_str(l).unwrap()).collect();
    logs.iter()
        .find(|l| l["msg"] == msg)
        .unwrap_or_else(|| panic!("no `{msg}` on /rosout: {logs:?}"))
        .clone()
}

/// The topics of the node's writers (or readers) in `graph` (the JSON of `dds_peer.py graph`), each with its USER_DATA.
pub(crate) fn node_endpoints(graph: &serde_json::Value, writers: bool) -> Vec<(String, String)> {
    let (gids, kind) = if writers {
        ("writers", "publications")
    } else {
        ("readers", "subscriptions")
    };
    graph["node"][gids]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(|g| graph[kind].get(g.as_str().unwrap()))
        .map(|e| {
            (
                e["topic"].as_str().unwrap().to_string(),
                e["user_data"].as_str().unwrap().to_string(),
            )
        })
        .collect()
}

/// A Cyclone DDS peer (`dds_peer.py graph`) that waits (30 s at most) until node `name` lists
/// writers of the topics `writes` and readers of `reads` that discovery knows, then prints the
/// graph. (A count of endpoints would not do: they are discovered in any order.)
pub(crate) fn graph_peer(domain: &str, name: &str, writes: &[&str], reads: &[&str]) -> Command {
    let mut c = Command::new(python());
    c.arg(peer("dds_peer.py")).args([
        "graph",
        "--domain",
        domain,
        "--node",
        name,
        "--writes",
        &writes.join(","),
        "--reads",
        &reads.join(","),
        "--timeout",
        "30",
    ]);
    c
}

/// The graph a [`graph_peer`] printed; panics with it if the peer did not find the node with
/// its endpoints.
pub(crate) fn graph_of(peer: Proc) -> serde_json::Value {
    let (code, out, err) = peer.finish_any(Duration::from_secs(60));
    let g: serde_json::Value = serde_json::from_str(out.trim()).unwrap_or_else(|e| panic!("{e}: {out}\n{err}"));
    assert_eq!(code, Some(0), "the node and its endpoints not found: {g:#}\n{err}");
    g
}

//! Bad input to the `gbar` binary: an event file that gives no estimate, arguments that would
//! overflow a time or an allocation, configurations out of range, and awkward CSV files (byte
//! order mark, a non-UTF-8 byte, a huge field). Each is run as a user would, and must end with
//! a clear message and its exit code: 2 for refused input, 3 for "no estimate".
//!
//! Every process runs under an address-space limit and a deadline, so that a regression fails
//! the test quickly instead of hanging or taking the machine's memory.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use crate::preset_path;

/// Address space a refused command may use (ulimit -v, KiB): far more than gbar needs to
/// refuse, far less than the machine has.
const MEMORY_LIMIT_KIB: u64 = 4 << 20;
/// How long a command may take.
const DEADLINE: Duration = Duration::from_secs(60);

struct Output {
    code: Option<i32>,
    stdout: String,
    stderr: String,
    /// Size of stderr in bytes.
    stderr_len: usize,
}

/// Run `gbar args…` in `dir` with stdout and stderr in files, under [`MEMORY_LIMIT_KIB`] and
/// [`DEADLINE`] (killed and panics past it).
fn gbar_in(dir: &Path, args: &[OsString]) -> Output {
    let out = dir.join("stdout");
    let err = dir.join("stderr");
    let mut child = Command::new("sh")
        .arg("-c")
        .arg(format!("ulimit -v {MEMORY_LIMIT_KIB} && exec \"$0\" \"$@\""))
        .arg(env!("CARGO_BIN_EXE_gbar"))
        .args(args)
        .current_dir(dir)
        .stdin(Stdio::null())
        .stdout(std::fs::File::create(&out).unwrap())
        .stderr(std::fs::File::create(&err).unwrap())
        .spawn()
        .unwrap();
    let start = Instant::now();
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        if start.elapsed() > DEADLINE {
            let _ = child.kill();
            let _ = child.wait();
            panic!(
                "gbar {args:?} did not finish within {DEADLINE:?}; stderr:\n{}",
                String::from_utf8_lossy(&std::fs::read(&err).unwrap())
            );
        }
        std::thread::sleep(Duration::from_millis(20));
    };
    let stderr = std::fs::read(&err).unwrap();
    Output {
        code: status.code(),
        stdout: String::from_utf8_lossy(&std::fs::read(&out).unwrap()).into_owned(),
        stderr_len: stderr.len(),
        stderr: String::from_utf8_lossy(&stderr).into_owned(),
    }
}

fn os(args: &[&str]) -> Vec<OsString> {
    args.iter().map(OsString::from).collect()
}

/// `gbar args…` in a fresh temporary directory.
fn gbar(args: &[OsString]) -> Output {
    let dir = tempfile::tempdir().unwrap();
    gbar_in(dir.path(), args)
}

fn walls() -> OsString {
    preset_path("paper-walls.toml").into_os_string()
}

/// A unique iceoryx2 prefix (nothing should ever be created under it).
fn prefix(test: &str) -> String {
    format!("gbt_bad_{test}_{}_", std::process::id())
}

/// Why `o` is not a refusal as bad input (exit code 2, one error naming `what`, no panic), if it
/// is not.
fn not_refused(o: &Output, what: &str) -> Option<String> {
    let why = if o.code != Some(2) {
        format!("exit code {:?}, not 2", o.code)
    } else if !o.stderr.contains("gbar: error") && !o.stderr.starts_with("error:") {
        "no error message".to_string()
    } else if !o.stderr.contains(what) {
        format!("the message does not name `{what}`")
    } else if o.stderr.contains("panicked") {
        "a panic".to_string()
    } else {
        return None;
    };
    let tail: String = o.stderr.chars().take(2000).collect();
    Some(format!("{why}; stderr:\n{tail}"))
}

/// The command was refused as bad input: exit code 2, one error naming `what`, no panic.
#[track_caller]
fn assert_refused(o: &Output, what: &str) {
    if let Some(why) = not_refused(o, what) {
        panic!("expected a refusal naming `{what}`: {why}");
    }
}

/// Collects the cases that failed, to report them all at once.
#[derive(Default)]
struct Failures(Vec<String>);

impl Failures {
    fn check(&mut self, case: &dyn std::fmt::Debug, problem: Option<String>) {
        if let Some(p) = problem {
            self.0.push(format!("{case:?}: {p}"));
        }
    }

    #[track_caller]
    fn assert_none(self) {
        assert!(
            self.0.is_empty(),
            "{} case(s) failed:\n\n{}",
            self.0.len(),
            self.0.join("\n\n")
        );
    }
}

// ---- item 7: no event used, no estimate ----

/// `gbar estimate --events FILE` (with `--json` when asked) under the walls preset, fast mode.
fn estimate(dir: &Path, csv: &Path, json: bool) -> Output {
    let mut args = vec!["estimate".into(), "--config".into(), walls(), "--events".into()];
    args.push(csv.as_os_str().to_owned());
    args.extend(os(&["--mode", "fast"]));
    if json {
        args.push("--json".into());
    }
    gbar_in(dir, &args)
}

/// No estimate: exit code 3, the file named on stderr, nothing that looks like an estimate on
/// stdout, and in JSON the counts kept with the estimate fields null.
#[track_caller]
fn assert_no_estimate(dir: &Path, csv: &Path, n_events: u64, n_rejected: u64) {
    let name = csv.display().to_string();
    let o = estimate(dir, csv, false);
    assert_eq!(o.code, Some(3), "{}\n{}", o.stdout, o.stderr);
    assert!(
        o.stderr.contains(&name) && o.stderr.contains("no estimate"),
        "{}",
        o.stderr
    );
    assert!(!o.stdout.contains("g_mean ="), "an estimate was printed:\n{}", o.stdout);

    let o = estimate(dir, csv, true);
    assert_eq!(o.code, Some(3), "{}\n{}", o.stdout, o.stderr);
    let v: serde_json::Value = serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", o.stdout));
    assert_eq!(v["n_events"], n_events, "{v}");
    assert_eq!(v["n_used"], 0, "{v}");
    assert_eq!(v["n_rejected"], n_rejected, "{v}");
    for key in [
        "g_mean_m_s2",
        "g_std_m_s2",
        "g_mle_m_s2",
        "ci68_m_s2",
        "ci95_m_s2",
        "support_m_s2",
    ] {
        assert!(v[key].is_null(), "{key} should be null without an estimate: {v}");
    }
    assert_eq!(v["grid"]["points"], 601, "{v}");
}

#[test]
fn estimate_of_a_header_only_file_is_no_estimate_with_exit_code_3() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("header-only.csv");
    std::fs::write(&csv, "event_id,x_m,y_m,z_m,t_s,surface\n").unwrap();
    assert_no_estimate(dir.path(), &csv, 0, 0);
}

#[test]
fn estimate_of_a_file_whose_rows_are_all_refused_is_no_estimate_with_exit_code_3() {
    let dir = tempfile::tempdir().unwrap();
    let csv = dir.path().join("all-refused.csv");
    // Off the wall, an unknown surface, a negative time, and a valid disk event (counted, but
    // carries no information on g).
    std::fs::write(
        &csv,
        "event_id,x_m,y_m,z_m,t_s,surface\n0,0.1,0,0,0.2,wall\n1,0.25,0,0,0.2,roof\n2,0.25,0,-0.05,-1,wall\n3,0.001,0.001,0.01,0.01,disk_upper\n",
    )
    .unwrap();
    assert_no_estimate(dir.path(), &csv, 4, 3);
}

// ---- item 9: arguments that would overflow a time, a rate, a thread pool or an allocation ----

#[test]
fn live_node_times_and_rates_out_of_range_are_refused_before_anything_is_published() {
    let p = prefix("times");
    let cases: Vec<(Vec<&str>, &str)> = vec![
        (vec!["estimator", "--exit-when-idle", "1e20"], "--exit-when-idle"),
        (vec!["estimator", "--exit-when-idle=-1"], "--exit-when-idle"),
        (vec!["estimator", "--max-rate", "1e-20"], "--max-rate"),
        (vec!["estimator", "--max-rate", "1e300"], "--max-rate"),
        (vec!["estimator", "--status-every", "1e20"], "--status-every"),
        (vec!["echo", "estimate", "--timeout", "1e19"], "--timeout"),
        (vec!["echo", "events", "--timeout", "1e20"], "--timeout"),
        (vec!["source", "--rate", "1e-20"], "--rate"),
        (
            vec!["source", "--wait-for-readers", "1", "--wait-timeout", "1e19"],
            "--wait-timeout",
        ),
        (vec!["source", "--speed", "1e-300"], "--speed"),
        (
            vec!["record", "--out", "never.mcap", "--exit-when-idle", "1e20"],
            "--exit-when-idle",
        ),
    ];
    let mut failures = Failures::default();
    for (args, flag) in cases {
        let dir = tempfile::tempdir().unwrap();
        let mut all = os(&args);
        all.extend(os(&["--config"]));
        all.push(walls());
        all.extend(os(&["--iox2-prefix", &p]));
        match args[0] {
            "source" => all.extend(os(&["--transport", "iox2"])),
            "estimator" => all.extend(os(&["--input", "iox2", "--publish", "iox2"])),
            _ => all.extend(os(&["--input", "iox2"])),
        }
        let o = gbar_in(dir.path(), &all);
        let mut problem = not_refused(&o, flag);
        for started in ["gbar source: run", "gbar estimator: ready", "gbar record: recording"] {
            if problem.is_none() && o.stderr.contains(started) {
                problem = Some(format!("started before refusing: {}", o.stderr));
            }
        }
        if problem.is_none() && dir.path().join("never.mcap").exists() {
            problem = Some("created its output".into());
        }
        failures.check(&args, problem);
    }
    failures.assert_none();
}

/// A recording of two events one millisecond apart, to replay with `--speed`.
fn two_event_recording(path: &Path) {
    let mut rec = gbar::io::mcap::Recorder::create(path, &Default::default()).unwrap();
    let e = gbar::event::Event {
        event_id: 0,
        position_m: gbar::physics::geometry::Vec3::new(0.25, 0.0, -0.05),
        t_s: 0.17,
        surface: gbar::event::Surface::Wall,
    };
    for (id, t) in [(0u64, 1_000_000_000u64), (1, 1_001_000_000)] {
        let m = gbar::msg::AnnihilationEvent::from_event(1, id, gbar::msg::Time::now(), &e);
        rec.event(&m, t).unwrap();
    }
    rec.finish().unwrap();
}

#[test]
fn replaying_a_recording_at_a_vanishing_speed_is_refused_before_anything_is_published() {
    let dir = tempfile::tempdir().unwrap();
    let mcap = dir.path().join("run.mcap");
    two_event_recording(&mcap);
    let p = prefix("speed");
    let mut args = os(&["source", "--config"]);
    args.push(walls());
    args.extend(os(&[
        "--transport",
        "iox2",
        "--iox2-prefix",
        &p,
        "--speed",
        "1e-300",
        "--replay",
    ]));
    args.push(mcap.into_os_string());
    let o = gbar_in(dir.path(), &args);
    assert_refused(&o, "--speed");
    assert!(!o.stderr.contains("gbar source: run"), "{}", o.stderr);
}

#[test]
fn thread_counts_out_of_range_are_refused() {
    let mut failures = Failures::default();
    for n in ["100000", "0"] {
        let mut args = os(&["--threads", n, "simulate", "--config"]);
        args.push(walls());
        args.extend(os(&["--atoms", "10", "--seed", "1", "--out", "-"]));
        let o = gbar(&args);
        let problem = not_refused(&o, "--threads").or_else(|| (!o.stdout.is_empty()).then(|| "wrote events".into()));
        failures.check(&n, problem);
    }
    failures.assert_none();
}

#[test]
fn counts_of_atoms_and_draws_that_cannot_be_held_are_refused() {
    let study = |extra: &[&str]| {
        let mut args = os(&["study"]);
        args.extend(os(&extra[..1]));
        args.extend(os(&["--config"]));
        args.push(walls());
        args.extend(os(&["--seed", "1", "--fisher-atoms", "1000"]));
        args.extend(os(&extra[1..]));
        args
    };
    let cases: Vec<(Vec<OsString>, &str)> = vec![
        (
            study(&["dispersion", "--atoms", "18446744073709551615", "--draws", "2"]),
            "--atoms",
        ),
        (
            study(&["dispersion", "--atoms", "10,100000000000000", "--draws", "2"]),
            "--atoms",
        ),
        (
            study(&["dispersion", "--atoms", "10", "--draws", "1000000000000"]),
            "--draws",
        ),
        (
            study(&["tau", "--atoms", "10", "--draws", "1000000000000", "--taus", "1e-4"]),
            "--draws",
        ),
        (
            study(&[
                "qr",
                "--atoms",
                "10",
                "--draws",
                "2",
                "--fraction-atoms",
                "100000000000000",
            ]),
            "--fraction-atoms",
        ),
        (
            {
                let mut a = study(&["dispersion", "--atoms", "10", "--draws", "2"]);
                a.retain(|x| x != "--fisher-atoms" && x != "1000");
                a.extend(os(&["--fisher-atoms", "100000000000000"]));
                a
            },
            "--fisher-atoms",
        ),
        (
            {
                let mut a = os(&["fisher", "--config"]);
                a.push(walls());
                a.extend(os(&["--atoms", "100000000000000"]));
                a
            },
            "--atoms",
        ),
        (
            {
                let mut a = os(&["fisher", "--config"]);
                a.push(walls());
                a.extend(os(&["--atoms", "0"]));
                a
            },
            "--atoms",
        ),
    ];
    let mut failures = Failures::default();
    for (args, flag) in cases {
        let o = gbar(&args);
        let problem = not_refused(&o, flag).or_else(|| (!o.stdout.is_empty()).then(|| format!("printed {}", o.stdout)));
        failures.check(&args, problem);
    }
    failures.assert_none();
}

/// The walls preset with `from` replaced by `to` (which must occur), in `dir`.
fn edited_walls(dir: &Path, edits: &[(&str, &str)]) -> PathBuf {
    let mut text = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    for (from, to) in edits {
        assert!(text.contains(from), "{from} not in the preset");
        text = text.replace(from, to);
    }
    let path = dir.join("edited.toml");
    std::fs::write(&path, text).unwrap();
    path
}

#[test]
fn grids_and_accelerations_out_of_range_are_refused_with_the_key() {
    let cases: Vec<(Vec<(&str, &str)>, &str)> = vec![
        (
            vec![("grid_points = 601", "grid_points = 1000000000")],
            "estimator.grid_points",
        ),
        (
            vec![
                ("g_min_m_s2 = 8.81", "g_min_m_s2 = -1e308"),
                ("g_max_m_s2 = 10.81", "g_max_m_s2 = 1e308"),
            ],
            "estimator.g_min_m_s2",
        ),
        (
            vec![("g_max_m_s2 = 10.81", "g_max_m_s2 = 1e308")],
            "estimator.g_max_m_s2",
        ),
        // A range so narrow that neighbouring grid points coincide in floating point.
        (
            vec![
                ("g_max_m_s2 = 10.81", "g_max_m_s2 = 8.810000000000002"),
                ("grid_points = 601", "grid_points = 100000"),
            ],
            "estimator.grid_points",
        ),
        (vec![("g_m_s2 = 9.81", "g_m_s2 = 1e300")], "physics.g_m_s2"),
    ];
    let mut failures = Failures::default();
    for (edits, key) in cases {
        let dir = tempfile::tempdir().unwrap();
        let cfg = edited_walls(dir.path(), &edits);
        let csv = dir.path().join("events.csv");
        std::fs::write(&csv, "event_id,x_m,y_m,z_m,t_s,surface\n0,0.25,0,-0.05,0.17,wall\n").unwrap();
        let mut args = os(&["estimate", "--config"]);
        args.push(cfg.clone().into_os_string());
        args.push("--events".into());
        args.push(csv.into_os_string());
        let o = gbar_in(dir.path(), &args);
        let problem = not_refused(&o, key)
            .or_else(|| (!o.stderr.contains("edited.toml")).then(|| format!("the file is not named: {}", o.stderr)))
            .or_else(|| (!o.stdout.is_empty()).then(|| format!("printed {}", o.stdout)));
        failures.check(&edits, problem);
    }
    failures.assert_none();
    // The simulated g given on the command line is held to the same range.
    let mut args = os(&["simulate", "--config"]);
    args.push(walls());
    args.extend(os(&["--atoms", "10", "--seed", "1", "--g", "-1e300", "--out", "-"]));
    let o = gbar(&args);
    assert_refused(&o, "physics.g_m_s2");
    assert!(o.stderr.contains("--g"), "{}", o.stderr);
}

// ---- item 10: CSV edge cases ----

/// `gbar simulate` of the walls preset into `dir/name`.
fn simulated_csv(dir: &Path, name: &str, atoms: u64) -> PathBuf {
    let csv = dir.join(name);
    let mut args = os(&["simulate", "--config"]);
    args.push(walls());
    args.extend(os(&["--atoms", &atoms.to_string(), "--seed", "5", "--out"]));
    args.push(csv.clone().into_os_string());
    let o = gbar_in(dir, &args);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    csv
}

fn json_estimate(dir: &Path, csv: &Path) -> (serde_json::Value, Output) {
    let o = estimate(dir, csv, true);
    assert_eq!(o.code, Some(0), "{}", o.stderr);
    let v = serde_json::from_str(&o.stdout).unwrap_or_else(|e| panic!("{e}: {}", o.stdout));
    (v, o)
}

#[test]
fn a_byte_order_mark_is_accepted_and_changes_nothing() {
    let dir = tempfile::tempdir().unwrap();
    let csv = simulated_csv(dir.path(), "plain.csv", 300);
    let mut bytes = b"\xEF\xBB\xBF".to_vec();
    bytes.extend(std::fs::read(&csv).unwrap());
    let bom = dir.path().join("bom.csv");
    std::fs::write(&bom, bytes).unwrap();
    let (plain, _) = json_estimate(dir.path(), &csv);
    let (with_bom, o) = json_estimate(dir.path(), &bom);
    assert_eq!(plain, with_bom);
    assert_eq!(with_bom["n_rejected"], 0, "{}", o.stderr);
}

/// Keys of `gbar estimate --json` that describe the estimate itself.
const ESTIMATE_KEYS: [&str; 7] = [
    "g_mean_m_s2",
    "g_std_m_s2",
    "g_mle_m_s2",
    "ci68_m_s2",
    "ci95_m_s2",
    "support_m_s2",
    "n_used",
];

#[test]
fn a_non_utf8_byte_refuses_only_its_row() {
    let dir = tempfile::tempdir().unwrap();
    let csv = simulated_csv(dir.path(), "plain.csv", 600);
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // Line 500 of the file (index 499): its surface gets a byte that is not UTF-8.
    let bad_line = 500;
    let mut with_bad = Vec::new();
    let mut without = String::new();
    for (k, l) in lines.iter().enumerate() {
        if k + 1 == bad_line {
            // Same number of fields: the row is refused for its bytes, not its shape.
            let fields: Vec<&str> = l.split(',').collect();
            for (i, f) in fields.iter().enumerate() {
                if i > 0 {
                    with_bad.push(b',');
                }
                if i == 5 {
                    with_bad.extend(b"wa\xFFll");
                } else {
                    with_bad.extend(f.as_bytes());
                }
            }
            with_bad.push(b'\n');
        } else {
            with_bad.extend(l.as_bytes());
            with_bad.push(b'\n');
            without += l;
            without.push('\n');
        }
    }
    let bad = dir.path().join("bad-byte.csv");
    std::fs::write(&bad, &with_bad).unwrap();
    let clean = dir.path().join("without-the-row.csv");
    std::fs::write(&clean, &without).unwrap();

    let (a, o) = json_estimate(dir.path(), &bad);
    let (b, _) = json_estimate(dir.path(), &clean);
    assert_eq!(a["n_rejected"], 1, "{a}\n{}", o.stderr);
    assert_eq!(a["rejected_by"]["malformed"], 1, "{a}");
    assert_eq!(a["n_events"], 600, "{a}");
    assert_eq!(b["n_events"], 599, "{b}");
    for key in ESTIMATE_KEYS {
        assert_eq!(a[key], b[key], "{key}: {a}\n{b}");
    }
    assert!(
        o.stderr.contains(&format!("line {bad_line}")) && o.stderr.contains("UTF-8"),
        "{}",
        o.stderr
    );
}

#[test]
fn the_reader_refuses_a_non_utf8_row_and_goes_on() {
    // The reader behind `gbar estimate` and `gbar source --replay FILE.csv`.
    let bytes = b"event_id,x_m,y_m,z_m,t_s,surface\n0,0.25,0,-0.05,0.17,wall\n1,0.25,0,-0.05,0.17,wa\xFFll\n2,0.25,0,-0.05,0.18,wall\n";
    let rows: Vec<_> = gbar::io::csv::EventReader::new(&bytes[..]).unwrap().collect();
    assert_eq!(rows.len(), 3, "{rows:?}");
    assert_eq!(rows[0].as_ref().unwrap().1.event_id, 0);
    let e = rows[1].as_ref().unwrap_err();
    assert!(e.is_row_error(), "{e}");
    assert_eq!(e.line(), Some(3));
    assert_eq!(rows[2].as_ref().unwrap().1.event_id, 2);
}

#[test]
fn a_huge_field_is_not_echoed_whole() {
    let dir = tempfile::tempdir().unwrap();
    let csv = simulated_csv(dir.path(), "plain.csv", 200);
    let mut text = std::fs::read_to_string(&csv).unwrap();
    let huge = "9".repeat(10_000_000);
    // A 10 MB number, a 10 MB surface name and a 10 MB event id, each on its own row.
    text += &format!("200,0.25,0,{huge}x,0.2,wall,0.2,0\n");
    text += &format!("201,0.25,0,-0.05,0.2,{huge},0.2,0\n");
    text += &format!("{huge},0.25,0,-0.05,0.2,wall,0.2,0\n");
    std::fs::write(&csv, text).unwrap();
    let (v, o) = json_estimate(dir.path(), &csv);
    assert_eq!(v["n_rejected"], 3, "{v}");
    assert!(o.stderr_len < 10_000, "stderr is {} bytes", o.stderr_len);
    for line in ["line 202", "line 203", "line 204"] {
        assert!(o.stderr.contains(line), "{line} not reported: {}", o.stderr);
    }
    assert!(o.stderr.contains("(10000001 bytes)"), "{}", o.stderr);
    assert!(o.stderr.contains("(10000000 bytes)"), "{}", o.stderr);
}

#[test]
fn a_huge_configuration_value_is_not_echoed_whole() {
    let dir = tempfile::tempdir().unwrap();
    let huge = "p".repeat(10_000_000);
    let preset = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    let cases = [
        // A value out of range, quoted in the refusal.
        (
            format!("{preset}\n[transport]\niox2_prefix = \"{huge}\"\n"),
            "transport.iox2_prefix",
        ),
        // A syntax error on a 10 MB line, which toml's message quotes.
        (
            preset.replace("radius_m = 0.25", &format!("radius_m = 0.25 {huge}")),
            "edited.toml",
        ),
        // A number out of range is shown short.
        (preset.replace("g_m_s2 = 9.81", "g_m_s2 = 1e300"), "1e300"),
    ];
    let mut failures = Failures::default();
    for (k, (text, what)) in cases.iter().enumerate() {
        let cfg = dir.path().join("edited.toml");
        std::fs::write(&cfg, text).unwrap();
        let mut args = os(&["fisher", "--atoms", "10", "--config"]);
        args.push(cfg.into_os_string());
        let o = gbar_in(dir.path(), &args);
        let problem = not_refused(&o, what)
            .or_else(|| (o.stderr_len >= 10_000).then(|| format!("stderr is {} bytes", o.stderr_len)));
        failures.check(&k, problem);
    }
    failures.assert_none();
}

#[test]
fn an_offline_estimate_cut_by_the_grid_says_truncated_under_the_live_key() {
    // The offline JSON called it `truncated_by_grid` where the live estimate (GravityEstimate,
    // the live JSON) calls it `truncated`: one name for one fact. A fixed grid of ±0.01 m/s²
    // around g0 cuts the likelihood of 300 atoms (σ ≈ 0.1 m/s²); the preset's adaptive grid
    // does not.
    let dir = tempfile::tempdir().unwrap();
    let csv = simulated_csv(dir.path(), "run.csv", 300);
    let (v, _) = json_estimate(dir.path(), &csv);
    assert_eq!(v["truncated"], false, "{v}");
    let narrow = dir.path().join("narrow.toml");
    let text = std::fs::read_to_string(preset_path("paper-walls.toml")).unwrap();
    let text = text
        .replace("g_min_m_s2 = 8.81", "g_min_m_s2 = 9.80")
        .replace("g_max_m_s2 = 10.81", "g_max_m_s2 = 9.82\nadaptive = false");
    assert!(
        text.contains("adaptive = false"),
        "the preset's grid keys moved:\n{text}"
    );
    std::fs::write(&narrow, text).unwrap();
    for json in [true, false] {
        let mut args = os(&["estimate", "--config"]);
        args.push(narrow.clone().into_os_string());
        args.push("--events".into());
        args.push(csv.clone().into_os_string());
        if json {
            args.push("--json".into());
        }
        let o = gbar_in(dir.path(), &args);
        assert_eq!(o.code, Some(0), "{}", o.stderr);
        if json {
            let v: serde_json::Value = serde_json::from_str(&o.stdout).unwrap();
            assert_eq!(v["truncated"], true, "{v}");
            assert!(v.get("truncated_by_grid").is_none(), "{v}");
        } else {
            assert!(o.stdout.contains("warning: truncated"), "{}", o.stdout);
        }
    }
}

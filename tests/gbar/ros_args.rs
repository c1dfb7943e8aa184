//! ROS 2's command-line conventions on the nodes (issue 15): `--ros-args` with `-p NAME:=VALUE`,
//! `--params-file FILE.yaml` (the ROS 2 parameter file format) mapped onto the configuration's
//! keys with the same validation as the TOML, `-r __node:=` and `-r __ns:=` renaming the node,
//! `-r FROM:=TO` remapping the topics, `NODE:` limiting a rule to one node.

use std::process::Command;
use std::time::Duration;

use crate::support::*;

/// The final JSON of an estimator run with `ros_args` and no source (it reports its grid and
/// mode with null estimate fields, exit code 3). A source would have to be given the same
/// parameters: the estimator refuses a run announced with another analysis configuration.
fn estimator_with(dir: &std::path::Path, tag: &str, ros_args: &[&str]) -> serde_json::Value {
    let est = Proc::start(
        dir,
        &format!("estimator_{tag}"),
        estimator_cmd_idle("iox2", "iox2", "1")
            .args(["--iox2-prefix", &prefix(tag), "--ros-args"])
            .args(ros_args),
    );
    let (code, out, err) = est.finish_any(Duration::from_secs(60));
    assert_eq!(code, Some(3), "no event, no estimate: {err}");
    serde_json::from_str(out.trim()).unwrap()
}

#[test]
fn ros_parameters_on_the_command_line_and_in_a_params_file_set_configuration_keys() {
    let dir = tempfile::tempdir().unwrap();
    // The preset: 601 points, exact mode.
    let v = estimator_with(
        dir.path(),
        "p_cli",
        &["-p", "estimator.grid_points:=801", "-p", "estimator.mode:=fast"],
    );
    assert_eq!(v["grid"]["points"], 801, "{v}");
    assert_eq!(v["mode"], "fast", "{v}");
    // A -p value is YAML, as ROS 2 reads it: `[127.0.0.1]` is a list of one string (it was read
    // as TOML and refused with the text of the TOML it was rewritten into).
    let v = estimator_with(
        dir.path(),
        "p_yaml",
        &[
            "-p",
            "transport.dds_interfaces:=[127.0.0.1]",
            "-p",
            "estimator.grid_points:=401",
        ],
    );
    assert_eq!(v["grid"]["points"], 401, "{v}");
    // The ROS 2 parameter file: the node's entry (or /**), nested keys; -p wins over the file.
    let params = dir.path().join("params.yaml");
    std::fs::write(
        &params,
        "/**:\n  ros__parameters:\n    estimator:\n      grid_points: 701\n      mode: fast\n\
         gbar_estimator:\n  ros__parameters:\n    estimator.grid_points: 901\n\
         gbar_other:\n  ros__parameters:\n    estimator.grid_points: 3\n",
    )
    .unwrap();
    let p = params.to_str().unwrap();
    let v = estimator_with(dir.path(), "p_file", &["--params-file", p]);
    assert_eq!(v["grid"]["points"], 901, "the node's entry after /**: {v}");
    assert_eq!(v["mode"], "fast", "{v}");
    let v = estimator_with(
        dir.path(),
        "p_both",
        &["--params-file", p, "-p", "estimator.grid_points:=501"],
    );
    assert_eq!(v["grid"]["points"], 501, "-p over the file: {v}");
}

#[test]
fn params_file_wildcards_select_nodes_as_ros_2_does_and_standard_ros_parameters_are_ignored() {
    // From the adversarial pass: selectors other than `/**` (`/*`, `/lab/*`, `/**/est_a`) were
    // ignored silently, and a lab-wide `/**` entry with `use_sim_time` (which every ROS 2 node
    // accepts) stopped every gbar node.
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("lab.yaml");
    std::fs::write(
        &params,
        "/**:\n  ros__parameters:\n    use_sim_time: false\n\
         /*:\n  ros__parameters:\n    estimator.grid_points: 701\n\
         /lab/*:\n  ros__parameters:\n    estimator.mode: fast\n\
         /**/est_a:\n  ros__parameters:\n    estimator.grid_points: 801\n\
         /other/*:\n  ros__parameters:\n    estimator.grid_points: 3\n",
    )
    .unwrap();
    let p = params.to_str().unwrap();
    // /gbar_estimator: `/*` (one name) matches, `/lab/*` and `/**/est_a` do not.
    let v = estimator_with(dir.path(), "w_root", &["--params-file", p]);
    assert_eq!(v["grid"]["points"], 701, "{v}");
    assert_eq!(v["mode"], "exact", "{v}");
    // /lab/est_a: `/lab/*` and `/**/est_a` match, `/*` does not.
    let v = estimator_with(
        dir.path(),
        "w_lab",
        &["--params-file", p, "-r", "__ns:=/lab", "-r", "__node:=est_a"],
    );
    assert_eq!(v["grid"]["points"], 801, "{v}");
    assert_eq!(v["mode"], "fast", "{v}");
}

#[test]
fn a_bad_ros_parameter_is_refused_as_the_same_key_in_the_toml_would_be() {
    let run = |args: &[&str]| {
        let o = Command::new(gbar_bin())
            .args(["estimator", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args([
                "--input",
                "iox2",
                "--exit-when-idle",
                "1",
                "--iox2-prefix",
                &prefix("bad_p"),
                "--ros-args",
            ])
            .args(args)
            .output()
            .unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    let (code, err) = run(&["-p", "estimator.grid_points:=1"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("paper-walls.toml with ROS 2 parameters estimator.grid_points:=1"),
        "{err}"
    );
    assert!(
        err.contains("key `estimator.grid_points` = 1: expected 2 to 100000 grid points"),
        "{err}"
    );
    let (code, err) = run(&["-p", "chamber.colour:=red"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("unknown field `colour`, expected one of `radius_m`"),
        "{err}"
    );
    let (code, err) = run(&["-r", "/gbar/estimate:=/lab/estimate-a"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("`/lab/estimate-a` is not a ROS 2 topic name"), "{err}");
    // From the adversarial pass: two of gbar's topics remapped onto one name, or onto a topic
    // every node has, were accepted; readers then decoded one type as the other and the
    // monitor showed garbage as LIVE.
    let (code, err) = run(&["-r", "/gbar/estimate:=/x", "-r", "/gbar/likelihood:=/x"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("/gbar/estimate and /gbar/likelihood are both remapped to /x"),
        "{err}"
    );
    let (code, err) = run(&["-r", "/gbar/events:=/gbar/run_info"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("/gbar/events and /gbar/run_info are both"), "{err}");
    let (code, err) = run(&["-r", "/gbar/events:=rosout"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("/gbar/events is remapped to /rosout, a topic every ROS 2 node has"),
        "{err}"
    );
    let (code, err) = run(&["-r", "2nd:__node:=est_b"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("`2nd` before `:` is not a node name"), "{err}");
    let (code, err) = run(&["-r", "__node:=bad-name"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("a ROS 2 node name is letters, digits and `_`"), "{err}");
    let (code, err) = run(&["-r", "__ns:=lab"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("a ROS 2 namespace starts with `/`"), "{err}");
    let (code, err) = run(&["--enclave", "/x"]);
    assert_eq!(code, Some(2), "{err}");
    assert!(err.contains("`--enclave` is not supported"), "{err}");
}

#[test]
fn a_node_renamed_with_ros_args_logs_under_its_new_name_in_its_namespace() {
    // Two monitors used to get the same node name; `-r __node:=` / `-r __ns:=` rename a node as
    // in any ROS 2 node. Its /rosout lines carry the new name.
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let rosout = rosout_reader(dir.path(), "42", "following run 1");
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("ros2", "ros2", "3").args([
            "--domain-id",
            "42",
            "--ros-args",
            "-r",
            "__node:=est_a",
            "-r",
            "__ns:=/lab",
        ]),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("ros2", 1, 200).args(["--domain-id", "42"]),
    )
    .finish(Duration::from_secs(60));
    let lines = rosout.finish(Duration::from_secs(60));
    est.finish_any(Duration::from_secs(60));
    let line = rosout_line(&lines, "following run 1");
    assert_eq!(
        line["name"], "lab.est_a",
        "the namespace and the node, as ROS 2 names loggers: {line}"
    );
}

#[test]
fn a_source_and_an_estimator_given_the_same_params_file_analyse_the_run_together() {
    // A params file for `/**` reaches every node: the source announces the run with the same
    // configuration, so the estimator takes its events.
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("params.yaml");
    std::fs::write(&params, "/**:\n  ros__parameters:\n    estimator.grid_points: 801\n").unwrap();
    let p = prefix("p_run");
    let ros = ["--ros-args", "--params-file", params.to_str().unwrap()];
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd_idle("iox2", "iox2", "2")
            .args(["--iox2-prefix", &p])
            .args(ros),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 1, 200).args(["--iox2-prefix", &p]).args(ros),
    )
    .finish(Duration::from_secs(60));
    let v: serde_json::Value = serde_json::from_str(est.finish(Duration::from_secs(60)).trim()).unwrap();
    assert_eq!(v["grid"]["points"], 801, "{v}");
    assert_eq!(v["complete"], true, "{v}");
    assert!(v["n_used"].as_u64().unwrap() > 0, "{v}");
}

#[test]
fn a_rule_for_one_node_renames_that_node_only_and_a_rule_naming_no_topic_is_warned_about() {
    // Before: `-r gbar_estimator:__node:=est_a` was refused as a topic remap. As in rcl, a rule
    // prefixed with a node's name applies to that node only; the params file's entry for the
    // new name then applies (the renamed node's parameters).
    let dir = tempfile::tempdir().unwrap();
    let params = dir.path().join("params.yaml");
    std::fs::write(&params, "est_a:\n  ros__parameters:\n    estimator.grid_points: 801\n").unwrap();
    let p = params.to_str().unwrap();
    let v = estimator_with(
        dir.path(),
        "node_rule",
        &["-r", "gbar_estimator:__node:=est_a", "--params-file", p],
    );
    assert_eq!(v["grid"]["points"], 801, "renamed est_a: {v}");
    let v = estimator_with(
        dir.path(),
        "other_node_rule",
        &["-r", "gbar_source:__node:=est_a", "--params-file", p],
    );
    assert_eq!(
        v["grid"]["points"], 601,
        "a rule for gbar_source leaves the estimator alone: {v}"
    );
    let v = estimator_with(
        dir.path(),
        "first_rule",
        &["-r", "__node:=est_a", "-r", "__node:=est_b", "--params-file", p],
    );
    assert_eq!(v["grid"]["points"], 801, "the first rule wins, as in rcl: {v}");
    // A rule that names none of the node's topics (a typo, or a name relative to another
    // namespace) is ignored, as rcl ignores it, but said.
    let est = Proc::start(
        dir.path(),
        "estimator_typo",
        estimator_cmd_idle("iox2", "iox2", "1").args([
            "--iox2-prefix",
            &prefix("typo"),
            "--ros-args",
            "-r",
            "__ns:=/lab",
            "-r",
            "/gbar/estimates:=/lab/estimate",
            "-r",
            "gbar/events:=events",
        ]),
    );
    let (_, _, err) = est.finish_any(Duration::from_secs(60));
    assert!(
        err.contains("-r /gbar/estimates:=/lab/estimate (`/gbar/estimates` is /gbar/estimates here) names none"),
        "{err}"
    );
    assert!(
        err.contains("-r gbar/events:=events (`gbar/events` is /lab/gbar/events here) names none"),
        "{err}"
    );
}

#[test]
fn two_runs_in_one_dds_domain_are_kept_apart_by_remapping_their_topics() {
    // Before: every `-r` other than __node and __ns was refused ("topic remapping is not
    // supported"), so two runs in one domain could only be kept apart by domain ids.
    enter_private_network();
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let (_, reference_a) = reference(&config, SEED, 300);
    let (_, reference_b) = reference(&config, SEED, 200);
    // Lab A: its nodes in namespace /lab_a, gbar's topics remapped to names relative to it.
    let lab_a = [
        "--ros-args",
        "-r",
        "__ns:=/lab_a",
        "-r",
        "/gbar/events:=events",
        "-r",
        "/gbar/run_info:=run_info",
        "-r",
        "/gbar/estimate:=estimate",
        "-r",
        "/gbar/likelihood:=likelihood",
    ];
    let domain = ["--domain-id", "48"];
    let est_a = Proc::start(
        dir.path(),
        "estimator_a",
        estimator_cmd_idle("ros2", "ros2", "4").args(domain).args(lab_a),
    );
    // Lab B on gbar's own names: a second estimator in the domain, on other topics, starts.
    let est_b = Proc::start(
        dir.path(),
        "estimator_b",
        estimator_cmd_idle("ros2", "ros2", "4").args(domain),
    );
    // An independent reader (Cyclone DDS) of lab A's estimate on rt/lab_a/estimate.
    let used_a = reference_a.counts().used.to_string();
    let peer_a = Proc::start(
        dir.path(),
        "py_estimate_a",
        Command::new(python()).arg(peer("dds_peer.py")).args([
            "read-estimate",
            "--domain",
            "48",
            "--topic-ns",
            "/lab_a",
            "--until-used",
            &used_a,
            "--timeout",
            "45",
        ]),
    );
    let source_a = Proc::start(
        dir.path(),
        "source_a",
        source_cmd_atoms("ros2", 1, 300).args(domain).args(lab_a),
    );
    let source_b = Proc::start(dir.path(), "source_b", source_cmd_atoms("ros2", 1, 200).args(domain));
    source_a.finish(Duration::from_secs(60));
    source_b.finish(Duration::from_secs(60));
    // Each estimator analysed its own lab's run, whole (two runs with id 1 on one topic would
    // have conflicted).
    let a = assert_estimate_matches(&est_a.finish(Duration::from_secs(60)), &reference_a);
    assert_eq!(a["complete"], true, "{a}");
    let b = assert_estimate_matches(&est_b.finish(Duration::from_secs(60)), &reference_b);
    assert_eq!(b["complete"], true, "{b}");
    let got: serde_json::Value = serde_json::from_str(peer_a.finish(Duration::from_secs(60)).trim()).unwrap();
    assert_eq!(got["estimate"]["g_mean_m_s2"], a["g_mean_m_s2"], "{got}");
    assert_eq!(got["estimate"]["n_used"], a["n_used"], "{got}");
}

//! A small lab network inside network namespaces this test creates (issue 15, item 5): a DAQ
//! host running the source, an analysis host running the estimator and the monitor, and a third
//! host running a Cyclone DDS peer with its *default* configuration (multicast discovery on the
//! interface it finds), on one Ethernet segment (veth pairs to a bridge in a fourth, "switch"
//! namespace). The namespaces have no link to this machine's interfaces, so nothing the lab sends
//! can leave it; they are removed when the test ends, also when it fails.
//!
//! The nodes are set up the ways msg/README.md documents: the DAQ host with `--ros-args -p
//! transport.dds_interfaces:=[…]`, the analysis host with `ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET`,
//! and, where multicast does not reach, `ROS_STATIC_PEERS`.

use std::process::Command;
use std::time::Duration;

use crate::support::*;

/// The lab's hosts and their addresses on the segment 10.77.0.0/24.
const HOSTS: [(&str, &str); 3] = [("daq", "10.77.0.1"), ("ana", "10.77.0.2"), ("peer", "10.77.0.3")];

/// Cyclone DDS's default configuration (an empty configuration element): it picks the
/// host's one multicast-capable interface and discovers by multicast.
const CYCLONE_DEFAULT: &str = "<CycloneDDS/>";

struct Lab {
    tag: String,
}

fn ip(args: &[&str]) {
    let o = Command::new("ip")
        .args(args)
        .output()
        .expect("iproute2 (`ip`) is needed");
    assert!(
        o.status.success(),
        "ip {}: {}",
        args.join(" "),
        String::from_utf8_lossy(&o.stderr)
    );
}

impl Lab {
    /// Build the lab: namespaces `<tag>_sw` (the bridge), `<tag>_daq`, `<tag>_ana`, `<tag>_peer`.
    fn new(name: &str) -> Lab {
        let lab = Lab {
            tag: format!("gb{}{name}", std::process::id()),
        };
        let sw = lab.ns("sw");
        ip(&["netns", "add", &sw]);
        ip(&["-n", &sw, "link", "add", "br0", "type", "bridge"]);
        ip(&["-n", &sw, "link", "set", "br0", "up"]);
        for (host, addr) in HOSTS {
            let ns = lab.ns(host);
            ip(&["netns", "add", &ns]);
            // Created in the two namespaces directly: no interface of this machine's namespace.
            let port = format!("p{host}");
            ip(&[
                "link", "add", "tmp0", "netns", &ns, "type", "veth", "peer", "name", &port, "netns", &sw,
            ]);
            ip(&["-n", &ns, "link", "set", "tmp0", "name", "eth0"]);
            ip(&["-n", &ns, "addr", "add", &format!("{addr}/24"), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &sw, "link", "set", &port, "master", "br0"]);
            ip(&["-n", &sw, "link", "set", &port, "up"]);
        }
        lab
    }

    /// A routed lab: `<tag>_daq` on 10.78.1.0/24 and `<tag>_ana` on 10.78.2.0/24, joined by the
    /// router `<tag>_rtr` (IPv4 forwarding on, no multicast routing: as between two lab
    /// subnets, multicast does not cross).
    fn routed(name: &str) -> Lab {
        let lab = Lab {
            tag: format!("gb{}{name}", std::process::id()),
        };
        let rtr = lab.ns("rtr");
        ip(&["netns", "add", &rtr]);
        ip(&["-n", &rtr, "link", "set", "lo", "up"]);
        for (host, net, port) in [("daq", "10.78.1", "r1"), ("ana", "10.78.2", "r2")] {
            let ns = lab.ns(host);
            ip(&["netns", "add", &ns]);
            ip(&[
                "link", "add", "tmp0", "netns", &ns, "type", "veth", "peer", "name", port, "netns", &rtr,
            ]);
            ip(&["-n", &ns, "link", "set", "tmp0", "name", "eth0"]);
            ip(&["-n", &ns, "addr", "add", &format!("{net}.2/24"), "dev", "eth0"]);
            ip(&["-n", &ns, "link", "set", "eth0", "up"]);
            ip(&["-n", &ns, "link", "set", "lo", "up"]);
            ip(&["-n", &ns, "route", "add", "default", "via", &format!("{net}.1")]);
            ip(&["-n", &rtr, "addr", "add", &format!("{net}.1/24"), "dev", port]);
            ip(&["-n", &rtr, "link", "set", port, "up"]);
        }
        let o = Command::new("ip")
            .args(["netns", "exec", &rtr, "sysctl", "-qw", "net.ipv4.ip_forward=1"])
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        lab
    }

    fn ns(&self, host: &str) -> String {
        format!("{}_{host}", self.tag)
    }

    /// `cmd` run on `host` (`ip netns exec`, which execs it: its pid is the command's).
    fn on(&self, host: &str, cmd: &Command) -> Command {
        let mut c = Command::new("ip");
        c.args(["netns", "exec", &self.ns(host)])
            .arg(cmd.get_program())
            .args(cmd.get_args());
        for (k, v) in cmd.get_envs() {
            match v {
                Some(v) => c.env(k, v),
                None => c.env_remove(k),
            };
        }
        c
    }
}

impl Drop for Lab {
    fn drop(&mut self) {
        for host in ["daq", "ana", "peer", "sw", "rtr"] {
            let _ = Command::new("ip").args(["netns", "del", &self.ns(host)]).output();
        }
    }
}

/// `--ros-args -p transport.dds_interfaces:=["ADDR"]`.
fn on_interface(addr: &str) -> [String; 3] {
    [
        "--ros-args".into(),
        "-p".into(),
        format!("transport.dds_interfaces:=[\"{addr}\"]"),
    ]
}

/// A Cyclone DDS peer (`dds_peer.py MODE …`) with the Cyclone configuration `cyclone`.
fn cyclone_peer(cyclone: &str, args: &[&str]) -> Command {
    let mut c = Command::new(python());
    c.arg(peer("dds_peer.py")).args(args).env("CYCLONEDDS_URI", cyclone);
    c
}

/// The topics of the writers that `graph`'s node lists and discovery knows.
fn written_topics(graph: &serde_json::Value) -> Vec<String> {
    node_endpoints(graph, true)
        .into_iter()
        .map(|(topic, _)| topic)
        .collect()
}

/// The topics a gbar node writes, as a graph peer waits for them.
fn written_by(node: &str) -> &'static [&'static str] {
    match node {
        "gbar_source" => &["rt/gbar/events", "rt/gbar/run_info", "rt/rosout"],
        "gbar_estimator" => &["rt/gbar/estimate", "rt/gbar/likelihood", "rt/rosout"],
        _ => unreachable!("{node}"),
    }
}

#[test]
fn events_estimates_and_the_graph_cross_a_lab_network_to_a_default_cyclonedds_peer() {
    let dir = tempfile::tempdir().unwrap();
    let lab = Lab::new("a");
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, 300);
    let est = Proc::start(
        dir.path(),
        "estimator",
        &mut lab.on(
            "ana",
            estimator_cmd_idle("ros2", "ros2", "4")
                .args(["--domain-id", "44"])
                .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"),
        ),
    );
    let mut monitor = Proc::start(
        dir.path(),
        "monitor",
        &mut lab.on(
            "ana",
            Command::new(gbar_bin())
                .args(["monitor", "--plain", "--input", "ros2", "--domain-id", "44"])
                .env("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"),
        ),
    );
    // On the third host: the estimate, and the graph (both gbar nodes, on the two other hosts).
    let used = reference.counts().used.to_string();
    let peer_estimate = Proc::start(
        dir.path(),
        "py_estimate",
        &mut lab.on(
            "peer",
            &cyclone_peer(
                CYCLONE_DEFAULT,
                &[
                    "read-estimate",
                    "--domain",
                    "44",
                    "--until-used",
                    &used,
                    "--timeout",
                    "45",
                ],
            ),
        ),
    );
    let graph = |node: &str| {
        Proc::start(
            dir.path(),
            &format!("py_graph_{node}"),
            &mut lab.on(
                "peer",
                graph_peer("44", node, written_by(node), &[]).env("CYCLONEDDS_URI", CYCLONE_DEFAULT),
            ),
        )
    };
    let graph_source = graph("gbar_source");
    let graph_estimator = graph("gbar_estimator");
    // The source on the DAQ host: 300 atoms over about 10 s, so that the graph peers see it
    // running even when discovery across the lab is slow on a loaded machine.
    let source = Proc::start(
        dir.path(),
        "source",
        &mut lab.on(
            "daq",
            source_cmd_atoms("ros2", 1, 300)
                .args(["--rate", "30", "--domain-id", "44"])
                .args(on_interface("10.77.0.1")),
        ),
    );
    let g = graph_of(graph_source);
    for topic in written_by("gbar_source") {
        assert!(
            written_topics(&g).contains(&topic.to_string()),
            "gbar_source on the DAQ host writes {topic}: {g:#}"
        );
    }
    let g = graph_of(graph_estimator);
    for topic in written_by("gbar_estimator") {
        assert!(
            written_topics(&g).contains(&topic.to_string()),
            "gbar_estimator on the analysis host writes {topic}: {g:#}"
        );
    }
    source.finish(Duration::from_secs(60));
    // The run crossed from the DAQ host to the analysis host whole: the estimate of the events.
    let v = assert_estimate_matches(&est.finish(Duration::from_secs(60)), &reference);
    assert_eq!(v["complete"], true, "{v}");
    // The default Cyclone DDS peer on the third host got the estimate of every event used, the
    // same number.
    let got: serde_json::Value = serde_json::from_str(peer_estimate.finish(Duration::from_secs(60)).trim()).unwrap();
    assert_eq!(got["estimate"]["g_mean_m_s2"], v["g_mean_m_s2"], "{got}");
    // The monitor beside the estimator followed the run to its end. (Whether it then notices
    // the estimator's exit at once depends on the estimator's goodbye reaching it, else on the
    // lease; not what this test is about.)
    monitor.kill();
    let (_, lines, _) = monitor.finish_any(Duration::from_secs(10));
    assert!(lines.contains(&format!("used {used}")), "{lines}");
}

#[test]
fn where_multicast_does_not_reach_ros_static_peers_finds_the_peer() {
    // The peer's Cyclone DDS does not multicast and knows no peer: only a node that announces
    // itself to it by unicast (ROS_STATIC_PEERS) is found. Without the variable the same
    // estimator stays unseen: the control that shows the variable is what connects them.
    let dir = tempfile::tempdir().unwrap();
    let lab = Lab::new("b");
    let silent = "<CycloneDDS><Domain id=\"any\"><General><AllowMulticast>false</AllowMulticast></General>\
                  <Discovery><ParticipantIndex>auto</ParticipantIndex></Discovery></Domain></CycloneDDS>";
    let run = |name: &str, static_peers: Option<&str>, timeout_s: &str| -> (Option<i32>, String) {
        // The events reach the estimator over iceoryx2 on its own host; it publishes over DDS.
        let p = prefix(&format!("lab_{name}"));
        let mut est_cmd = estimator_cmd_idle("iox2", "ros2", "3");
        est_cmd
            .args(["--iox2-prefix", &p, "--domain-id", "45"])
            .args(on_interface("10.77.0.2"));
        if let Some(peers) = static_peers {
            est_cmd.env("ROS_STATIC_PEERS", peers);
        }
        // The peer first: a node announces itself when it starts, then every 10 s.
        let peer = Proc::start(
            dir.path(),
            &format!("py_{name}"),
            &mut lab.on(
                "peer",
                &cyclone_peer(
                    silent,
                    &[
                        "read-estimate",
                        "--domain",
                        "45",
                        "--until-used",
                        "1",
                        "--timeout",
                        timeout_s,
                    ],
                ),
            ),
        );
        peer.wait_for_stderr("ready", Duration::from_secs(30));
        let est = Proc::start(dir.path(), &format!("estimator_{name}"), &mut lab.on("ana", &est_cmd));
        Proc::start(
            dir.path(),
            &format!("source_{name}"),
            &mut lab.on("ana", source_cmd_atoms("iox2", 1, 100).args(["--iox2-prefix", &p])),
        )
        .finish(Duration::from_secs(60));
        let (code, out, err) = peer.finish_any(Duration::from_secs(60));
        est.finish_any(Duration::from_secs(60));
        (code, format!("{out}\n{err}"))
    };
    let (code, out) = run("static", Some("10.77.0.3"), "30");
    assert_eq!(code, Some(0), "with ROS_STATIC_PEERS the peer gets the estimate: {out}");
    let (code, out) = run("control", None, "6");
    assert_eq!(code, Some(1), "without it the peer finds nothing: {out}");
}

#[test]
fn gbar_nodes_on_two_routed_subnets_find_each_other_through_ros_static_peers() {
    // Before: the DAQ host's source and the analysis host's estimator, on two subnets joined by
    // a router, found each other through ROS_STATIC_PEERS (SPDP by unicast) but exchanged no
    // endpoint: RustDDS sent the discovery heartbeats and samples to the peers' multicast
    // locators, which are not routed. The source then published to nobody.
    let dir = tempfile::tempdir().unwrap();
    let lab = Lab::routed("r");
    let config = preset("paper-walls.toml");
    let (_, reference) = reference(&config, SEED, 200);
    let run = |name: &str, static_peers: bool, wait_s: &str| {
        let mut est = estimator_cmd_idle("ros2", "ros2", "4");
        est.args(["--domain-id", "46"]).args(on_interface("10.78.2.2"));
        let mut src = Command::new(gbar_bin());
        src.args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args(["--atoms", "200", "--seed", &SEED.to_string(), "--transport", "ros2"])
            .args(["--wait-for-readers", "1", "--wait-timeout", wait_s, "--domain-id", "46"])
            .args(on_interface("10.78.1.2"));
        if static_peers {
            est.env("ROS_STATIC_PEERS", "10.78.1.2");
            src.env("ROS_STATIC_PEERS", "10.78.2.2");
        }
        let est = Proc::start(dir.path(), &format!("estimator_{name}"), &mut lab.on("ana", &est));
        let src = Proc::start(dir.path(), &format!("source_{name}"), &mut lab.on("daq", &src));
        (
            src.finish_any(Duration::from_secs(60)),
            est.finish_any(Duration::from_secs(60)),
        )
    };
    // The control: without ROS_STATIC_PEERS no reader is found (multicast does not cross).
    let ((code, _, err), _) = run("control", false, "3");
    assert_eq!(code, Some(5), "the source found a reader across the router: {err}");
    // With it, the run crosses whole.
    let ((code, _, src_err), (_, out, err)) = run("static", true, "20");
    assert_eq!(code, Some(0), "{src_err}");
    let v = assert_estimate_matches(&out, &reference);
    assert_eq!(v["complete"], true, "{v}\n{err}");
}

//! Recording (MCAP) and replay: the Python `mcap` readers read our recordings, a replay gives
//! the same estimate, duplicate and missing ids are counted as the estimator counts them.

use std::process::Command;
use std::time::Duration;

use crate::support::*;

// ---- recording (MCAP) and replay ----

#[test]
fn a_recorded_run_is_read_by_the_python_mcap_readers_and_replays_to_the_same_estimate() {
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("rec");
    let config = preset("paper-walls.toml");
    let (events, reference) = reference(&config, SEED, ATOMS);
    let mcap = dir.path().join("run.mcap");
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    let rec = Proc::start(
        dir.path(),
        "record",
        Command::new(gbar_bin())
            .args(["record", "--exit-when-idle", "3", "--iox2-prefix", &p, "--out"])
            .arg(&mcap),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd("iox2", 2).args(["--iox2-prefix", &p, "--rate", "3000"]),
    )
    .finish(Duration::from_secs(60));
    assert_same_estimate(&est.finish(Duration::from_secs(60)), &reference);
    rec.finish(Duration::from_secs(60));

    // Independent readers: the Python mcap package with mcap-ros2-support, decoding each
    // message with the schema stored in the file.
    let script = r#"
import json, sys
from mcap.reader import make_reader
from mcap_ros2.decoder import DecoderFactory
r = make_reader(open(sys.argv[1], 'rb'), decoder_factories=[DecoderFactory()])
out = {'profile': r.get_header().profile, 'events': [], 'estimates': [], 'likelihood_lens': [], 'schemas': {}}
for schema, channel, message, msg in r.iter_decoded_messages():
    out['schemas'][channel.topic] = [schema.name, schema.encoding, channel.message_encoding]
    if channel.topic == '/gbar/events':
        out['events'].append([msg.event_id, msg.x_m, msg.z_m, msg.t_s, msg.surface, msg.stamp.sec])
    elif channel.topic == '/gbar/estimate':
        # NaN (no estimate before any event) is not JSON: null.
        out['estimates'].append([msg.n_used, msg.g_mean_m_s2 if msg.g_mean_m_s2 == msg.g_mean_m_s2 else None])
    elif channel.topic == '/gbar/likelihood':
        out['likelihood_lens'].append(len(msg.likelihood))
print(json.dumps(out))
"#;
    let o = Command::new(python()).args(["-c", script]).arg(&mcap).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["profile"], "ros2");
    assert_eq!(
        v["schemas"]["/gbar/estimate"],
        serde_json::json!(["gbar_msgs/msg/GravityEstimate", "ros2msg", "cdr"])
    );
    let got = v["events"].as_array().unwrap();
    assert_eq!(got.len(), events.len());
    for (i, (g, e)) in got.iter().zip(&events).enumerate() {
        assert_eq!(g[0], i as u64);
        assert_eq!(g[1].as_f64().unwrap(), e.position_m.x, "event {i}");
        assert_eq!(g[2].as_f64().unwrap(), e.position_m.z, "event {i}");
        assert_eq!(g[3].as_f64().unwrap(), e.t_s, "event {i}");
        assert_eq!(g[4], e.surface.code());
        assert!(g[5].as_i64().unwrap() > 1_700_000_000, "stamps are wall-clock times");
    }
    let last = v["estimates"].as_array().unwrap().last().unwrap().clone();
    assert_eq!(last[0], reference.counts().used);
    assert!(
        v["likelihood_lens"]
            .as_array()
            .unwrap()
            .iter()
            .all(|n| *n == config.estimator().grid_points())
    );

    // Replaying the recording through a fresh estimator reproduces the recorded final estimate.
    let p2 = prefix("replay");
    let est = Proc::start(
        dir.path(),
        "estimator2",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p2]),
    );
    Proc::start(
        dir.path(),
        "replay",
        Command::new(gbar_bin())
            .args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args([
                "--transport",
                "iox2",
                "--wait-for-readers",
                "1",
                "--as-fast-as-possible",
            ])
            .args(["--iox2-prefix", &p2, "--replay"])
            .arg(&mcap),
    )
    .finish(Duration::from_secs(60));
    let j: serde_json::Value = serde_json::from_str(est.finish(Duration::from_secs(60)).trim()).unwrap();
    assert_eq!(j["n_used"], last[0]);
    assert_eq!(j["g_mean_m_s2"].as_f64().unwrap(), last[1].as_f64().unwrap());

    // gbar plot draws the recording: the likelihood's CSV is the last recorded likelihood.
    let plots = dir.path().join("plots");
    let o = Command::new(gbar_bin())
        .arg("plot")
        .arg(&mcap)
        .arg("--out")
        .arg(&plots)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    for f in [
        "likelihood.svg",
        "likelihood.png",
        "estimate_history.svg",
        "estimate_history.png",
    ] {
        assert!(std::fs::metadata(plots.join(f)).unwrap().len() > 1000, "{f}");
    }
    let csv = std::fs::read_to_string(plots.join("likelihood.csv")).unwrap();
    assert_eq!(
        csv.lines().count(),
        1 + config.estimator().grid_points() as usize,
        "{}",
        &csv[..200]
    );
}

#[test]
fn gbar_estimate_counts_duplicate_and_missing_event_ids_like_the_estimator() {
    let dir = tempfile::tempdir().unwrap();
    let config = preset("paper-walls.toml");
    let csv = write_csv(dir.path(), &config, 5, 300);
    let text = std::fs::read_to_string(&csv).unwrap();
    let lines: Vec<&str> = text.lines().collect();
    // Drop rows 11..=15 (ids 10..14) and repeat rows 31..=33.
    let mut edited: Vec<&str> = Vec::new();
    for (i, l) in lines.iter().enumerate() {
        if (11..=15).contains(&i) {
            continue;
        }
        edited.push(l);
        if (31..=33).contains(&i) {
            edited.push(l);
        }
    }
    // And row 41 (id 40) again with another time: a conflict, not a duplicate.
    let conflicting = {
        let mut f: Vec<String> = lines[41].split(',').map(String::from).collect();
        f[4] = format!("{}", f[4].parse::<f64>().unwrap() * 1.5);
        f.join(",")
    };
    edited.push(&conflicting);
    let path = dir.path().join("edited.csv");
    std::fs::write(&path, edited.join("\n") + "\n").unwrap();
    let o = Command::new(gbar_bin())
        .args(["estimate", "--json", "--config"])
        .arg(preset_path("paper-walls.toml"))
        .arg("--events")
        .arg(&path)
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    assert_eq!(v["n_missing"], 5, "{v}");
    assert_eq!(v["n_duplicate"], 3, "{v}");
    assert_eq!(v["n_conflicting"], 1, "{v}");
    assert_eq!(v["n_events"], 295, "{v}");
}

#[test]
fn a_recording_keeps_the_qos_of_each_topic_as_rosbag2_does_and_rosbags_reads_the_bag() {
    // Issue 15: recordings had no `offered_qos_profiles`: replayed with rosbag2, /gbar/estimate
    // came back volatile instead of latched. `--out` without `.mcap` writes a rosbag2 bag
    // directory (metadata.yaml and one MCAP file), as `ros2 bag record -o DIR` does; `rosbags`
    // (PyPI), an independent reader, opens it.
    let dir = tempfile::tempdir().unwrap();
    let p = prefix("bag");
    let bag = dir.path().join("run_bag");
    let est = Proc::start(
        dir.path(),
        "estimator",
        estimator_cmd("iox2", "iox2").args(["--iox2-prefix", &p]),
    );
    let rec = Proc::start(
        dir.path(),
        "record",
        Command::new(gbar_bin())
            .args(["record", "--exit-when-idle", "3", "--iox2-prefix", &p, "--out"])
            .arg(&bag),
    );
    Proc::start(
        dir.path(),
        "source",
        source_cmd_atoms("iox2", 2, 400).args(["--iox2-prefix", &p]),
    )
    .finish(Duration::from_secs(60));
    let final_estimate: serde_json::Value = serde_json::from_str(est.finish(Duration::from_secs(60)).trim()).unwrap();
    rec.finish(Duration::from_secs(60));
    let script = r#"
import json, sys
from pathlib import Path
from rosbags.rosbag2 import Reader
from rosbags.typesys import Stores, get_typestore, get_types_from_msg
store = get_typestore(Stores.ROS2_HUMBLE)
out = {'topics': {}, 'last_g': None, 'events': 0}
with Reader(Path(sys.argv[1])) as r:
    for c in r.connections:
        q = c.ext.offered_qos_profiles
        out['topics'][c.topic] = {'type': c.msgtype, 'count': c.msgcount, 'hash': c.digest,
            'qos': [[p.history.name, p.depth, p.reliability.name, p.durability.name] for p in q]}
        store.register(get_types_from_msg(c.msgdef.data, c.msgtype))
    for c, t, raw in r.messages():
        m = store.deserialize_cdr(raw, c.msgtype)
        if c.topic == '/gbar/estimate' and m.n_used > 0:
            out['last_g'] = m.g_mean_m_s2
        if c.topic == '/gbar/events':
            out['events'] += 1
    out['message_count'] = r.message_count
# The MCAP file alone (no metadata.yaml): each channel's own QoS, as rosbag2's MCAP storage reads it.
from mcap.reader import make_reader
from rosbags.rosbag2.metadata import parse_qos
(f,) = Path(sys.argv[1]).glob('*.mcap')
channels = make_reader(open(f, 'rb')).get_summary().channels.values()
out['channels'] = {c.topic: [[p.history.name, p.depth, p.reliability.name, p.durability.name]
                             for p in parse_qos(c.metadata['offered_qos_profiles'])]
                   for c in channels}
out['channel_hashes'] = {c.topic: c.metadata.get('topic_type_hash') for c in channels}
print(json.dumps(out))
"#;
    let o = Command::new(python()).args(["-c", script]).arg(&bag).output().unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).unwrap();
    let latched = serde_json::json!([["KEEP_LAST", 1, "RELIABLE", "TRANSIENT_LOCAL"]]);
    for topic in ["/gbar/estimate", "/gbar/likelihood", "/gbar/run_info"] {
        assert_eq!(v["topics"][topic]["qos"], latched, "{topic}: {v}");
    }
    assert_eq!(
        v["topics"]["/gbar/events"]["qos"],
        serde_json::json!([["KEEP_LAST", 4096, "RELIABLE", "TRANSIENT_LOCAL"]]),
        "{v}"
    );
    for (topic, t) in v["topics"].as_object().unwrap() {
        assert_eq!(
            v["channels"][topic], t["qos"],
            "{topic}: the MCAP channel and metadata.yaml agree"
        );
    }
    assert_eq!(v["topics"]["/gbar/estimate"]["type"], "gbar_msgs/msg/GravityEstimate");
    // The REP-2011 type hash, in metadata.yaml (`type_description_hash`) and on each MCAP
    // channel (`topic_type_hash`), as rosbag2 (Jazzy) writes them.
    {
        use gbar::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RosMessage, RunInfo};
        for (topic, hash) in [
            ("/gbar/events", AnnihilationEvent::type_hash()),
            ("/gbar/estimate", GravityEstimate::type_hash()),
            ("/gbar/likelihood", Likelihood::type_hash()),
            ("/gbar/run_info", RunInfo::type_hash()),
        ] {
            assert_eq!(v["topics"][topic]["hash"], hash.as_str(), "{topic}: {v}");
            assert_eq!(v["channel_hashes"][topic], hash.as_str(), "{topic}: {v}");
        }
    }
    assert_eq!(v["events"], 400);
    assert_eq!(v["topics"]["/gbar/events"]["count"], 400);
    let total: u64 = v["topics"]
        .as_object()
        .unwrap()
        .values()
        .map(|t| t["count"].as_u64().unwrap())
        .sum();
    assert_eq!(v["message_count"], total);
    // The last recorded estimate is the estimator's final one, to the bit.
    assert_eq!(v["last_g"], final_estimate["g_mean_m_s2"]);
}

#[test]
fn record_never_overwrites_an_existing_recording_or_bag() {
    // Found by the adversarial pass of issue 15: `gbar record --out run.mcap` replaced an
    // existing recording by an empty one, without a word.
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("run.mcap");
    std::fs::write(&file, b"a recording of last night").unwrap();
    let bag = dir.path().join("bag");
    std::fs::create_dir(&bag).unwrap();
    for (out, what) in [(&file, "the file exists"), (&bag, "the directory exists")] {
        let o = Command::new(gbar_bin())
            .args([
                "record",
                "--exit-when-idle",
                "0.2",
                "--iox2-prefix",
                &prefix("no_over"),
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert!(!o.status.success(), "{err}");
        assert!(err.contains(what) && err.contains("never overwritten"), "{err}");
    }
    assert_eq!(std::fs::read(&file).unwrap(), b"a recording of last night");
    assert_eq!(std::fs::read_dir(&bag).unwrap().count(), 0);
}

#[test]
fn record_takes_an_upper_case_mcap_name_names_a_missing_directory_and_says_when_it_recorded_nothing() {
    // From the adversarial pass of issue 15: `--out RUN.MCAP` made a bag directory named
    // RUN.MCAP; a missing parent directory was reported as "No such file or directory" without
    // naming it; an empty recording was announced as "wrote DIR ()".
    let dir = tempfile::tempdir().unwrap();
    let record = |out: &std::path::Path| {
        Command::new(gbar_bin())
            .args([
                "record",
                "--exit-when-idle",
                "0.2",
                "--iox2-prefix",
                &prefix("rec_names"),
                "--out",
            ])
            .arg(out)
            .output()
            .unwrap()
    };
    let upper = dir.path().join("RUN.MCAP");
    let o = record(&upper);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(o.status.success(), "{err}");
    assert!(upper.is_file(), "an MCAP file, not a bag directory: {err}");
    assert!(err.contains("(no message)"), "{err}");
    let missing = dir.path().join("no/such/dir/run.mcap");
    let o = record(&missing);
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(!o.status.success());
    assert!(
        err.contains(&format!(
            "the directory {} does not exist",
            dir.path().join("no/such/dir").display()
        )),
        "{err}"
    );
    let o = record(&dir.path().join("no/bag"));
    let err = String::from_utf8_lossy(&o.stderr);
    assert!(
        err.contains(&format!(
            "the directory {} does not exist",
            dir.path().join("no").display()
        )),
        "{err}"
    );
}

#[test]
fn a_recording_of_remapped_topics_keeps_their_names_and_replays_and_several_channels_of_a_type_need_naming() {
    // With `--ros-args -r` the recorder writes the names it read (as rosbag2 does); gbar reads
    // a recording by the types of its channels, so that it replays whatever the names, and a
    // recording holding one type twice (two labs) is read only once told which channel.
    use gbar::live::names::TopicNames;
    use gbar::msg::RosMessage;
    let dir = tempfile::tempdir().unwrap();
    let event = |id: u64| {
        let e = gbar::event::Event {
            event_id: id,
            position_m: gbar::physics::geometry::Vec3::new(0.25, 0.0, -0.05),
            t_s: 0.17,
            surface: gbar::event::Surface::Wall,
        };
        gbar::msg::AnnihilationEvent::from_event(1, id, gbar::msg::Time::now(), &e)
    };
    let lab_a = TopicNames {
        events: "/lab_a/events".into(),
        ..Default::default()
    };
    let path = dir.path().join("lab_a.mcap");
    let mut rec = gbar::io::mcap::Recorder::create(&path, &lab_a).unwrap();
    rec.event(&event(0), 1).unwrap();
    rec.event(&event(1), 2).unwrap();
    assert_eq!(rec.counts().keys().copied().collect::<Vec<_>>(), ["/lab_a/events"]);
    rec.finish().unwrap();
    let channels: Vec<String> = mcap::MessageStream::new(&std::fs::read(&path).unwrap())
        .unwrap()
        .map(|m| m.unwrap().channel.topic.clone())
        .collect();
    assert_eq!(channels, ["/lab_a/events", "/lab_a/events"]);
    let r = gbar::io::mcap::read(&path, &TopicNames::default()).unwrap();
    assert_eq!(r.events.iter().map(|(_, e)| e.event_id).collect::<Vec<_>>(), [0, 1]);

    // Two channels of the events' type, as `ros2 bag record` of two labs writes them.
    let path = dir.path().join("two_labs.mcap");
    let mut w = mcap::Writer::new(std::io::BufWriter::new(std::fs::File::create(&path).unwrap())).unwrap();
    let schema = w
        .add_schema(
            &gbar::msg::AnnihilationEvent::ros_type_name(),
            "ros2msg",
            gbar::io::mcap::ros2msg_schema::<gbar::msg::AnnihilationEvent>().as_bytes(),
        )
        .unwrap();
    for (id, topic) in [(0u64, "/lab_a/events"), (7, "/lab_b/events")] {
        let channel = w.add_channel(schema, topic, "cdr", &Default::default()).unwrap();
        let header = mcap::records::MessageHeader {
            channel_id: channel,
            sequence: id as u32,
            log_time: id,
            publish_time: id,
        };
        w.write_to_known_channel(&header, &gbar::io::mcap::to_cdr(&event(id)))
            .unwrap();
    }
    w.finish().unwrap();
    drop(w);
    let e = gbar::io::mcap::read(&path, &TopicNames::default())
        .unwrap_err()
        .to_string();
    assert!(
        e.contains(
            "2 channels carry gbar_msgs/msg/AnnihilationEvent (/lab_a/events, /lab_b/events) and none is /gbar/events: \
             name the one to read with --ros-args -r /gbar/events:=TOPIC"
        ),
        "{e}"
    );
    let lab_b = TopicNames {
        events: "/lab_b/events".into(),
        ..Default::default()
    };
    let r = gbar::io::mcap::read(&path, &lab_b).unwrap();
    assert_eq!(r.events.iter().map(|(_, e)| e.event_id).collect::<Vec<_>>(), [7]);
    // And `gbar source --replay` takes the rule on its command line.
    let (code, err) = {
        let o = Command::new(gbar_bin())
            .args(["source", "--config"])
            .arg(preset_path("paper-walls.toml"))
            .args(["--transport", "iox2", "--iox2-prefix", &prefix("two_labs"), "--replay"])
            .arg(&path)
            .output()
            .unwrap();
        (o.status.code(), String::from_utf8_lossy(&o.stderr).into_owned())
    };
    assert_eq!(code, Some(2), "{err}");
    assert!(
        err.contains("name the one to read with --ros-args -r /gbar/events:=TOPIC"),
        "{err}"
    );
}

#[test]
fn a_recording_with_compressed_chunks_as_foxglove_and_the_python_writer_write_them_is_read() {
    // From the adversarial pass: `gbar source --replay` refused an MCAP whose chunks are zstd
    // or lz4 compressed ("Unsupported compression format 'zstd'"), the Python writer's default.
    let dir = tempfile::tempdir().unwrap();
    let plain = dir.path().join("plain.mcap");
    let mut rec = gbar::io::mcap::Recorder::create(&plain, &Default::default()).unwrap();
    for id in 0..50u64 {
        let e = gbar::event::Event {
            event_id: id,
            position_m: gbar::physics::geometry::Vec3::new(0.25, 0.0, -0.05 + id as f64 * 1e-3),
            t_s: 0.17,
            surface: gbar::event::Surface::Wall,
        };
        rec.event(
            &gbar::msg::AnnihilationEvent::from_event(1, id, gbar::msg::Time::now(), &e),
            1000 + id,
        )
        .unwrap();
    }
    rec.finish().unwrap();
    let original = gbar::io::mcap::read(&plain, &Default::default()).unwrap();
    let script = "import sys\nfrom mcap.reader import make_reader\nfrom mcap.writer import Writer, CompressionType\n\
        src, dst, comp = sys.argv[1:]\nw = Writer(open(dst, 'wb'), compression=getattr(CompressionType, comp))\n\
        w.start(profile='ros2')\nschemas, channels = {}, {}\n\
        for schema, channel, m in make_reader(open(src, 'rb')).iter_messages():\n\
        \x20   if schema.id not in schemas:\n\
        \x20       schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)\n\
        \x20   if channel.id not in channels:\n\
        \x20       channels[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata)\n\
        \x20   w.add_message(channels[channel.id], m.log_time, m.data, m.publish_time, m.sequence)\n\
        w.finish()\n";
    for comp in ["ZSTD", "LZ4"] {
        let out = dir.path().join(format!("{comp}.mcap"));
        let o = Command::new(python())
            .args(["-c", script])
            .arg(&plain)
            .arg(&out)
            .arg(comp)
            .output()
            .unwrap();
        assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
        let r = gbar::io::mcap::read(&out, &Default::default()).unwrap_or_else(|e| panic!("{comp}: {e}"));
        assert_eq!(r.events, original.events, "{comp}");
    }
}

//! The Rust message types and the `.msg` files of `gbar_msgs` do not drift, and the
//! shared-memory layouts are the same in Rust, C (msg/include/gbar_shm.h) and Python ctypes
//! (python/gbar_shm.py).

use std::collections::BTreeMap;
use std::process::Command;

use gbar::msg::{self, RosMessage, parse_msg};
use serde_reflection::{ContainerFormat, Format, Tracer, TracerConfig};

/// The ROS 2 type of a serde format of our message types.
fn ros_type(f: &Format) -> String {
    match f {
        Format::U8 => "uint8".into(),
        Format::Bool => "bool".into(),
        Format::U32 => "uint32".into(),
        Format::U64 => "uint64".into(),
        Format::I32 => "int32".into(),
        Format::F64 => "float64".into(),
        Format::Str => "string".into(),
        Format::Seq(inner) => format!("{}[]", ros_type(inner)),
        Format::TypeName(n) if n == "Time" => "builtin_interfaces/Time".into(),
        other => panic!("no ROS 2 type for serde format {other:?}"),
    }
}

/// (type, name) of each field of `T` in serde order.
fn rust_fields<T: serde::de::DeserializeOwned>() -> (Vec<(String, String)>, serde_reflection::Registry) {
    let mut tracer = Tracer::new(TracerConfig::default());
    tracer.trace_simple_type::<msg::Time>().unwrap();
    let (format, _) = tracer.trace_simple_type::<T>().unwrap();
    let registry = tracer.registry().unwrap();
    let Format::TypeName(name) = format else {
        panic!("not a struct")
    };
    let ContainerFormat::Struct(fields) = &registry[&name] else {
        panic!("{name} is not a struct with named fields")
    };
    (
        fields.iter().map(|f| (ros_type(&f.value), f.name.clone())).collect(),
        registry,
    )
}

fn check<T: RosMessage + serde::de::DeserializeOwned>() {
    let (ours, registry) = rust_fields::<T>();
    let (fields, _) = parse_msg(T::DEFINITION).unwrap();
    let theirs: Vec<(String, String)> = fields.into_iter().map(|f| (f.type_name, f.name)).collect();
    assert_eq!(
        ours,
        theirs,
        "{}: Rust fields (left) differ from msg/msg/{}.msg (right)",
        T::NAME,
        T::NAME
    );
    // builtin_interfaces/Time is int32 sec, uint32 nanosec.
    let ContainerFormat::Struct(time) = &registry["Time"] else {
        panic!()
    };
    let time: Vec<(String, String)> = time.iter().map(|f| (ros_type(&f.value), f.name.clone())).collect();
    assert_eq!(
        time,
        [
            ("int32".to_string(), "sec".to_string()),
            ("uint32".to_string(), "nanosec".to_string())
        ]
    );
}

#[test]
fn rust_message_types_match_the_msg_files_field_by_field() {
    check::<msg::AnnihilationEvent>();
    check::<msg::GravityEstimate>();
    check::<msg::Likelihood>();
    check::<msg::RunInfo>();
    assert_eq!(
        msg::GravityEstimate::dds_type_name(),
        "gbar_msgs::msg::dds_::GravityEstimate_"
    );
    assert_eq!(msg::RunInfo::ros_type_name(), "gbar_msgs/msg/RunInfo");
}

#[test]
fn surface_constants_of_the_msg_file_are_the_surface_codes() {
    let (_, constants) = parse_msg(msg::ANNIHILATION_EVENT_MSG).unwrap();
    let names: Vec<&str> = constants.iter().map(|c| c.name.as_str()).collect();
    assert_eq!(
        names,
        [
            "SURFACE_WALL",
            "SURFACE_FLOOR",
            "SURFACE_CEILING",
            "SURFACE_DISK_UPPER",
            "SURFACE_DISK_LOWER"
        ]
    );
    for (c, s) in constants.iter().zip(gbar::event::Surface::ALL) {
        assert_eq!(c.type_name, "uint8");
        assert_eq!(c.value.parse::<u8>().unwrap(), s.code(), "{}", c.name);
    }
    assert_eq!(msg::AnnihilationEvent::SURFACE_DISK_LOWER, 4);
}

#[test]
fn msg_parser_refuses_what_it_does_not_understand() {
    assert!(parse_msg("float64\n").is_err());
    assert!(parse_msg("float64 x 1.0\n").is_err());
    let (f, c) = parse_msg("# c\nuint8 A=1 # k\nfloat64[] v\n").unwrap();
    assert_eq!((f.len(), c.len()), (1, 1));
}

#[test]
fn time_converts_to_and_from_nanoseconds() {
    for ns in [
        0i64,
        1,
        999_999_999,
        1_000_000_000,
        1_797_294_930_409_637_539,
        -1,
        -1_500_000_000,
    ] {
        let t = msg::Time::from_ns(ns);
        assert!(t.nanosec < 1_000_000_000);
        assert_eq!(t.as_ns(), ns, "{t:?}");
    }
    assert_eq!(msg::Time::from_ns(i64::MAX).sec, i32::MAX);
}

/// {struct: {field: (offset, size)}, with "__size__"} of the Rust layouts.
fn rust_layouts() -> BTreeMap<String, BTreeMap<String, (usize, usize)>> {
    use gbar::transport::iox2::{
        AnnihilationEvent as E, GravityEstimate as G, LikelihoodHeader as L, RunInfoHeader as R,
    };
    use std::mem::{offset_of, size_of, size_of_val};
    macro_rules! layout {
        ($t:ty, $($f:ident),*) => {{
            let v: $t = unsafe { std::mem::zeroed() };
            let mut m = BTreeMap::new();
            $( m.insert(stringify!($f).to_string(), (offset_of!($t, $f), size_of_val(&v.$f))); )*
            m.insert("__size__".to_string(), (size_of::<$t>(), 0));
            m
        }};
    }
    BTreeMap::from([
        (
            "AnnihilationEvent".to_string(),
            layout!(E, stamp_ns, run_id, surface, _reserved, event_id, x_m, y_m, z_m, t_s),
        ),
        (
            "GravityEstimate".to_string(),
            layout!(
                G,
                stamp_ns,
                run_id,
                run_ended,
                truncated,
                nuisance_count,
                nuisance_at_prior_limit,
                n_received,
                n_used,
                n_rejected,
                n_duplicate,
                n_conflicting,
                n_missing,
                n_run_events,
                g_mean_m_s2,
                g_std_m_s2,
                g_mle_m_s2,
                ci68_low_m_s2,
                ci68_high_m_s2,
                ci95_low_m_s2,
                ci95_high_m_s2,
                p_g_negative,
                sign_prior_limit_m_s2,
                target_rel_precision,
                events_to_target,
                nuisance_ci68_width_ratio,
                nuisance_coarse,
                _reserved
            ),
        ),
        (
            "LikelihoodHeader".to_string(),
            layout!(L, stamp_ns, run_id, _reserved, n_used, g_first_m_s2, g_step_m_s2),
        ),
        (
            "RunInfoHeader".to_string(),
            layout!(R, stamp_ns, run_id, ended, interrupted, _reserved, n_events),
        ),
    ])
}

#[test]
fn shared_memory_layouts_have_the_documented_sizes() {
    let l = rust_layouts();
    assert_eq!(l["AnnihilationEvent"]["__size__"].0, 56);
    assert_eq!(l["GravityEstimate"]["__size__"].0, 176);
    assert_eq!(l["LikelihoodHeader"]["__size__"].0, 40);
    assert_eq!(l["RunInfoHeader"]["__size__"].0, 24);
}

fn parse_layouts(json: &str) -> BTreeMap<String, BTreeMap<String, (usize, usize)>> {
    let v: serde_json::Value = serde_json::from_str(json).unwrap_or_else(|e| panic!("{e}: {json}"));
    v.as_object()
        .unwrap()
        .iter()
        .map(|(s, fields)| {
            let m = fields
                .as_object()
                .unwrap()
                .iter()
                .map(|(f, os)| {
                    let os = os.as_array().unwrap();
                    (
                        f.clone(),
                        (
                            os[0].as_u64().unwrap() as usize,
                            os.get(1).map_or(0, |x| x.as_u64().unwrap() as usize),
                        ),
                    )
                })
                .collect();
            (s.clone(), m)
        })
        .collect()
}

#[test]
fn c_header_layouts_equal_the_rust_layouts() {
    let mut c = String::from("#include <stdio.h>\n#include <stddef.h>\n#include \"gbar_shm.h\"\n");
    c += "#define F(t, f) printf(\"\\\"%s\\\": [%zu, %zu],\", #f, offsetof(t, f), sizeof(((t*)0)->f))\n";
    c += "int main(void) { printf(\"{\");\n";
    let structs = [
        ("AnnihilationEvent", "gbar_annihilation_event"),
        ("GravityEstimate", "gbar_gravity_estimate"),
        ("LikelihoodHeader", "gbar_likelihood_header"),
        ("RunInfoHeader", "gbar_run_info_header"),
    ];
    let rust = rust_layouts();
    for (i, (name, c_name)) in structs.iter().enumerate() {
        c += &format!("printf(\"\\\"{name}\\\": {{\");\n");
        for f in rust[*name].keys().filter(|f| *f != "__size__") {
            c += &format!("F({c_name}, {f});\n");
        }
        c += &format!(
            "printf(\"\\\"__size__\\\": [%zu, 0]}}{}\", sizeof({c_name}));\n",
            if i + 1 < structs.len() { "," } else { "" }
        );
    }
    c += "printf(\"}\\n\"); return 0; }\n";
    let printed = compile_and_run("gcc", &["-std=c11"], "layout.c", &c);
    assert_eq!(parse_layouts(&printed), rust);
}

#[test]
fn python_ctypes_layouts_equal_the_rust_layouts() {
    let root = env!("CARGO_MANIFEST_DIR");
    let script = format!(
        "import json, sys; sys.path.insert(0, '{root}/python'); import gbar_shm as s; \
         print(json.dumps({{n: s.layout(getattr(s, n)) for n in ['AnnihilationEvent', 'GravityEstimate', 'LikelihoodHeader', 'RunInfoHeader']}}))"
    );
    let out = Command::new("python3")
        .args(["-c", &script])
        .output()
        .expect("python3 runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    assert_eq!(parse_layouts(&String::from_utf8(out.stdout).unwrap()), rust_layouts());
}

#[test]
fn python_service_limits_equal_the_rust_limits() {
    use gbar::transport::iox2::*;
    let root = env!("CARGO_MANIFEST_DIR");
    let names = [
        ("EVENTS_HISTORY", EVENTS_HISTORY),
        ("EVENTS_SUBSCRIBER_BUFFER", EVENTS_SUBSCRIBER_BUFFER),
        ("EVENTS_MAX_SUBSCRIBERS", EVENTS_MAX_SUBSCRIBERS),
        ("EVENTS_MAX_PUBLISHERS", EVENTS_MAX_PUBLISHERS),
        ("STATE_HISTORY", STATE_HISTORY),
        ("STATE_SUBSCRIBER_BUFFER", STATE_SUBSCRIBER_BUFFER),
        ("STATE_MAX_SUBSCRIBERS", STATE_MAX_SUBSCRIBERS),
        ("STATE_MAX_PUBLISHERS", STATE_MAX_PUBLISHERS),
        ("RUN_INFO_HISTORY", RUN_INFO_HISTORY),
        ("RUN_INFO_SUBSCRIBER_BUFFER", RUN_INFO_SUBSCRIBER_BUFFER),
        ("MAX_NODES", MAX_NODES),
    ];
    let list: Vec<String> = names.iter().map(|(n, _)| format!("s.{n}")).collect();
    let script = format!(
        "import sys; sys.path.insert(0, '{root}/python'); import gbar_shm as s; print(' '.join(str(x) for x in [{}]))",
        list.join(", ")
    );
    let out = Command::new("python3")
        .args(["-c", &script])
        .output()
        .expect("python3 runs");
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let py: Vec<usize> = String::from_utf8(out.stdout)
        .unwrap()
        .split_whitespace()
        .map(|x| x.parse().unwrap())
        .collect();
    let rust: Vec<usize> = names.iter().map(|(_, v)| *v).collect();
    assert_eq!(
        py, rust,
        "python/gbar_shm.py limits differ from crates/gbar-transport/src/iox2.rs"
    );
}

#[test]
fn journal_payload_is_the_shared_memory_layout_byte_for_byte() {
    use gbar::live::journal::{PAYLOAD_BYTES, decode_payload, encode};
    let m = msg::AnnihilationEvent {
        stamp: msg::Time::from_ns(1_797_294_930_409_637_539),
        run_id: 0xA1B2_C3D4,
        event_id: 0x0102_0304_0506_0708,
        x_m: 0.25,
        y_m: -1.5e-3,
        z_m: 0.0123,
        t_s: 0.0421,
        surface: msg::AnnihilationEvent::SURFACE_CEILING,
    };
    let shm = gbar::transport::iox2::AnnihilationEvent::from(&m);
    let bytes: &[u8] = unsafe {
        std::slice::from_raw_parts(
            (&shm as *const gbar::transport::iox2::AnnihilationEvent).cast::<u8>(),
            PAYLOAD_BYTES,
        )
    };
    assert_eq!(std::mem::size_of_val(&shm), PAYLOAD_BYTES);
    assert_eq!(&encode(&m)[4..4 + PAYLOAD_BYTES], bytes);
    assert_eq!(decode_payload(bytes.try_into().unwrap()), m);
}

/// The names, type names and limits a C or C++ peer needs, as Rust has them: (macro of
/// msg/include/gbar_shm.h without `GBAR_`, value).
fn shm_constants() -> Vec<(&'static str, String)> {
    use gbar::live::names::*;
    use gbar::transport::iox2::*;
    let n = |v: usize| v.to_string();
    vec![
        ("IOX2_DEFAULT_PREFIX", gbar::config::RawTransport::default().iox2_prefix),
        ("EVENTS_SERVICE", EVENTS_SERVICE.into()),
        ("ESTIMATE_SERVICE", ESTIMATE_SERVICE.into()),
        ("LIKELIHOOD_SERVICE", LIKELIHOOD_SERVICE.into()),
        ("RUN_INFO_SERVICE", RUN_INFO_SERVICE.into()),
        ("ANNIHILATION_EVENT_TYPE_NAME", ANNIHILATION_EVENT_TYPE_NAME.into()),
        ("GRAVITY_ESTIMATE_TYPE_NAME", GRAVITY_ESTIMATE_TYPE_NAME.into()),
        ("LIKELIHOOD_HEADER_TYPE_NAME", LIKELIHOOD_HEADER_TYPE_NAME.into()),
        ("RUN_INFO_HEADER_TYPE_NAME", RUN_INFO_HEADER_TYPE_NAME.into()),
        ("LIKELIHOOD_PAYLOAD_TYPE_NAME", std::any::type_name::<f64>().into()),
        ("RUN_INFO_PAYLOAD_TYPE_NAME", std::any::type_name::<u8>().into()),
        ("EVENTS_HISTORY", n(EVENTS_HISTORY)),
        ("EVENTS_SUBSCRIBER_BUFFER", n(EVENTS_SUBSCRIBER_BUFFER)),
        ("EVENTS_MAX_SUBSCRIBERS", n(EVENTS_MAX_SUBSCRIBERS)),
        ("EVENTS_MAX_PUBLISHERS", n(EVENTS_MAX_PUBLISHERS)),
        ("STATE_HISTORY", n(STATE_HISTORY)),
        ("STATE_SUBSCRIBER_BUFFER", n(STATE_SUBSCRIBER_BUFFER)),
        ("STATE_MAX_SUBSCRIBERS", n(STATE_MAX_SUBSCRIBERS)),
        ("STATE_MAX_PUBLISHERS", n(STATE_MAX_PUBLISHERS)),
        ("RUN_INFO_HISTORY", n(RUN_INFO_HISTORY)),
        ("RUN_INFO_SUBSCRIBER_BUFFER", n(RUN_INFO_SUBSCRIBER_BUFFER)),
        // gbar/run_info takes the publishers and subscribers of gbar/events (iox2.rs).
        ("RUN_INFO_MAX_SUBSCRIBERS", n(EVENTS_MAX_SUBSCRIBERS)),
        ("RUN_INFO_MAX_PUBLISHERS", n(EVENTS_MAX_PUBLISHERS)),
        ("MAX_NODES", n(MAX_NODES)),
        ("EVENT_SERVICE_MAX_NOTIFIERS", n(EVENT_SERVICE_MAX_NOTIFIERS)),
        ("EVENT_SERVICE_MAX_LISTENERS", n(EVENT_SERVICE_MAX_LISTENERS)),
        ("MAX_GRID_POINTS", gbar::config::MAX_GRID_POINTS.to_string()),
    ]
}

/// Compile `source` with `compiler` (and `flags`) against msg/include, run it, return stdout.
fn compile_and_run(compiler: &str, flags: &[&str], file: &str, source: &str) -> String {
    let dir = tempfile::tempdir().unwrap();
    let root = env!("CARGO_MANIFEST_DIR");
    let src = dir.path().join(file);
    std::fs::write(&src, source).unwrap();
    let exe = dir.path().join("peer");
    let out = Command::new(compiler)
        .args(flags)
        .args(["-Wall", "-Wextra", "-Werror", "-I"])
        .arg(format!("{root}/msg/include"))
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .output()
        .unwrap_or_else(|e| panic!("{compiler} runs: {e}"));
    assert!(out.status.success(), "{}", String::from_utf8_lossy(&out.stderr));
    let out = Command::new(&exe).output().unwrap();
    assert!(out.status.success());
    String::from_utf8(out.stdout).unwrap()
}

#[test]
fn the_c_header_gives_the_service_names_type_names_limits_and_prefix_of_the_rust_side() {
    // Issue 15: a C or C++ lab process could not open gbar's services from gbar_shm.h alone (the
    // type names were only in comments, no names, limits or prefix).
    let consts = shm_constants();
    let mut c = String::from(
        "#include <stdio.h>\n#include \"gbar_shm.h\"\n#define S(n) printf(\"%s=%s\\n\", #n, n)\n#define D(n) printf(\"%s=%d\\n\", #n, n)\nint main(void) {\n",
    );
    for (name, value) in &consts {
        let macro_kind = if value.parse::<u64>().is_ok() { "D" } else { "S" };
        c += &format!("    {macro_kind}(GBAR_{name});\n");
    }
    c += "    return 0;\n}\n";
    let printed = compile_and_run("gcc", &["-std=c11"], "consts.c", &c);
    let expected: String = consts.iter().map(|(n, v)| format!("GBAR_{n}={v}\n")).collect();
    assert_eq!(printed, expected);
}

#[test]
fn a_cxx_peer_finds_iceoryx2_type_names_on_the_header_structs_and_the_same_layouts() {
    // iceoryx2's C++ binding takes a payload's type name from `T::IOX2_TYPE_NAME`; without it,
    // it derives one from the C++ type and opening gbar's services fails with IncompatibleTypes.
    let rust = rust_layouts();
    let structs = [
        ("AnnihilationEvent", "gbar_annihilation_event"),
        ("GravityEstimate", "gbar_gravity_estimate"),
        ("LikelihoodHeader", "gbar_likelihood_header"),
        ("RunInfoHeader", "gbar_run_info_header"),
    ];
    let mut cc = String::from("#include <cstdio>\n#include <type_traits>\n#include \"gbar_shm.h\"\nint main() {\n");
    for (name, c_name) in structs {
        cc += &format!(
            "    static_assert(std::is_standard_layout<{c_name}>::value && std::is_trivially_copyable<{c_name}>::value, \"{c_name}\");\n\
             \x20   std::printf(\"{name} %s %zu\\n\", {c_name}::IOX2_TYPE_NAME, sizeof({c_name}));\n"
        );
    }
    cc += "    return 0;\n}\n";
    let printed = compile_and_run("g++", &["-std=c++17"], "peer.cpp", &cc);
    let type_names = [
        gbar::transport::iox2::ANNIHILATION_EVENT_TYPE_NAME,
        gbar::transport::iox2::GRAVITY_ESTIMATE_TYPE_NAME,
        gbar::transport::iox2::LIKELIHOOD_HEADER_TYPE_NAME,
        gbar::transport::iox2::RUN_INFO_HEADER_TYPE_NAME,
    ];
    let expected: String = structs
        .iter()
        .zip(type_names)
        .map(|((name, _), t)| format!("{name} {t} {}\n", rust[*name]["__size__"].0))
        .collect();
    assert_eq!(printed, expected);
}

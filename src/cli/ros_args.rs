//! ROS 2's command-line arguments on every node, as `ros2 run` and ROS 2's launch pass them:
//!
//! ```text
//! gbar estimator --config C.toml --ros-args -r __node:=est_a -r __ns:=/lab \
//!     -p estimator.grid_points:=801 --params-file params.yaml [--]
//! ```
//!
//! `-r __node:=NAME` (or `__name`) and `-r __ns:=/NS` rename the node; `-p KEY:=VALUE` and
//! `--params-file FILE` (the ROS 2 parameter file: `NODE:` or `/**:` → `ros__parameters:` →
//! keys, nested maps joined with `.`) set configuration keys `section.key` over the `--config`
//! file, validated as the file is (the file's parameters first, then `-p`, as in ROS 2).
//! `-r [NODE:]FROM:=TO` remaps gbar's ROS 2 topics as rcl does (`-r /gbar/events:=/lab_a/events`;
//! names relative to the node's namespace, `~` for the node's private names); a rule prefixed
//! with a node name applies to that node only (`-r gbar_estimator:__node:=est_a`). iceoryx2's
//! service names are not remapped (they follow `transport.iox2_prefix`).

use std::ffi::OsString;
use std::path::PathBuf;
use std::sync::OnceLock;

/// The ROS 2 arguments of this process.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RosArgs {
    /// `-r [NODE:]FROM:=TO`, in order (`__node`, `__ns` and topic rules).
    pub remaps: Vec<Remap>,
    /// `-p KEY:=VALUE`, in order.
    pub params: Vec<(String, String)>,
    /// `--params-file FILE`, in order.
    pub params_files: Vec<PathBuf>,
}

/// One `-r [NODE:]FROM:=TO` rule, as given (names checked, not yet expanded).
#[derive(Debug, Clone, PartialEq)]
pub struct Remap {
    /// The node the rule is for (`NODE:`); every node when absent.
    pub node: Option<String>,
    pub from: String,
    pub to: String,
}

impl Remap {
    fn applies_to(&self, node: &str) -> bool {
        self.node.as_deref().is_none_or(|n| n == node)
    }
}

static ROS_ARGS: OnceLock<RosArgs> = OnceLock::new();

/// This process's ROS 2 arguments (none before [`split`]).
pub fn get() -> &'static RosArgs {
    ROS_ARGS.get_or_init(RosArgs::default)
}

/// Take the `--ros-args … [--]` sections out of `args` (the command line, program name first),
/// keep them for [`get`], and return the rest for clap.
pub fn split(args: Vec<OsString>) -> Result<Vec<OsString>, String> {
    let mut rest = Vec::new();
    let mut ros = RosArgs::default();
    let mut it = args.into_iter();
    while let Some(a) = it.next() {
        if a != "--ros-args" {
            rest.push(a);
            continue;
        }
        while let Some(a) = it.next() {
            let a = a.to_string_lossy().into_owned();
            let mut value = |flag: &str| {
                it.next()
                    .map(|v| v.to_string_lossy().into_owned())
                    .ok_or_else(|| format!("--ros-args: {flag} needs a value"))
            };
            match a.as_str() {
                "--" => break,
                "--ros-args" => {}
                "-r" | "--remap" => ros.remaps.push(parse_remap(&value(&a)?)?),
                "-p" | "--param" => {
                    let p = value(&a)?;
                    let (k, v) = p
                        .split_once(":=")
                        .ok_or_else(|| format!("--ros-args -p {p}: a parameter is NAME:=VALUE"))?;
                    ros.params.push((k.to_string(), v.to_string()));
                }
                "--params-file" => ros.params_files.push(PathBuf::from(value(&a)?)),
                other => {
                    return Err(format!(
                        "--ros-args: `{other}` is not supported (gbar takes -r [NODE:]FROM:=TO, -p NAME:=VALUE, \
                         --params-file FILE)"
                    ));
                }
            }
        }
    }
    ROS_ARGS.set(ros).ok();
    Ok(rest)
}

/// A ROS 2 token: letters, digits and `_`, not starting with a digit.
fn is_token(s: &str) -> bool {
    !s.is_empty()
        && !s.starts_with(|c: char| c.is_ascii_digit())
        && s.chars().all(|c| c.is_ascii_alphanumeric() || c == '_')
}

fn check_node_name(name: &str) -> Result<String, String> {
    if is_token(name) {
        Ok(name.to_string())
    } else {
        Err(format!(
            "--ros-args -r __node:={name}: a ROS 2 node name is letters, digits and `_`, not starting with a digit"
        ))
    }
}

fn check_namespace(ns: &str) -> Result<String, String> {
    let ok = ns == "/" || (ns.starts_with('/') && ns[1..].split('/').all(is_token));
    if ok {
        Ok(ns.to_string())
    } else {
        Err(format!(
            "--ros-args -r __ns:={ns}: a ROS 2 namespace starts with `/` and is made of names (letters, digits and `_`, \
             not starting with a digit) separated by `/`, e.g. /lab or /lab/daq"
        ))
    }
}

/// One `-r` argument: `[NODE:]FROM:=TO`, its names checked as ROS 2 names.
fn parse_remap(r: &str) -> Result<Remap, String> {
    let (lhs, to) = r
        .split_once(":=")
        .ok_or_else(|| format!("--ros-args -r {r}: a remap is [NODE:]FROM:=TO"))?;
    // Names have no `:`; a `:` before `:=` ends the node's name.
    let (node, from) = match lhs.split_once(':') {
        Some((node, from)) => {
            if !is_token(node) {
                return Err(format!(
                    "--ros-args -r {r}: `{node}` before `:` is not a node name (letters, digits and `_`, not \
                     starting with a digit)"
                ));
            }
            (Some(node.to_string()), from)
        }
        None => (None, lhs),
    };
    let to = match from {
        "__node" | "__name" => check_node_name(to)?,
        "__ns" => check_namespace(to)?,
        _ => {
            check_topic_name(r, from)?;
            check_topic_name(r, to)?;
            to.to_string()
        }
    };
    Ok(Remap {
        node,
        from: from.to_string(),
        to,
    })
}

/// A topic name as ROS 2 writes it: `/absolute/name`, `relative/name` or `~/private/name`, made
/// of tokens (letters, digits and `_`, not starting with a digit) separated by `/`.
fn check_topic_name(rule: &str, name: &str) -> Result<(), String> {
    let body = name
        .strip_prefix("~/")
        .or_else(|| name.strip_prefix('/'))
        .unwrap_or(name);
    if name == "~" || (!body.is_empty() && body.split('/').all(is_token)) {
        Ok(())
    } else {
        Err(format!(
            "--ros-args -r {rule}: `{name}` is not a ROS 2 topic name (tokens of letters, digits and `_`, not \
             starting with a digit, separated by `/`; absolute `/a/b`, relative `a/b` or private `~/a`)"
        ))
    }
}

/// The first `-r [NODE:]KEY:=VALUE` with `KEY` one of `keys` for the node first named `node`
/// (rcl applies the first rule that matches, for names as for topics).
fn special(node: &str, keys: &[&str]) -> Option<String> {
    get()
        .remaps
        .iter()
        .find(|r| keys.contains(&r.from.as_str()) && r.applies_to(node))
        .map(|r| r.to.clone())
}

/// The node's name: `-r [default:]__node:=` if given, else `default` (e.g. `gbar_estimator`).
pub fn node_name(default: &str) -> String {
    special(default, &["__node", "__name"]).unwrap_or_else(|| default.to_string())
}

/// The node's namespace (`/` by default), from `-r [NODE:]__ns:=`, `default` being the node's
/// name in the code.
pub fn namespace(default: &str) -> String {
    special(default, &["__ns"]).unwrap_or_else(|| "/".to_string())
}

/// A topic name expanded to a fully qualified name for node `node` in namespace `ns`, as rcl
/// expands names: absolute stays, relative goes under the namespace, `~` is the node's own.
fn expand(name: &str, ns: &str, node: &str) -> String {
    let ns = ns.trim_end_matches('/');
    if name.starts_with('/') {
        name.to_string()
    } else if let Some(rest) = name.strip_prefix('~') {
        format!("{ns}/{node}{rest}")
    } else {
        format!("{ns}/{name}")
    }
}

/// gbar's topic names for the node first named `default`, after the topic rules that apply to
/// it (rcl matches a rule's `NODE:` against the node's final name, and expands both sides in
/// its namespace); and the rules that named none of gbar's topics, to be warned about.
pub fn topic_names(default: &str) -> (gbar::live::names::TopicNames, Vec<String>) {
    let (node, ns) = (node_name(default), namespace(default));
    let mut rules = Vec::new();
    let mut unused = Vec::new();
    for r in &get().remaps {
        if matches!(r.from.as_str(), "__node" | "__name" | "__ns") || !r.applies_to(&node) {
            continue;
        }
        let (from, to) = (expand(&r.from, &ns, &node), expand(&r.to, &ns, &node));
        if gbar::live::names::TopicNames::default()
            .pairs()
            .iter()
            .any(|(canonical, _)| *canonical == from)
        {
            rules.push((from, to));
        } else {
            let shown = match &r.node {
                Some(n) => format!("{n}:{}:={}", r.from, r.to),
                None => format!("{}:={}", r.from, r.to),
            };
            unused.push(format!("{shown} (`{}` is {from} here)", r.from));
        }
    }
    (gbar::live::names::TopicNames::remapped(&rules), unused)
}

/// The topics every ROS 2 node has (ros2-client's): gbar's topics may not be remapped onto them.
const STANDARD_TOPICS: [&str; 3] = ["/rosout", "/parameter_events", "/clock"];

/// Refuse names that would put two types on one topic: two of gbar's topics remapped onto one
/// name (a reader of one would decode the other's samples), or one onto a standard topic.
fn check_distinct(names: &gbar::live::names::TopicNames) -> Result<(), String> {
    let pairs = names.pairs();
    for (i, (a, to_a)) in pairs.iter().enumerate() {
        if let Some(t) = STANDARD_TOPICS.iter().find(|t| *t == to_a) {
            return Err(format!(
                "--ros-args -r: {a} is remapped to {t}, a topic every ROS 2 node has (another type): choose another name"
            ));
        }
        if let Some((b, _)) = pairs[i + 1..].iter().find(|(_, to_b)| to_b == to_a) {
            return Err(format!(
                "--ros-args -r: {a} and {b} are both remapped to {to_a}: each of gbar's topics needs a name of its own \
                 (they carry different types)"
            ));
        }
    }
    Ok(())
}

/// Whether a parameter file's node selector matches the node `/ns/node` (`ns` without its
/// trailing `/`, empty in the root namespace), as rcl matches them: `*` is one name, `**` any
/// number of names (`/**`, `/*`, `/lab/*`, `/**/est_a`); a selector without a leading `/` is
/// the node's bare name (`gbar_estimator`) or a relative path (`lab/est_a`).
fn selector_matches(selector: &str, ns: &str, node: &str) -> bool {
    if !selector.starts_with('/') && !selector.contains('/') {
        return selector == node || selector == "**" || selector == "*" && ns.is_empty();
    }
    let pattern: Vec<&str> = selector.trim_start_matches('/').split('/').collect();
    let name: Vec<&str> = ns
        .trim_start_matches('/')
        .split('/')
        .filter(|t| !t.is_empty())
        .chain(std::iter::once(node))
        .collect();
    fn glob(p: &[&str], n: &[&str]) -> bool {
        match p.split_first() {
            None => n.is_empty(),
            Some((&"**", rest)) => (0..=n.len()).any(|k| glob(rest, &n[k..])),
            Some((&t, rest)) => !n.is_empty() && (t == "*" || t == n[0]) && glob(rest, &n[1..]),
        }
    }
    glob(&pattern, &name)
}

/// Parameters every ROS 2 node accepts that gbar has no use for: a lab-wide parameter file may
/// set them for all nodes, and gbar ignores them (with a note on stderr) instead of refusing.
fn is_standard_ros_parameter(name: &str) -> bool {
    name == "use_sim_time" || name.starts_with("qos_overrides.") || name == "start_type_description_service"
}

/// The parameters of `--params-file` files for the node first named `default` (the entries
/// whose selector matches its final name and namespace, in file order, see
/// [`selector_matches`]), then those of `-p`, as (`section.key`, TOML value). ROS 2's standard
/// parameters (`use_sim_time`, …) are left out.
pub fn parameters(default: &str) -> Result<Vec<(String, String)>, String> {
    let ros = get();
    let node = &node_name(default);
    let namespace = namespace(default);
    let ns = namespace.trim_end_matches('/');
    let mut out = Vec::new();
    for file in &ros.params_files {
        let text = std::fs::read_to_string(file).map_err(|e| format!("--params-file {}: {e}", file.display()))?;
        let doc: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(&text).map_err(|e| format!("--params-file {}: {e}", file.display()))?;
        let Some(nodes) = doc.as_mapping() else {
            return Err(format!(
                "--params-file {}: expected a map of node names to `ros__parameters`",
                file.display()
            ));
        };
        for (selector, entry) in nodes {
            let Some(selector) = selector.as_str() else { continue };
            if !selector_matches(selector, ns, node) {
                continue;
            }
            let Some(params) = entry.get("ros__parameters") else {
                return Err(format!(
                    "--params-file {}: `{selector}` has no `ros__parameters`",
                    file.display()
                ));
            };
            flatten(params, "", &mut out).map_err(|e| format!("--params-file {}: {e}", file.display()))?;
        }
    }
    // `-p NAME:=VALUE`: VALUE is YAML, as ROS 2 reads it (`[10.0.0.5]` is a list of strings).
    for (k, v) in &ros.params {
        let y: serde_yaml_ng::Value =
            serde_yaml_ng::from_str(v).map_err(|e| format!("--ros-args -p {k}:={v}: not a YAML value: {e}"))?;
        out.push((
            k.clone(),
            yaml_leaf_as_toml(&y, k).map_err(|e| format!("--ros-args -p {k}:={v}: {e}"))?,
        ));
    }
    out.retain(|(k, _)| {
        let standard = is_standard_ros_parameter(k);
        if standard {
            eprintln!("gbar: note: ROS 2 parameter `{k}` ignored (gbar's nodes have no use for it)");
        }
        !standard
    });
    Ok(out)
}

/// Nested maps joined with `.`; each leaf as a TOML value.
fn flatten(v: &serde_yaml_ng::Value, prefix: &str, out: &mut Vec<(String, String)>) -> Result<(), String> {
    use serde_yaml_ng::Value as Y;
    match v {
        Y::Mapping(m) => {
            for (k, v) in m {
                let k = k
                    .as_str()
                    .ok_or_else(|| format!("a key under `{prefix}` is not a string"))?;
                let key = if prefix.is_empty() {
                    k.to_string()
                } else {
                    format!("{prefix}.{k}")
                };
                flatten(v, &key, out)?;
            }
            Ok(())
        }
        leaf => {
            out.push((prefix.to_string(), yaml_leaf_as_toml(leaf, prefix)?));
            Ok(())
        }
    }
}

/// A YAML parameter value as the TOML value of a configuration key.
fn yaml_leaf_as_toml(leaf: &serde_yaml_ng::Value, name: &str) -> Result<String, String> {
    let t: toml::Value = serde_yaml_ng::from_value(leaf.clone()).map_err(|e| format!("parameter `{name}`: {e}"))?;
    Ok(t.to_string())
}

/// How the parameters are named in errors (the origin of the configuration they make).
pub fn describe(params: &[(String, String)]) -> String {
    let list: Vec<String> = params.iter().map(|(k, v)| format!("{k}:={v}")).collect();
    format!("ROS 2 parameters {}", list.join(", "))
}

/// gbar's topic names for the node first named `default` (see [`topic_names`]), checked (two
/// topics on one name are refused), warning on stderr about each rule that names none of them
/// (rcl ignores such rules silently; a typo in a remap would leave the node on gbar's names,
/// unnoticed). Every node calls it once when it reads its configuration.
pub fn topics(default: &str) -> Result<gbar::live::names::TopicNames, String> {
    let (names, unused) = topic_names(default);
    check_distinct(&names)?;
    for rule in unused {
        eprintln!(
            "gbar: warning: --ros-args -r {rule} names none of this node's topics (/gbar/events, /gbar/estimate, \
             /gbar/likelihood, /gbar/run_info): ignored"
        );
    }
    Ok(names)
}

/// The nodes of process `default` (the node's name in the code: renamed by `-r __node:=`), in
/// the namespace of `-r __ns:=` (`/` by default), with gbar's topics as remapped.
pub fn nodes<'c>(config: &'c gbar::config::Config, default: &str) -> gbar::transport::open::Nodes<'c> {
    gbar::transport::open::Nodes::new(config, &node_name(default))
        .in_namespace(&namespace(default))
        .with_topics(topic_names(default).0)
}

#[cfg(test)]
mod tests {
    use super::selector_matches as m;

    #[test]
    fn names_expand_and_remaps_parse_as_rcl_reads_them() {
        use super::{expand, parse_remap};
        for (name, ns, node, want) in [
            ("/gbar/events", "/lab", "est", "/gbar/events"),
            ("events", "/lab", "est", "/lab/events"),
            ("events", "/", "est", "/events"),
            ("gbar/events", "/", "est", "/gbar/events"),
            ("~/events", "/lab", "est", "/lab/est/events"),
            ("~", "/", "est", "/est"),
        ] {
            assert_eq!(expand(name, ns, node), want, "{name} in {ns} for {node}");
        }
        let r = parse_remap("gbar_estimator:/gbar/estimate:=~/estimate").unwrap();
        assert_eq!(
            (r.node.as_deref(), r.from.as_str(), r.to.as_str()),
            (Some("gbar_estimator"), "/gbar/estimate", "~/estimate")
        );
        let r = parse_remap("__ns:=/lab").unwrap();
        assert_eq!((r.node, r.from.as_str(), r.to.as_str()), (None, "__ns", "/lab"));
        for bad in [
            "/gbar/events",
            "/gbar/events:=",
            "/gbar/events:=a//b",
            "x-y:__node:=a",
            "/a/:=b",
            ":=b",
        ] {
            assert!(parse_remap(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn selectors_match_as_rcl_matches_them() {
        for (sel, ns, node, want) in [
            ("/**", "", "gbar_estimator", true),
            ("/**", "/lab/daq", "est", true),
            ("/*", "", "gbar_estimator", true),
            ("/*", "/lab", "est", false),
            ("/lab/*", "/lab", "est", true),
            ("/lab/*", "/lab/daq", "est", false),
            ("/lab/**", "/lab/daq", "est", true),
            ("/**/est", "/lab/daq", "est", true),
            ("/**/est", "", "est", true),
            ("/**/est", "/lab", "other", false),
            ("/lab/est", "/lab", "est", true),
            ("/est", "/lab", "est", false),
            ("est", "/lab", "est", true),
            ("gbar_estimator", "", "gbar_estimator", true),
            ("other", "", "gbar_estimator", false),
            ("/*/*", "/lab", "est", true),
        ] {
            assert_eq!(m(sel, ns, node), want, "{sel} on {ns}/{node}");
        }
    }
}

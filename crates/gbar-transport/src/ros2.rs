//! The ROS 2 transport (ros2-client on RustDDS): topics `/gbar/events`, `/gbar/estimate`,
//! `/gbar/likelihood` and `/gbar/run_info` with the `gbar_msgs` types, under the DDS names ROS 2
//! uses (`rt/gbar/estimate`, `gbar_msgs::msg::dds_::GravityEstimate_`), so `ros2 topic echo`,
//! rosbag2, Foxglove and rclpy/rclcpp nodes read them.
//!
//! DDS is restricted to the configured interfaces (`[transport] dds_interfaces`, loopback by
//! default): RustDDS would otherwise multicast discovery on every interface. The domain id is
//! the configuration's, else `ROS_DOMAIN_ID`, else 0 (ros2-client does not read the variable).
//!
//! QoS: events reliable, transient local, keep-last [`EVENTS_DEPTH`], a full send window blocks
//! the publisher;
//! estimate, likelihood and run info reliable, transient local, keep-last 1, so a late joiner
//! gets the current state at once.

use std::net::IpAddr;
use std::time::{Duration, Instant};

use ros2_client::{
    Context, MessageTypeName, Name, Node, NodeName, NodeOptions, ParameterValue, QosProfile,
    qos::{Durability, History, WhenFull},
};
use rustdds::mio1::{Events, Interest, Poll, Token};

use gbar_core::config::Config;
use gbar_live::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RosMessage, RunInfo};
use gbar_live::{EstimateInput, EstimateSink, EventInput, EventSink, Incoming, TransportError};

const NAME: &str = "ROS 2";

/// Topic names (one source of truth: `gbar_live::names`).
pub use gbar_live::names::{ESTIMATE_TOPIC, EVENTS_TOPIC, LIKELIHOOD_TOPIC, RUN_INFO_TOPIC, TopicNames};

/// Keep-last depth of the `/gbar/events` writer: also its reliable send window (RustDDS blocks
/// the publisher while this many events are unacknowledged, so the writer itself never drops).
pub const EVENTS_DEPTH: usize = gbar_live::names::EVENTS_WRITER_QOS.depth;
/// Keep-last depth of our `/gbar/events` reader: the events received but not yet taken. Much
/// deeper than the writer's window, so that a reader busy folding events in for a while (the
/// writer can deliver a window every few ms) never overwrites unread events.
pub const EVENTS_READER_DEPTH: usize = 65_536;

/// QoS of our `/gbar/events` reader: [`events_qos`] with the deeper history, and volatile, so
/// that it matches every reliable writer (a transient-local reader would not match the
/// volatile publishers rclpy and rclcpp create by default). A restarted estimator therefore
/// gets only new events over ROS 2; over iceoryx2 it also gets the history back.
pub fn events_reader_qos() -> QosProfile {
    events_qos()
        .durability(Durability::Volatile)
        .history(History::KeepLast {
            depth: EVENTS_READER_DEPTH,
        })
}

/// QoS of `/gbar/events`: reliable, transient local, keep-last [`EVENTS_DEPTH`]; a full send
/// window blocks the publisher rather than dropping, and a reader that joins late (a restarted
/// estimator) is sent the last [`EVENTS_DEPTH`] events (volatile readers, e.g. `ros2 topic
/// echo` by default, match too).
pub fn events_qos() -> QosProfile {
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Block)
        .durability(durability(gbar_live::names::EVENTS_WRITER_QOS))
        .history(History::KeepLast { depth: EVENTS_DEPTH })
}

/// QoS of the state topics: reliable, transient local, keep-last 1 (latched).
pub fn state_qos() -> QosProfile {
    let q = gbar_live::names::STATE_WRITER_QOS;
    QosProfile::publisher_default()
        .reliability_reliable(WhenFull::Wait(Duration::from_millis(500)))
        .durability(durability(q))
        .history(History::KeepLast { depth: q.depth })
}

fn durability(q: gbar_live::names::WriterQos) -> Durability {
    if q.transient_local {
        Durability::TransientLocal
    } else {
        Durability::Volatile
    }
}

fn err(what: impl Into<String>, e: impl std::error::Error + Send + Sync + 'static) -> TransportError {
    TransportError::library(NAME, what, e)
}

/// The domain id: the configuration's, else `ROS_DOMAIN_ID`, else 0.
pub fn domain_id(config: &Config) -> Result<u16, TransportError> {
    if let Some(id) = config.transport().ros_domain_id() {
        return Ok(id);
    }
    match std::env::var("ROS_DOMAIN_ID") {
        Err(_) => Ok(0),
        Ok(s) if s.trim().is_empty() => Ok(0),
        Ok(s) => match s.trim().parse::<u16>() {
            Ok(id) if id <= gbar_core::config::MAX_ROS_DOMAIN_ID => Ok(id),
            _ => Err(TransportError::new(
                NAME,
                "reading ROS_DOMAIN_ID",
                format!("`{s}` is not a domain id 0..={}", gbar_core::config::MAX_ROS_DOMAIN_ID),
            )),
        },
    }
}

/// The configuration as ROS 2 parameters (read-only): one per key of the TOML, named
/// `section.key`, plus `config_toml` with the whole text.
pub fn parameters(config: &Config) -> Vec<(String, ParameterValue)> {
    let mut out = vec![(
        "config_toml".to_string(),
        ParameterValue::String(config.to_toml_string()),
    )];
    let value = toml::Value::try_from(config.raw()).expect("a validated configuration serialises");
    if let toml::Value::Table(sections) = value {
        for (section, body) in sections {
            if let toml::Value::Table(keys) = body {
                for (key, v) in keys {
                    if let Some(p) = parameter_value(&v) {
                        out.push((format!("{section}.{key}"), p));
                    }
                }
            }
        }
    }
    out
}

fn parameter_value(v: &toml::Value) -> Option<ParameterValue> {
    Some(match v {
        toml::Value::Boolean(b) => ParameterValue::Boolean(*b),
        toml::Value::Integer(i) => ParameterValue::Integer(*i),
        toml::Value::Float(f) => ParameterValue::Double(*f),
        toml::Value::String(s) => ParameterValue::String(s.clone()),
        toml::Value::Array(a) if a.iter().all(|x| x.is_float() || x.is_integer()) => ParameterValue::DoubleArray(
            a.iter()
                .map(|x| x.as_float().unwrap_or_else(|| x.as_integer().unwrap_or(0) as f64))
                .collect(),
        ),
        toml::Value::Array(a) if a.iter().all(|x| x.is_str()) => {
            ParameterValue::StringArray(a.iter().filter_map(|x| x.as_str().map(String::from)).collect())
        }
        _ => return None,
    })
}

/// Where a node's DDS discovers and talks: its interfaces and static peers.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Discovery {
    /// The interfaces DDS uses (multicast discovery, advertised locators, bound sockets); `None`
    /// for every interface of the host.
    pub interfaces: Option<Vec<IpAddr>>,
    /// Hosts announced to by unicast as well (`ROS_STATIC_PEERS`).
    pub static_peers: Vec<IpAddr>,
}

impl Discovery {
    /// `127.0.0.1`, `every interface`, plus the static peers if any.
    pub fn describe(&self) -> String {
        let mut s = match &self.interfaces {
            None => "every interface".to_string(),
            Some(a) => a.iter().map(|ip| ip.to_string()).collect::<Vec<_>>().join(", "),
        };
        if !self.static_peers.is_empty() {
            let p: Vec<String> = self.static_peers.iter().map(|ip| ip.to_string()).collect();
            s += &format!(" (static peers {})", p.join(", "));
        }
        s
    }
}

/// A node's discovery from its configuration and the ROS 2 environment (`env` reads a
/// variable), as msg/README.md documents it:
///
/// - `[transport] dds_interfaces` set to other addresses than loopback: those interfaces;
/// - else `ROS_AUTOMATIC_DISCOVERY_RANGE`: unset, `SYSTEM_DEFAULT` or `LOCALHOST`: loopback
///   (gbar's default, where ROS 2's is `SUBNET`); `SUBNET`: every interface of the host;
///   `OFF` is refused (RustDDS cannot switch its multicast discovery off);
/// - `ROS_STATIC_PEERS` (`;`-separated addresses or host names): announced to by unicast as
///   well, for hosts that multicast does not reach. Refused with loopback only, which cannot
///   reach another host.
pub fn discovery(config: &Config, env: impl Fn(&str) -> Option<String>) -> Result<Discovery, TransportError> {
    let configured = config.transport().dds_interfaces().to_vec();
    let loopback = IpAddr::V4(std::net::Ipv4Addr::LOCALHOST);
    // ROS_LOCALHOST_ONLY=1 (deprecated since Jazzy, still honoured by rcl): this host only,
    // over everything else.
    if env("ROS_LOCALHOST_ONLY").is_some_and(|v| v.trim() == "1") {
        return Ok(Discovery {
            interfaces: Some(vec![loopback]),
            static_peers: Vec::new(),
        });
    }
    let loopback_only = configured == [loopback];
    let refuse = |what: &str, why: String| Err(TransportError::new(NAME, what.to_string(), why));
    let range = env("ROS_AUTOMATIC_DISCOVERY_RANGE").map(|r| r.trim().to_ascii_uppercase());
    let interfaces = match range.as_deref() {
        None | Some("") | Some("SYSTEM_DEFAULT") | Some("LOCALHOST") => Some(configured),
        Some("SUBNET") if loopback_only => None,
        Some("SUBNET") => Some(configured),
        Some("OFF") => {
            return refuse(
                "reading ROS_AUTOMATIC_DISCOVERY_RANGE",
                "`OFF` is not supported: gbar's DDS (RustDDS) always discovers by multicast on its \
                 interfaces; use LOCALHOST (this host only), or [transport] dds_interfaces and \
                 ROS_STATIC_PEERS for other hosts"
                    .to_string(),
            );
        }
        Some(other) => {
            return refuse(
                "reading ROS_AUTOMATIC_DISCOVERY_RANGE",
                format!("`{other}` is not one of SUBNET, LOCALHOST, OFF, SYSTEM_DEFAULT"),
            );
        }
    };
    let mut static_peers = Vec::new();
    for entry in env("ROS_STATIC_PEERS").unwrap_or_default().split(';') {
        let entry = entry.trim();
        if entry.is_empty() {
            continue;
        }
        let ip = match entry.parse::<IpAddr>() {
            Ok(ip) => ip,
            Err(_) => {
                use std::net::ToSocketAddrs;
                match (entry, 0u16).to_socket_addrs().map(|mut a| a.find(|a| a.is_ipv4())) {
                    Ok(Some(a)) => a.ip(),
                    _ => {
                        return refuse(
                            "reading ROS_STATIC_PEERS",
                            format!("`{entry}` is neither an IPv4 address nor a host name this host resolves"),
                        );
                    }
                }
            }
        };
        if ip.is_ipv6() || ip.is_unspecified() || ip.is_multicast() {
            return refuse(
                "reading ROS_STATIC_PEERS",
                format!("`{entry}` is not the IPv4 address of a host"),
            );
        }
        if interfaces.as_ref().is_some_and(|i| i.iter().all(|a| a.is_loopback())) && !ip.is_loopback() {
            return refuse(
                "reading ROS_STATIC_PEERS",
                format!(
                    "the peer {entry} is another host, which loopback (gbar's default) cannot reach: set \
                     [transport] dds_interfaces to this host's address on that network (e.g. `--ros-args -p \
                     'transport.dds_interfaces:=[\"10.0.0.5\"]'`), or ROS_AUTOMATIC_DISCOVERY_RANGE=SUBNET"
                ),
            );
        }
        if !static_peers.contains(&ip) {
            static_peers.push(ip);
        }
    }
    Ok(Discovery {
        interfaces,
        static_peers,
    })
}

/// Refuse configured DDS addresses that no interface of this host has, or whose interface is
/// down: RustDDS would otherwise start and find nobody, silently (or fail with "Could not find
/// free ParticipantId", which does not name the address).
fn check_interfaces(wanted: &[IpAddr]) -> Result<(), TransportError> {
    let local = local_ipv4_addresses().map_err(|e| err("listing the host's network interfaces", e))?;
    for a in wanted {
        match local.iter().find(|(ip, _, _)| IpAddr::V4(*ip) == *a) {
            None => {
                let have: Vec<String> = local.iter().map(|(ip, name, _)| format!("{ip} ({name})")).collect();
                return Err(TransportError::new(
                    NAME,
                    "checking [transport] dds_interfaces".to_string(),
                    format!(
                        "no interface of this host has the address {a}; its IPv4 addresses are: {}",
                        have.join(", ")
                    ),
                ));
            }
            Some((_, name, false)) => {
                return Err(TransportError::new(
                    NAME,
                    "checking [transport] dds_interfaces".to_string(),
                    format!("the interface {name} of {a} is down"),
                ));
            }
            Some(_) => {}
        }
    }
    Ok(())
}

/// The host's IPv4 addresses: (address, interface name, whether the interface is up).
fn local_ipv4_addresses() -> std::io::Result<Vec<(std::net::Ipv4Addr, String, bool)>> {
    let mut out = Vec::new();
    let mut head: *mut libc::ifaddrs = std::ptr::null_mut();
    // SAFETY: getifaddrs fills `head` with a list we free below with freeifaddrs; each entry's
    // ifa_addr is either null or points to a sockaddr of the family it names.
    unsafe {
        if libc::getifaddrs(&mut head) != 0 {
            return Err(std::io::Error::last_os_error());
        }
        let mut p = head;
        while !p.is_null() {
            let ifa = &*p;
            if !ifa.ifa_addr.is_null() && i32::from((*ifa.ifa_addr).sa_family) == libc::AF_INET {
                let sin = &*(ifa.ifa_addr as *const libc::sockaddr_in);
                let ip = std::net::Ipv4Addr::from(u32::from_be(sin.sin_addr.s_addr));
                let name = std::ffi::CStr::from_ptr(ifa.ifa_name).to_string_lossy().into_owned();
                let up = ifa.ifa_flags & (libc::IFF_UP as u32) != 0;
                out.push((ip, name, up));
            }
            p = ifa.ifa_next;
        }
        libc::freeifaddrs(head);
    }
    Ok(out)
}

/// The DDS type name of `rcl_interfaces/msg/Log` (`/rosout`).
const LOG_DDS_TYPE: &str = "rcl_interfaces::msg::dds_::Log_";

/// Have every endpoint of gbar's types, and of `/rosout`, announce its REP-2011 type hash in
/// its DDS USER_DATA (`typehash=RIHS01_…;`) as rmw implementations do since Iron (through our
/// RustDDS patch, vendor/rustdds/GBAR-PATCH.md). Set once per process, before the first
/// endpoint.
fn announce_type_hashes() {
    static ONCE: std::sync::Once = std::sync::Once::new();
    ONCE.call_once(|| {
        use gbar_live::type_hash::{TypeLibrary, user_data_for_hash};
        let set = rustdds::discovery::endpoint_user_data::set_endpoint_user_data_for_type;
        set(
            &AnnihilationEvent::dds_type_name(),
            user_data_for_hash(&AnnihilationEvent::type_hash()),
        );
        set(
            &GravityEstimate::dds_type_name(),
            user_data_for_hash(&GravityEstimate::type_hash()),
        );
        set(
            &Likelihood::dds_type_name(),
            user_data_for_hash(&Likelihood::type_hash()),
        );
        set(&RunInfo::dds_type_name(), user_data_for_hash(&RunInfo::type_hash()));
        let log = TypeLibrary::gbar()
            .type_hash("rcl_interfaces/msg/Log")
            .expect("Log's definition is embedded");
        set(LOG_DDS_TYPE, user_data_for_hash(&log));
        // ros2-client's own endpoints: /parameter_events, /clock, ros_discovery_info and the
        // parameter services' requests and replies.
        for (dds_type, hash) in gbar_live::type_hash::standard_endpoint_hashes() {
            set(&dds_type, user_data_for_hash(&hash));
        }
    });
}

/// A ROS 2 node on its own DDS participant, with its spinner running (the spinner answers
/// discovery and parameter requests; it stops when the node is dropped).
/// Writes a node's log lines on `/rosout` (`rcl_interfaces/msg/Log`, the logger named as the
/// node), where rqt_console, `ros2 topic echo /rosout` and bags find them. Cheap to clone and
/// usable from any thread.
#[derive(Clone)]
pub struct RosLogger {
    handle: std::sync::Arc<ros2_client::rosout::NodeLoggingHandle>,
    /// The node's participant: which `/rosout` readers discovery knows ([`RosLogger::flush`]).
    participant: rustdds::DomainParticipant,
    /// The logger's name as ROS 2 forms it: the namespace and the node joined with `.`
    /// (`lab.est_a` for `/lab/est_a`; `gbar_estimator` in the root namespace).
    name: String,
}

/// The severity of a log line (the ROS 2 levels gbar uses).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum LogLevel {
    Info,
    Warn,
    Error,
}

impl RosLogger {
    /// Before the node goes: wait (at most `timeout`) until the `/rosout` writer has matched
    /// every `/rosout` reader that discovery knows, and they have acknowledged every line, so
    /// that a short-lived node's lines are not lost (a source's run can end before a reader
    /// that discovery already knows is matched). Returns at once when nobody reads `/rosout`.
    pub fn flush(&self, timeout: Duration) {
        use ros2_client::rosout::RosoutRaw;
        let writer = self.handle.rosout_writer();
        let Some(w) = writer.as_ref() else { return };
        let deadline = Instant::now() + timeout;
        let mut matched = 0usize;
        loop {
            matched_readers(w, &mut matched);
            let known = self
                .participant
                .discovered_readers()
                .iter()
                .filter(|r| r.subscription_topic_data.topic_name() == "rt/rosout")
                .count();
            if matched >= known || Instant::now() >= deadline {
                break;
            }
            std::thread::sleep(Duration::from_millis(20));
        }
        let _ = w.wait_for_acknowledgments(deadline.saturating_duration_since(Instant::now()));
    }

    /// Publish one line (`msg` without the node's name, which is the logger's name).
    pub fn log(&self, level: LogLevel, msg: &str) {
        use ros2_client::rosout::RosoutRaw;
        let level = match level {
            LogLevel::Info => ros2_client::log::LogLevel::Info,
            LogLevel::Warn => ros2_client::log::LogLevel::Warn,
            LogLevel::Error => ros2_client::log::LogLevel::Error,
        };
        let h = &*self.handle;
        h.rosout_raw(
            ros2_client::builtin_interfaces::Time::now(),
            level,
            &self.name,
            msg,
            "",
            "",
            0,
        );
    }
}

pub struct Ros2 {
    node: Node,
    context: Context,
    domain: u16,
    /// gbar's topic names on this node (remapped or not).
    topics: TopicNames,
    /// Stops the `~/get_type_description` server's thread.
    type_description_stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
}

impl Drop for Ros2 {
    fn drop(&mut self) {
        self.type_description_stop
            .store(true, std::sync::atomic::Ordering::Relaxed);
    }
}

impl Ros2 {
    /// The node's `/rosout` writer.
    pub fn logger(&self) -> RosLogger {
        RosLogger {
            handle: std::sync::Arc::new(self.node.logging_handle()),
            participant: self.context.domain_participant(),
            name: self
                .node
                .fully_qualified_name()
                .trim_start_matches('/')
                .replace('/', "."),
        }
    }

    /// Create node `name` (e.g. `gbar_estimator`) in `namespace` (`/` by default) for `config`,
    /// with gbar's topics named `topics`.
    pub fn new(config: &Config, namespace: &str, name: &str, topics: TopicNames) -> Result<Ros2, TransportError> {
        announce_type_hashes();
        let domain = domain_id(config)?;
        let d = discovery(config, |k| std::env::var(k).ok())?;
        let interfaces = match &d.interfaces {
            Some(interfaces) => {
                check_interfaces(interfaces)?;
                interfaces.clone()
            }
            // Every interface: named one by one (RustDDS left unrestricted did not reach a
            // Cyclone DDS peer on another host of a lab network; the lab test shows it does now).
            None => local_ipv4_addresses()
                .map_err(|e| err("listing the host's network interfaces", e))?
                .into_iter()
                .filter(|(_, _, up)| *up)
                .map(|(ip, _, _)| IpAddr::V4(ip))
                .collect(),
        };
        let participant = rustdds::DomainParticipantBuilder::new(domain)
            .with_only_networks(interfaces)
            .with_static_peers(d.static_peers.clone())
            .build()
            .map_err(|e| {
                err(
                    format!("creating a DDS participant in domain {domain} on {}", d.describe()),
                    e,
                )
            })?;
        let context =
            Context::from_domain_participant(participant).map_err(|e| err("creating the ROS 2 context", e))?;
        // The parameters are declared with the node, then frozen: the configuration of a
        // running node does not change (a changed analysis is a new run).
        let frozen = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let is_frozen = frozen.clone();
        let mut options = NodeOptions::new()
            .enable_rosout(true)
            .parameter_validator(Box::new(move |name, _| {
                if is_frozen.load(std::sync::atomic::Ordering::SeqCst) {
                    Err(format!(
                        "parameter `{name}` is read-only: restart the node with another --config"
                    ))
                } else {
                    Ok(())
                }
            }));
        for (k, v) in parameters(config) {
            options = options.declare_parameter(&k, v);
        }
        let mut node = context
            .new_node(
                NodeName::new(namespace, name)
                    .map_err(|e| err(format!("node name {name} in namespace {namespace}"), e))?,
                options,
            )
            .map_err(|e| err(format!("creating node {name}"), e))?;
        frozen.store(true, std::sync::atomic::Ordering::SeqCst);
        let spinner = node.spinner().map_err(|e| err("creating the spinner", e))?;
        let type_description_stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let fqn = node.fully_qualified_name();
        crate::type_description::serve(&mut node, &fqn, type_description_stop.clone())
            .map_err(|e| TransportError::new(NAME, "creating the ~/get_type_description service", e))?;
        std::thread::Builder::new()
            .name(format!("{name}-spinner"))
            .spawn(move || {
                let _ = futures::executor::block_on(spinner.spin());
            })
            .map_err(|e| err("starting the spinner thread", e))?;
        Ok(Ros2 {
            node,
            context,
            domain,
            topics,
            type_description_stop,
        })
    }

    pub fn node(&self) -> &Node {
        &self.node
    }

    fn topic<M: RosMessage>(&mut self, name: &str, qos: &QosProfile) -> Result<rustdds::Topic, TransportError> {
        let (ns, base) = name.rsplit_once('/').expect("topic names are absolute");
        let ns = if ns.is_empty() { "/" } else { ns };
        self.node
            .create_topic(
                &Name::new(ns, base).map_err(|e| err(format!("topic name {name}"), e))?,
                MessageTypeName::new(gbar_live::msg::PACKAGE, M::NAME),
                qos,
            )
            .map_err(|e| err(format!("creating topic {name}"), e))
    }

    /// Publisher of `/gbar/run_info` and `/gbar/events`.
    pub fn event_publisher(&mut self) -> Result<EventPublisher, TransportError> {
        let names = self.topics.clone();
        // ros2-client publishers, so that they are the node's in the ROS graph
        // (ros_discovery_info); they wait for the readers' acknowledgements at exit (our patch of
        // ros2-client), so that the end of the run reaches every reader before the source goes.
        let run_info_topic = self.topic::<RunInfo>(&names.run_info, &state_qos())?;
        let events_topic = self.topic::<AnnihilationEvent>(&names.events, &events_qos())?;
        let run_info = self
            .node
            .create_publisher::<RunInfo>(&run_info_topic, Some(state_qos()))
            .map_err(|e| err(format!("creating a writer on {}", names.run_info), e))?;
        let events = self
            .node
            .create_publisher::<AnnihilationEvent>(&events_topic, Some(events_qos()))
            .map_err(|e| err(format!("creating a writer on {}", names.events), e))?;
        Ok(EventPublisher {
            names,
            run_info,
            events,
            matched: 0,
            first_acknowledged: false,
        })
    }

    /// Subscriptions of `/gbar/events` and `/gbar/run_info`.
    pub fn event_subscriber(&mut self) -> Result<EventSubscriber, TransportError> {
        let names = self.topics.clone();
        let events_topic = self.topic::<AnnihilationEvent>(&names.events, &events_qos())?;
        let mut events = self
            .node
            .create_subscription::<AnnihilationEvent>(&events_topic, Some(events_reader_qos()))
            .map_err(|e| err(format!("subscribing to {}", names.events), e))?;
        let run_info_topic = self.topic::<RunInfo>(&names.run_info, &state_qos())?;
        let mut run_info = self
            .node
            .create_subscription::<RunInfo>(&run_info_topic, Some(state_qos()))
            .map_err(|e| err(format!("subscribing to {}", names.run_info), e))?;
        let poll = Poll::new().map_err(|e| err("creating a poll", e))?;
        poll.registry()
            .register(&mut events, Token(0), Interest::READABLE)
            .map_err(|e| err("registering the events subscription", e))?;
        poll.registry()
            .register(&mut run_info, Token(1), Interest::READABLE)
            .map_err(|e| err("registering the run-info subscription", e))?;
        let taker = EventTaker {
            names: names.clone(),
            events,
            run_info,
            poll,
            poll_events: Events::with_capacity(8),
        };
        let (to, received) = std::sync::mpsc::channel();
        let queued = std::sync::Arc::new(std::sync::atomic::AtomicUsize::new(0));
        let stop = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (q, s) = (queued.clone(), stop.clone());
        let taker = std::thread::Builder::new()
            .name("gbar-dds-events".into())
            .spawn(move || taker.run(to, &q, &s))
            .map_err(|e| err("starting the thread that takes the events", e))?;
        Ok(EventSubscriber {
            names,
            received,
            queued,
            stop,
            taker: Some(taker),
        })
    }

    /// Publishers of `/gbar/estimate` and `/gbar/likelihood`: the node's publishers (in the ROS
    /// graph), which wait for the readers' acknowledgements of the final estimate at exit.
    ///
    /// Refused when another estimator already publishes `/gbar/estimate` in the domain (see
    /// [`Ros2::refuse_a_second_estimator`]).
    pub fn estimate_publisher(&mut self) -> Result<EstimatePublisher, TransportError> {
        let names = self.topics.clone();
        self.refuse_a_second_estimator()?;
        let t = self.topic::<GravityEstimate>(&names.estimate, &state_qos())?;
        let estimate = self
            .node
            .create_publisher::<GravityEstimate>(&t, Some(state_qos()))
            .map_err(|e| err(format!("creating a writer on {}", names.estimate), e))?;
        let t = self.topic::<Likelihood>(&names.likelihood, &state_qos())?;
        let likelihood = self
            .node
            .create_publisher::<Likelihood>(&t, Some(state_qos()))
            .map_err(|e| err(format!("creating a writer on {}", names.likelihood), e))?;
        Ok(EstimatePublisher {
            names,
            estimate,
            likelihood,
        })
    }

    /// Refuse to start a second estimator in the domain: two would alternate on
    /// `/gbar/estimate` and readers could not tell them apart (issue 12, item 12).
    ///
    /// DDS has no exclusive writer, and a killed estimator's writer stays discovered until its
    /// participant's lease expires, so "a writer of /gbar/estimate exists" would also refuse a
    /// restart after a crash. A live estimator is told apart by what it does: it always holds
    /// its latest estimate for late readers (transient local), a dead one sends nothing. So a
    /// reader listens for up to [`ESTIMATOR_CHECK`] (or [`ESTIMATOR_CHECK_MAX`] while a writer
    /// is discovered but silent); an estimate received means a live estimator.
    ///
    /// Two estimators started within the same second can both pass (DDS offers nothing
    /// atomic to decide between them).
    fn refuse_a_second_estimator(&mut self) -> Result<(), TransportError> {
        let names = self.topics.clone();
        let start = Instant::now();
        let mut reader = self.estimate_subscriber()?;
        let gids = [reader.estimate.gid(), reader.likelihood.gid()];
        // The check's reader is dropped when it ends: out of the node's graph entry too.
        let withdraw = |node: &mut Node| {
            for g in gids {
                node.remove_reader(g);
            }
        };
        loop {
            let heard = reader.estimates(Duration::from_millis(50))?;
            if let Some(e) = heard.last() {
                // Withdraw the reader before the process exits, so that the running
                // estimator's writer does not wait for its acknowledgements.
                drop(reader);
                withdraw(&mut self.node);
                std::thread::sleep(Duration::from_millis(200));
                return Err(TransportError::new(
                    NAME,
                    format!("creating a writer on {}", names.estimate),
                    format!(
                        "another estimator already publishes on {} in DDS domain {} \
                         (its latest estimate: run {}, {} events used): stop it, or give this one \
                         another --domain-id (one estimator per domain)",
                        names.estimate, self.domain, e.run_id, e.n_used
                    ),
                ));
            }
            let waited = start.elapsed();
            let silent_writer = reader.publishers().unwrap_or(0) > 0;
            if waited >= ESTIMATOR_CHECK_MAX || (!silent_writer && waited >= ESTIMATOR_CHECK) {
                drop(reader);
                withdraw(&mut self.node);
                return Ok(());
            }
        }
    }

    /// Subscriptions of `/gbar/estimate` and `/gbar/likelihood`.
    pub fn estimate_subscriber(&mut self) -> Result<EstimateSubscriber, TransportError> {
        let names = self.topics.clone();
        let t = self.topic::<GravityEstimate>(&names.estimate, &state_qos())?;
        let mut estimate = self
            .node
            .create_subscription::<GravityEstimate>(&t, Some(state_qos()))
            .map_err(|e| err(format!("subscribing to {}", names.estimate), e))?;
        let t = self.topic::<Likelihood>(&names.likelihood, &state_qos())?;
        let likelihood = self
            .node
            .create_subscription::<Likelihood>(&t, Some(state_qos()))
            .map_err(|e| err(format!("subscribing to {}", names.likelihood), e))?;
        let poll = Poll::new().map_err(|e| err("creating a poll", e))?;
        poll.registry()
            .register(&mut estimate, Token(0), Interest::READABLE)
            .map_err(|e| err("registering the estimate subscription", e))?;
        Ok(EstimateSubscriber {
            names,
            estimate,
            likelihood,
            poll,
            poll_events: Events::with_capacity(8),
            participant: self.context.domain_participant(),
            last_estimate_ns: i64::MIN,
            last_likelihood_ns: i64::MIN,
            estimate_settled: false,
            likelihood_settled: false,
        })
    }
}

/// A writer's wait for its readers' acknowledgements of `what` it wrote on `topic` (within
/// `timeout`), as our error.
fn acknowledged<E: std::error::Error + Send + Sync + 'static>(
    topic: &str,
    what: &str,
    r: Result<bool, E>,
    timeout: Duration,
) -> Result<(), TransportError> {
    match r {
        Ok(true) => Ok(()),
        Ok(false) => Err(TransportError::new(
            NAME,
            format!("closing {topic}"),
            format!(
                "the readers did not acknowledge {what} within {:.1} s",
                timeout.as_secs_f64()
            ),
        )),
        Err(e) => Err(err(format!("closing {topic}"), e)),
    }
}

/// The readers `writer` itself has matched: `matched`, the count of its latest
/// PublicationMatched status, updated from the status events queued since.
fn matched_readers<M: serde::Serialize>(writer: &ros2_client::Publisher<M>, matched: &mut usize) -> usize {
    while let Some(status) = writer.try_recv_status() {
        if let rustdds::DataWriterStatus::PublicationMatched { current, .. } = status {
            *matched = usize::try_from(current.count()).unwrap_or(0);
        }
    }
    *matched
}

/// Wait for readiness, at most `timeout`; a signal (Ctrl-C, SIGTERM) interrupts the wait like a
/// timeout, and the caller's loop then sees its stop flag.
fn poll(poll: &mut Poll, events: &mut Events, timeout: Duration) -> std::io::Result<()> {
    match poll.poll(events, Some(timeout)) {
        Err(e) if e.kind() == std::io::ErrorKind::Interrupted => Ok(()),
        r => r,
    }
}

/// Publishes `/gbar/run_info` and `/gbar/events`.
pub struct EventPublisher {
    names: TopicNames,
    run_info: ros2_client::Publisher<RunInfo>,
    events: ros2_client::Publisher<AnnihilationEvent>,
    /// Readers the events writer itself has matched (its latest PublicationMatched status).
    matched: usize,
    /// Whether the first event was written and acknowledged (or waited for).
    first_acknowledged: bool,
}

/// How long the first event waits for the readers' acknowledgement (see [`EventPublisher`]'s
/// `event`).
pub const FIRST_EVENT_ACK_TIMEOUT: Duration = Duration::from_secs(10);

impl EventSink for EventPublisher {
    fn run_info(&mut self, info: &RunInfo) -> Result<(), TransportError> {
        if info.ended {
            // The end goes out once the readers hold every event (acknowledged), so that it
            // reaches them after the run's last event, not before it (two topics are not
            // ordered with each other). Not acknowledged in time: sent anyway, and a reader
            // then shows the events still on their way as missing until they arrive.
            let _ = self.events.wait_for_acknowledgments(FIRST_EVENT_ACK_TIMEOUT);
        }
        self.run_info
            .publish(info.clone())
            .map_err(|e| err(format!("publishing on {}", self.names.run_info), e))
    }

    fn event(&mut self, event: &AnnihilationEvent) -> Result<(), TransportError> {
        self.events
            .publish(*event)
            .map_err(|e| err(format!("publishing on {}", self.names.events), e))?;
        // The first event waits until the matched readers acknowledge it. A reader can be
        // matched by our writer before it has matched the writer itself (discovery of each side
        // by the other is separate); what the writer sends meanwhile the reader drops, and it
        // is recovered only by repair, a few hundred samples per heartbeat round: a run written
        // at full speed into that window reached a loaded estimator over tens of seconds (CI).
        // An acknowledgement proves the reader has matched us; then the run flows at full speed.
        if !self.first_acknowledged {
            self.first_acknowledged = true;
            if self.readers() > 0 {
                let _ = self.events.wait_for_acknowledgments(FIRST_EVENT_ACK_TIMEOUT);
            }
        }
        Ok(())
    }

    fn flush(&mut self) -> Result<(), TransportError> {
        Ok(())
    }

    fn readers(&mut self) -> usize {
        // Readers the events *writer* has matched (ours or any other DDS implementation's), not
        // those the participant's discovery knows of: a reader is in discovery before the
        // writer has matched it, and RustDDS's writer neither holds back for nor keeps samples
        // for a reader it has not matched yet (with no reliable reader its send window is
        // open and `wait_for_acknowledgments` returns at once). Waiting on discovery let a
        // source write a whole run before its writer matched the estimator, which then got
        // only the tail of it (seen in CI; reproduced with datagrams dropped on loopback).
        matched_readers(&self.events, &mut self.matched)
    }

    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        acknowledged(
            &self.names.events,
            "every event",
            self.events.wait_for_acknowledgments(timeout),
            timeout,
        )?;
        let left = deadline.saturating_duration_since(Instant::now());
        acknowledged(
            &self.names.run_info,
            "the end of the run",
            self.run_info.wait_for_acknowledgments(left),
            timeout,
        )
    }
}

/// Receives `/gbar/events` and `/gbar/run_info`. A thread of its own takes every sample from
/// DDS as it arrives and queues it: the reader's keep-last history cannot push back on the
/// writer, so an estimator busy folding (a re-grid of the adaptive grid over many events, a
/// slow exact analysis) must not be the one emptying it, or a flood overflows it (seen: 9362
/// of 10⁶ events lost while the adaptive grid re-gridded).
pub struct EventSubscriber {
    names: TopicNames,
    received: std::sync::mpsc::Receiver<Result<Incoming, TransportError>>,
    /// Items taken from DDS and not yet handed to the estimator.
    queued: std::sync::Arc<std::sync::atomic::AtomicUsize>,
    stop: std::sync::Arc<std::sync::atomic::AtomicBool>,
    taker: Option<std::thread::JoinHandle<()>>,
}

/// What the taking thread owns.
struct EventTaker {
    names: TopicNames,
    events: ros2_client::Subscription<AnnihilationEvent>,
    run_info: ros2_client::Subscription<RunInfo>,
    poll: Poll,
    poll_events: Events,
}

impl EventTaker {
    /// Take what has arrived: run infos first, the ends of runs handed out after the events
    /// (see [`EventPublisher`]'s `run_info`).
    fn drain(&mut self, out: &mut Vec<Incoming>) {
        let mut ends = Vec::new();
        loop {
            match self.run_info.take() {
                Ok(Some((m, _))) if m.ended => ends.push(Incoming::RunInfo(m)),
                Ok(Some((m, _))) => out.push(Incoming::RunInfo(m)),
                Ok(None) => break,
                Err(e) => out.push(Incoming::Malformed {
                    what: format!("{}: {e:?}", self.names.run_info),
                }),
            }
        }
        loop {
            match self.events.take() {
                Ok(Some((m, _))) => out.push(Incoming::Event(m)),
                Ok(None) => break,
                Err(e) => out.push(Incoming::Malformed {
                    what: format!("{}: {e:?}", self.names.events),
                }),
            }
        }
        out.append(&mut ends);
    }

    /// Take and queue until `stop`; past [`MAX_QUEUED_EVENTS`] queued, stop taking (the
    /// history then overflows and the lost events show as missing).
    fn run(
        mut self,
        to: std::sync::mpsc::Sender<Result<Incoming, TransportError>>,
        queued: &std::sync::atomic::AtomicUsize,
        stop: &std::sync::atomic::AtomicBool,
    ) {
        use std::sync::atomic::Ordering;
        let mut batch = Vec::new();
        while !stop.load(Ordering::Relaxed) {
            if queued.load(Ordering::Relaxed) >= MAX_QUEUED_EVENTS {
                std::thread::sleep(Duration::from_millis(5));
                continue;
            }
            self.drain(&mut batch);
            if batch.is_empty() {
                // Edge-triggered readiness: a wake-up means "drain again". The short slice
                // also covers samples that arrived between the drain and the poll.
                if let Err(e) = poll(&mut self.poll, &mut self.poll_events, Duration::from_millis(20)) {
                    let _ = to.send(Err(err(format!("waiting on {}", self.names.events), e)));
                    return;
                }
                continue;
            }
            queued.fetch_add(batch.len(), Ordering::Relaxed);
            for m in batch.drain(..) {
                if to.send(Ok(m)).is_err() {
                    return; // the subscriber is gone
                }
            }
        }
    }
}

impl Drop for EventSubscriber {
    fn drop(&mut self) {
        self.stop.store(true, std::sync::atomic::Ordering::Relaxed);
        if let Some(t) = self.taker.take() {
            let _ = t.join();
        }
    }
}

/// Events the subscriber's thread may hold from DDS before it stops taking (about 100 MB),
/// and as many the estimator may hold. A keep-last reader cannot push back on the writer: if
/// nobody took, its history would overflow and events would be lost. So the thread takes
/// everything as it arrives, whatever the estimator is doing; only a backlog beyond this (a
/// flood far faster than the analysis, for a long time) loses events, and those show as
/// `n_missing`.
pub const MAX_QUEUED_EVENTS: usize = 1 << 20;

impl EventInput for EventSubscriber {
    fn max_queued(&self) -> usize {
        MAX_QUEUED_EVENTS
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<Incoming>) -> Result<(), TransportError> {
        use std::sync::mpsc::RecvTimeoutError;
        let first = match self.received.recv_timeout(timeout) {
            Ok(m) => m,
            Err(RecvTimeoutError::Timeout) => return Ok(()),
            Err(RecvTimeoutError::Disconnected) => {
                return Err(TransportError::new(
                    NAME,
                    format!("reading {}", self.names.events),
                    "the thread taking the samples from DDS stopped".to_string(),
                ));
            }
        };
        let mut n = 0;
        for m in std::iter::once(first).chain(std::iter::from_fn(|| self.received.try_recv().ok())) {
            n += 1;
            match m {
                Ok(m) => out.push(m),
                Err(e) => {
                    self.queued.fetch_sub(n, std::sync::atomic::Ordering::Relaxed);
                    return Err(e);
                }
            }
        }
        self.queued.fetch_sub(n, std::sync::atomic::Ordering::Relaxed);
        Ok(())
    }
}

/// Publishes `/gbar/estimate` and `/gbar/likelihood`.
pub struct EstimatePublisher {
    names: TopicNames,
    estimate: ros2_client::Publisher<GravityEstimate>,
    likelihood: ros2_client::Publisher<Likelihood>,
}

impl EstimateSink for EstimatePublisher {
    fn publish(&mut self, e: &GravityEstimate, l: &Likelihood) -> Result<(), TransportError> {
        self.likelihood
            .publish(l.clone())
            .map_err(|x| err(format!("publishing on {}", self.names.likelihood), x))?;
        self.estimate
            .publish(*e)
            .map_err(|x| err(format!("publishing on {}", self.names.estimate), x))
    }

    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError> {
        let deadline = Instant::now() + timeout;
        acknowledged(
            &self.names.estimate,
            "the final estimate",
            self.estimate.wait_for_acknowledgments(timeout),
            timeout,
        )?;
        let left = deadline.saturating_duration_since(Instant::now());
        acknowledged(
            &self.names.likelihood,
            "the final likelihood",
            self.likelihood.wait_for_acknowledgments(left),
            timeout,
        )
    }
}

/// Receives `/gbar/estimate` and `/gbar/likelihood`.
pub struct EstimateSubscriber {
    names: TopicNames,
    estimate: ros2_client::Subscription<GravityEstimate>,
    likelihood: ros2_client::Subscription<Likelihood>,
    poll: Poll,
    poll_events: Events,
    participant: rustdds::DomainParticipant,
    /// Stamps of the newest estimate and likelihood handed out: an older sample is dropped.
    /// RustDDS was seen to deliver a transient-local sample to a reader that joined during a
    /// run after newer live samples; the state topics only ever move forward.
    last_estimate_ns: i64,
    last_likelihood_ns: i64,
    /// Whether the first batch (a late joiner's backlog) was reduced to its newest sample.
    estimate_settled: bool,
    likelihood_settled: bool,
}

/// How long a starting estimator listens for another one's estimate when no other writer of
/// `/gbar/estimate` is discovered (discovery on one host takes well under a second).
pub const ESTIMATOR_CHECK: Duration = Duration::from_millis(1500);

/// How long it listens while another writer is discovered but sends nothing (a killed
/// estimator whose participant's lease has not yet expired).
pub const ESTIMATOR_CHECK_MAX: Duration = Duration::from_secs(3);

/// How long a reader's first batch of estimates is drained, with nothing new arriving, before
/// its newest is handed out (see `EstimateSubscriber::estimates`).
pub const SETTLE: Duration = Duration::from_millis(300);

/// The longest a reader's first batch is drained.
pub const SETTLE_MAX: Duration = Duration::from_secs(5);

impl EstimateSubscriber {
    /// Append the estimates received, dropping any older than the newest handed out.
    fn take_estimates(&mut self, out: &mut Vec<GravityEstimate>) {
        while let Ok(Some((m, _))) = self.estimate.take() {
            if m.stamp.as_ns() >= self.last_estimate_ns {
                self.last_estimate_ns = m.stamp.as_ns();
                out.push(m);
            }
        }
    }
}

impl EstimateInput for EstimateSubscriber {
    fn publishers(&mut self) -> Option<usize> {
        // Writers of rt/gbar/estimate found by discovery (any DDS implementation's).
        let dds_name = format!("rt{}", self.names.estimate);
        Some(
            self.participant
                .discovered_writers()
                .iter()
                .filter(|w| w.publication_topic_data.topic_name == dds_name)
                .count(),
        )
    }

    fn estimates(&mut self, timeout: Duration) -> Result<Vec<GravityEstimate>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut out = Vec::new();
            self.take_estimates(&mut out);
            if !out.is_empty() && !self.estimate_settled {
                // A reader that joins late is sent, oldest first, every estimate the writer
                // still holds (RustDDS keeps what no reader has acknowledged), possibly over
                // several repair rounds: the first one handed out would be stale (a late
                // `gbar echo estimate --count 1` printed the run's first estimate). So the first
                // batch is drained for SETTLE and only its newest estimate is handed out.
                // The backlog can take seconds to come through while the estimator publishes
                // fast (seen: the newest of 0.3 s of it was 1.5–4.6 s old), so the draining
                // goes on until SETTLE passes with nothing new, or the newest estimate is
                // fresh (stamped within SETTLE of now: a live one), at most SETTLE_MAX.
                let start = Instant::now();
                let mut last_new = start;
                loop {
                    poll(&mut self.poll, &mut self.poll_events, Duration::from_millis(20))
                        .map_err(|e| err(format!("waiting on {}", self.names.estimate), e))?;
                    let before = out.len();
                    self.take_estimates(&mut out);
                    if out.len() > before {
                        last_new = Instant::now();
                    }
                    let newest_age_ns = gbar_live::msg::now_ns() - self.last_estimate_ns;
                    let fresh = newest_age_ns >= 0 && (newest_age_ns as u128) < SETTLE.as_nanos();
                    if fresh || last_new.elapsed() >= SETTLE || start.elapsed() >= SETTLE_MAX {
                        break;
                    }
                }
                self.estimate_settled = true;
                out = out.split_off(out.len() - 1);
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !out.is_empty() || left.is_zero() {
                return Ok(out);
            }
            poll(
                &mut self.poll,
                &mut self.poll_events,
                left.min(Duration::from_millis(20)),
            )
            .map_err(|e| err(format!("waiting on {}", self.names.estimate), e))?;
        }
    }

    fn likelihoods(&mut self) -> Result<Vec<Likelihood>, TransportError> {
        let mut out = Vec::new();
        while let Ok(Some((m, _))) = self.likelihood.take() {
            if m.stamp.as_ns() >= self.last_likelihood_ns {
                self.last_likelihood_ns = m.stamp.as_ns();
                out.push(m);
            }
        }
        // As for the estimates: of the first batch (a late joiner's backlog), the newest.
        if !out.is_empty() && !self.likelihood_settled {
            self.likelihood_settled = true;
            out = out.split_off(out.len() - 1);
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn config(interfaces: &str) -> Config {
        let base = Config::load(
            &std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../launch_configs/paper-walls.toml"),
        )
        .unwrap();
        if interfaces.is_empty() {
            return base;
        }
        let p = vec![("transport.dds_interfaces".to_string(), interfaces.to_string())];
        base.with_parameters(&p, "test").unwrap()
    }

    fn with_env<'a>(vars: &'a [(&'a str, &'a str)]) -> impl Fn(&str) -> Option<String> + 'a {
        move |k| vars.iter().find(|(n, _)| *n == k).map(|(_, v)| v.to_string())
    }

    #[test]
    fn discovery_follows_the_ros_environment_unless_interfaces_are_configured() {
        let lo = Some(vec![IpAddr::V4(std::net::Ipv4Addr::LOCALHOST)]);
        let lab: IpAddr = "10.77.0.2".parse().unwrap();
        let d = |c: &Config, v: &[(&str, &str)]| discovery(c, with_env(v));
        let default = config("");
        assert_eq!(d(&default, &[]).unwrap().interfaces, lo, "loopback by default");
        for r in ["LOCALHOST", "SYSTEM_DEFAULT", "", "localhost"] {
            assert_eq!(
                d(&default, &[("ROS_AUTOMATIC_DISCOVERY_RANGE", r)]).unwrap().interfaces,
                lo,
                "{r}"
            );
        }
        assert_eq!(
            d(&default, &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")])
                .unwrap()
                .interfaces,
            None
        );
        let e = d(&default, &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "OFF")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("OFF") && e.contains("ROS_STATIC_PEERS"), "{e}");
        let e = d(&default, &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "LAN")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("`LAN`") && e.contains("SUBNET"), "{e}");
        // Configured interfaces win over the range.
        let configured = config("[\"10.77.0.2\"]");
        // ROS_LOCALHOST_ONLY=1 wins over the range, the configuration and the static peers.
        let only = [
            ("ROS_LOCALHOST_ONLY", "1"),
            ("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET"),
            ("ROS_STATIC_PEERS", "10.77.0.3"),
        ];
        for c in [&default, &configured] {
            let want = Discovery {
                interfaces: lo.clone(),
                static_peers: vec![],
            };
            assert_eq!(d(c, &only).unwrap(), want);
        }
        let not_only = [("ROS_LOCALHOST_ONLY", "0"), ("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")];
        assert_eq!(d(&default, &not_only).unwrap().interfaces, None);
        assert_eq!(
            d(&configured, &[("ROS_AUTOMATIC_DISCOVERY_RANGE", "SUBNET")])
                .unwrap()
                .interfaces,
            Some(vec![lab])
        );
        // Static peers: parsed, deduplicated, refused where loopback cannot reach them.
        let peers = d(&configured, &[("ROS_STATIC_PEERS", " 10.77.0.3;localhost; 10.77.0.3;")]).unwrap();
        assert_eq!(
            peers.static_peers,
            vec!["10.77.0.3".parse::<IpAddr>().unwrap(), "127.0.0.1".parse().unwrap()]
        );
        assert_eq!(peers.describe(), "10.77.0.2 (static peers 10.77.0.3, 127.0.0.1)");
        let e = d(&default, &[("ROS_STATIC_PEERS", "10.77.0.3")])
            .unwrap_err()
            .to_string();
        assert!(e.contains("10.77.0.3") && e.contains("dds_interfaces"), "{e}");
        assert!(d(&default, &[("ROS_STATIC_PEERS", "127.0.0.1")]).is_ok());
        for bad in ["no.such.host.invalid", "224.0.0.1", "::1"] {
            let e = d(&configured, &[("ROS_STATIC_PEERS", bad)]).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
    }
}

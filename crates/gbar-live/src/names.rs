//! The names of the live nodes' channels, one source of truth for every transport and file
//! format: iceoryx2 service names (under the configuration's `transport.iox2_prefix`) and ROS 2
//! topic names (DDS adds the `rt/` prefix). `msg/README.md` and `msg/include/gbar_shm.h` document
//! the same names for peers in other languages.

/// iceoryx2 service of the annihilation events (`AnnihilationEvent.msg`).
pub const EVENTS_SERVICE: &str = "gbar/events";
/// iceoryx2 service of the current estimate (`GravityEstimate.msg`).
pub const ESTIMATE_SERVICE: &str = "gbar/estimate";
/// iceoryx2 service of the likelihood over the grid (`Likelihood.msg`).
pub const LIKELIHOOD_SERVICE: &str = "gbar/likelihood";
/// iceoryx2 service of the run's announcement and end (`RunInfo.msg`); its readers are woken
/// through the event service of `gbar/events`.
pub const RUN_INFO_SERVICE: &str = "gbar/run_info";

/// iceoryx2 service by which an estimator with a journal tells the source how far its journal
/// holds the run (`gbar::JournalAck`, internal to gbar's nodes): the source stays within the
/// history of it, so that a restarted estimator gets back everything it had not journaled.
pub const JOURNALED_SERVICE: &str = "gbar/journaled";

/// ROS 2 topic of the annihilation events.
pub const EVENTS_TOPIC: &str = "/gbar/events";
/// ROS 2 topic of the current estimate (latched: transient-local).
pub const ESTIMATE_TOPIC: &str = "/gbar/estimate";
/// ROS 2 topic of the likelihood over the grid.
pub const LIKELIHOOD_TOPIC: &str = "/gbar/likelihood";
/// ROS 2 topic of the run's announcement and end.
pub const RUN_INFO_TOPIC: &str = "/gbar/run_info";

/// What a writer of a topic offers (every gbar writer is reliable): the part of the QoS a
/// reader must match, one source of truth for the ROS 2 writers and for the QoS a recording
/// stores (rosbag2's `offered_qos_profiles`), so that a replay restores it.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct WriterQos {
    /// Transient local (late readers get the last `depth` samples) or volatile.
    pub transient_local: bool,
    /// Keep-last depth.
    pub depth: usize,
}

/// `/gbar/events`: transient local, keep-last 4096 (also the reliable send window: a full
/// window blocks the publisher, never drops).
pub const EVENTS_WRITER_QOS: WriterQos = WriterQos {
    transient_local: true,
    depth: 4096,
};

/// `/gbar/estimate`, `/gbar/likelihood`, `/gbar/run_info`: latched (transient local, keep-last 1).
pub const STATE_WRITER_QOS: WriterQos = WriterQos {
    transient_local: true,
    depth: 1,
};

/// The writer QoS of one of gbar's topics.
pub fn writer_qos(topic: &str) -> Option<WriterQos> {
    match topic {
        EVENTS_TOPIC => Some(EVENTS_WRITER_QOS),
        ESTIMATE_TOPIC | LIKELIHOOD_TOPIC | RUN_INFO_TOPIC => Some(STATE_WRITER_QOS),
        _ => None,
    }
}

/// The ROS 2 topic names a node uses for gbar's four topics: the names above unless remapped
/// (`--ros-args -r /gbar/events:=/lab_a/events`, as ROS 2 remaps). The QoS of a topic is that of
/// its canonical name (a remapped `/gbar/events` is still the events).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct TopicNames {
    pub events: String,
    pub estimate: String,
    pub likelihood: String,
    pub run_info: String,
}

impl Default for TopicNames {
    fn default() -> Self {
        TopicNames {
            events: EVENTS_TOPIC.to_string(),
            estimate: ESTIMATE_TOPIC.to_string(),
            likelihood: LIKELIHOOD_TOPIC.to_string(),
            run_info: RUN_INFO_TOPIC.to_string(),
        }
    }
}

impl TopicNames {
    /// The names after the first rule `(from, to)` (fully qualified names) that matches each
    /// canonical name, as rcl applies remap rules.
    pub fn remapped(rules: &[(String, String)]) -> TopicNames {
        let map = |canonical: &str| {
            rules
                .iter()
                .find(|(from, _)| from == canonical)
                .map_or(canonical.to_string(), |(_, to)| to.clone())
        };
        TopicNames {
            events: map(EVENTS_TOPIC),
            estimate: map(ESTIMATE_TOPIC),
            likelihood: map(LIKELIHOOD_TOPIC),
            run_info: map(RUN_INFO_TOPIC),
        }
    }

    /// (canonical name, name used), for the four topics.
    pub fn pairs(&self) -> [(&'static str, &str); 4] {
        [
            (EVENTS_TOPIC, &self.events),
            (ESTIMATE_TOPIC, &self.estimate),
            (LIKELIHOOD_TOPIC, &self.likelihood),
            (RUN_INFO_TOPIC, &self.run_info),
        ]
    }
}

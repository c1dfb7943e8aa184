//! The shared-memory transport (iceoryx2): services `gbar/events`, `gbar/estimate` and
//! `gbar/likelihood`, each with an event service of the same name that is notified after
//! publishing, so readers block on a listener instead of polling.
//!
//! The payloads below are the public layouts documented in `msg/README.md` with their C and
//! Python ctypes equivalents (`msg/include/gbar_shm.h`, `python/gbar_shm.py`); tests check the
//! offsets against both. The service limits are the constants of this module.
//!
//! The event path never drops: the service is created without safe overflow and the publisher
//! retries until delivered, so a slow estimator slows the source down instead of losing events.

use std::sync::Arc;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use iceoryx2::identifiers::UniqueNodeId;
use iceoryx2::port::update_connections::UpdateConnections;
use iceoryx2::prelude::*;

use gbar_live::msg::{self, Time};
use gbar_live::{EstimateInput, EstimateSink, EventInput, EventSink, Incoming, TransportError};

const NAME: &str = "iceoryx2";

/// Service names (one source of truth: `gbar_live::names`).
pub use gbar_live::names::{ESTIMATE_SERVICE, EVENTS_SERVICE, JOURNALED_SERVICE, LIKELIHOOD_SERVICE, RUN_INFO_SERVICE};

/// `gbar/events`: the last this many events are kept for subscribers that join late.
///
/// What a killed estimator had not journaled must be in the history when the restarted
/// estimator subscribes. Flow control ([`EVENTS_CREDIT`]) keeps the source within this many ids
/// of the estimator's journal, so those events are always among the last ones sent. The
/// source must also not block on a dead estimator's full queue: iceoryx2 enters the sample it
/// is blocked on into the history before it delivers it, which pushes the oldest event not
/// journaled out (one event lost per such kill, measured). The credit keeps a journaling
/// estimator's queue from filling; before an estimator's first report of a run, the source
/// holds the run once it sees the reader dead (`EventSink::dead_readers`). The dead
/// estimator's subscriber is kept until the restarted one replaces it (see
/// `dead_event_readers_to_keep`).
pub const EVENTS_HISTORY: usize = 4096;
/// `gbar/events`: each subscriber's queue; a full queue blocks the publisher (backpressure).
pub const EVENTS_SUBSCRIBER_BUFFER: usize = EVENTS_HISTORY;
/// The source sends event `k` of a run only when an estimator with a journal has journaled
/// every event below `k - EVENTS_CREDIT + 1` (or has said nothing yet of the run): what it has
/// not journaled is then always within the history (see [`EVENTS_HISTORY`]), however many
/// restarted estimators are killed in a row. Without this, 5 of 20000 events were lost in
/// `crash::estimator_killed_20_times…` (the credit was read only once exceeded, so never).
pub const EVENTS_CREDIT: u64 = EVENTS_HISTORY as u64;
/// At the end of a run, a source waits for a live estimator's journal only while it advances
/// at least this often.
pub const STALLED_ESTIMATOR: Duration = Duration::from_secs(5);
/// A reader takes at most this many events from its queue at a time, so that it journals and
/// reports what it took soon (the source's credit advances in steps of this size) and the ends
/// of runs wait behind the events still queued.
pub const EVENTS_TAKE_MAX: usize = 256;
pub const EVENTS_MAX_SUBSCRIBERS: usize = 8;
pub const EVENTS_MAX_PUBLISHERS: usize = 4;
/// `gbar/estimate`, `gbar/likelihood`: the latest value only (history 1, queue 4, safe overflow).
pub const STATE_HISTORY: usize = 1;
pub const STATE_SUBSCRIBER_BUFFER: usize = 4;
pub const STATE_MAX_SUBSCRIBERS: usize = 16;
/// One estimator per prefix: a second one's publisher is refused by iceoryx2 itself (no race),
/// so two estimators cannot alternate on `gbar/estimate` unseen.
pub const STATE_MAX_PUBLISHERS: usize = 1;
/// `gbar/run_info`: the latest announcement or end (history 1); a reader's queue holds a few
/// (a start and an end arriving together), with safe overflow.
pub const RUN_INFO_HISTORY: usize = 1;
pub const RUN_INFO_SUBSCRIBER_BUFFER: usize = 4;
/// How long a source's publisher stays after its last event, so that every subscriber (which
/// connects to a publisher when it next receives) holds the run before the publisher goes.
pub const PUBLISHER_LINGER: Duration = Duration::from_millis(500);
/// How long an estimator retries for the publisher slot of a state service that a dead node may
/// still hold (see `Iox2::sole_publisher`).
pub const DEAD_PUBLISHER_GRACE: Duration = Duration::from_secs(3);
/// Nodes that may open one service.
pub const MAX_NODES: usize = 32;
/// The event services (the wake-ups of `gbar/events` and `gbar/estimate`): notifiers and
/// listeners, twice the publishers and subscribers of the busier service.
pub const EVENT_SERVICE_MAX_NOTIFIERS: usize = 2 * if EVENTS_MAX_PUBLISHERS > STATE_MAX_PUBLISHERS {
    EVENTS_MAX_PUBLISHERS
} else {
    STATE_MAX_PUBLISHERS
};
pub const EVENT_SERVICE_MAX_LISTENERS: usize = 2 * if EVENTS_MAX_SUBSCRIBERS > STATE_MAX_SUBSCRIBERS {
    EVENTS_MAX_SUBSCRIBERS
} else {
    STATE_MAX_SUBSCRIBERS
};

/// The iceoryx2 type names of the payloads and user headers (the `type_name` attributes below;
/// `msg/include/gbar_shm.h` gives them to C and C++ peers, `python/gbar_shm.py` to Python ones).
pub const ANNIHILATION_EVENT_TYPE_NAME: &str = "gbar::AnnihilationEvent";
pub const GRAVITY_ESTIMATE_TYPE_NAME: &str = "gbar::GravityEstimate";
pub const LIKELIHOOD_HEADER_TYPE_NAME: &str = "gbar::LikelihoodHeader";
pub const RUN_INFO_HEADER_TYPE_NAME: &str = "gbar::RunInfoHeader";

/// `gbar::AnnihilationEvent`, 56 bytes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("gbar::AnnihilationEvent")]
pub struct AnnihilationEvent {
    /// Nanoseconds since the Unix epoch.
    pub stamp_ns: i64,
    pub run_id: u32,
    /// A `SURFACE_*` code of `AnnihilationEvent.msg`.
    pub surface: u8,
    pub _reserved: [u8; 3],
    pub event_id: u64,
    pub x_m: f64,
    pub y_m: f64,
    pub z_m: f64,
    pub t_s: f64,
}

impl From<&msg::AnnihilationEvent> for AnnihilationEvent {
    fn from(m: &msg::AnnihilationEvent) -> Self {
        AnnihilationEvent {
            stamp_ns: m.stamp.as_ns(),
            run_id: m.run_id,
            surface: m.surface,
            _reserved: [0; 3],
            event_id: m.event_id,
            x_m: m.x_m,
            y_m: m.y_m,
            z_m: m.z_m,
            t_s: m.t_s,
        }
    }
}

impl From<&AnnihilationEvent> for msg::AnnihilationEvent {
    fn from(s: &AnnihilationEvent) -> Self {
        msg::AnnihilationEvent {
            stamp: Time::from_ns(s.stamp_ns),
            run_id: s.run_id,
            event_id: s.event_id,
            x_m: s.x_m,
            y_m: s.y_m,
            z_m: s.z_m,
            t_s: s.t_s,
            surface: s.surface,
        }
    }
}

/// `gbar::GravityEstimate`, 176 bytes (the fields of `GravityEstimate.msg`; booleans as one
/// byte, 0 or 1).
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("gbar::GravityEstimate")]
pub struct GravityEstimate {
    pub stamp_ns: i64,
    pub run_id: u32,
    pub run_ended: u8,
    pub truncated: u8,
    pub nuisance_count: u8,
    pub nuisance_at_prior_limit: u8,
    pub n_received: u64,
    pub n_used: u64,
    pub n_rejected: u64,
    pub n_duplicate: u64,
    pub n_conflicting: u64,
    pub n_missing: u64,
    pub n_run_events: u64,
    pub g_mean_m_s2: f64,
    pub g_std_m_s2: f64,
    pub g_mle_m_s2: f64,
    pub ci68_low_m_s2: f64,
    pub ci68_high_m_s2: f64,
    pub ci95_low_m_s2: f64,
    pub ci95_high_m_s2: f64,
    pub p_g_negative: f64,
    pub sign_prior_limit_m_s2: f64,
    pub target_rel_precision: f64,
    pub events_to_target: f64,
    pub nuisance_ci68_width_ratio: f64,
    pub nuisance_coarse: u8,
    pub _reserved: [u8; 7],
}

impl From<&msg::GravityEstimate> for GravityEstimate {
    fn from(m: &msg::GravityEstimate) -> Self {
        GravityEstimate {
            stamp_ns: m.stamp.as_ns(),
            run_id: m.run_id,
            run_ended: m.run_ended as u8,
            truncated: m.truncated as u8,
            nuisance_count: m.nuisance_count,
            nuisance_at_prior_limit: m.nuisance_at_prior_limit as u8,
            n_received: m.n_received,
            n_used: m.n_used,
            n_rejected: m.n_rejected,
            n_duplicate: m.n_duplicate,
            n_conflicting: m.n_conflicting,
            n_missing: m.n_missing,
            n_run_events: m.n_run_events,
            g_mean_m_s2: m.g_mean_m_s2,
            g_std_m_s2: m.g_std_m_s2,
            g_mle_m_s2: m.g_mle_m_s2,
            ci68_low_m_s2: m.ci68_low_m_s2,
            ci68_high_m_s2: m.ci68_high_m_s2,
            ci95_low_m_s2: m.ci95_low_m_s2,
            ci95_high_m_s2: m.ci95_high_m_s2,
            p_g_negative: m.p_g_negative,
            sign_prior_limit_m_s2: m.sign_prior_limit_m_s2,
            target_rel_precision: m.target_rel_precision,
            events_to_target: m.events_to_target,
            nuisance_ci68_width_ratio: m.nuisance_ci68_width_ratio,
            nuisance_coarse: m.nuisance_coarse as u8,
            _reserved: [0; 7],
        }
    }
}

impl From<&GravityEstimate> for msg::GravityEstimate {
    fn from(s: &GravityEstimate) -> Self {
        msg::GravityEstimate {
            stamp: Time::from_ns(s.stamp_ns),
            run_id: s.run_id,
            n_received: s.n_received,
            n_used: s.n_used,
            n_rejected: s.n_rejected,
            n_duplicate: s.n_duplicate,
            n_conflicting: s.n_conflicting,
            n_missing: s.n_missing,
            run_ended: s.run_ended != 0,
            n_run_events: s.n_run_events,
            truncated: s.truncated != 0,
            g_mean_m_s2: s.g_mean_m_s2,
            g_std_m_s2: s.g_std_m_s2,
            g_mle_m_s2: s.g_mle_m_s2,
            ci68_low_m_s2: s.ci68_low_m_s2,
            ci68_high_m_s2: s.ci68_high_m_s2,
            ci95_low_m_s2: s.ci95_low_m_s2,
            ci95_high_m_s2: s.ci95_high_m_s2,
            p_g_negative: s.p_g_negative,
            sign_prior_limit_m_s2: s.sign_prior_limit_m_s2,
            target_rel_precision: s.target_rel_precision,
            events_to_target: s.events_to_target,
            nuisance_count: s.nuisance_count,
            nuisance_at_prior_limit: s.nuisance_at_prior_limit != 0,
            nuisance_ci68_width_ratio: s.nuisance_ci68_width_ratio,
            nuisance_coarse: s.nuisance_coarse != 0,
        }
    }
}

/// `gbar::RunInfoHeader`, the user header of the `[u8]` payload of `gbar/run_info` (24
/// bytes); the slice holds the configuration TOML (UTF-8). The fields of `RunInfo.msg`.
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("gbar::RunInfoHeader")]
pub struct RunInfoHeader {
    pub stamp_ns: i64,
    pub run_id: u32,
    /// 1 after the run's last event (the end of the run), 0 before its first.
    pub ended: u8,
    /// 1 when the source was stopped before the end of its input.
    pub interrupted: u8,
    pub _reserved: [u8; 2],
    /// When ended: the run's events are the ids 0 .. n_events-1.
    pub n_events: u64,
}

/// `gbar::JournalAck`, the payload of `gbar/journaled` (16 bytes): the estimator's journal
/// holds every event of `run_id` below `journaled_below`, and its end if `end_journaled` is 1.
/// Internal to gbar's nodes.
#[derive(Debug, Clone, Copy, PartialEq, ZeroCopySend)]
#[repr(C)]
#[type_name("gbar::JournalAck")]
pub struct JournalAck {
    pub run_id: u32,
    pub end_journaled: u32,
    pub journaled_below: u64,
}

/// `gbar::LikelihoodHeader`, the user header of the `[f64]` payload of `gbar/likelihood`
/// (40 bytes); the slice holds the normalised ℓ(g_first + k g_step).
#[derive(Debug, Clone, Copy, PartialEq, Default, ZeroCopySend)]
#[repr(C)]
#[type_name("gbar::LikelihoodHeader")]
pub struct LikelihoodHeader {
    pub stamp_ns: i64,
    pub run_id: u32,
    pub _reserved: u32,
    pub n_used: u64,
    pub g_first_m_s2: f64,
    pub g_step_m_s2: f64,
}

fn err(what: impl Into<String>, e: impl std::error::Error + Send + Sync + 'static) -> TransportError {
    TransportError::library(NAME, what, e)
}

fn service_name(name: &str) -> Result<ServiceName, TransportError> {
    ServiceName::new(name).map_err(|e| err(format!("service name {name}"), e))
}

/// An iceoryx2 node with the prefix of the configuration (`[transport] iox2_prefix`); nodes of
/// different prefixes share nothing.
pub struct Iox2 {
    node: Node<ipc::Service>,
}

impl Iox2 {
    /// The iceoryx2 prefix of this node (`[transport] iox2_prefix`).
    fn prefix(&self) -> String {
        String::from_utf8_lossy(self.node.config().global.prefix.as_bytes()).into_owned()
    }

    /// Create the node `name`. Resources left by dead nodes of the same prefix (a `kill -9`)
    /// are cleaned up first.
    pub fn new(prefix: &str, name: &str) -> Result<Iox2, TransportError> {
        let mut config = iceoryx2::config::Config::default();
        config.global.prefix =
            FileName::new(prefix.as_bytes()).map_err(|e| err(format!("iceoryx2 prefix `{prefix}`"), e))?;
        // gbar removes dead nodes itself, by the rule of `remove_dead_nodes`: iceoryx2's own
        // clean-up (of every dead node, at a node's creation and end and when a service is
        // opened) would also remove a dead estimator's queue while the source waits on it for
        // the restarted estimator.
        config.global.service.cleanup_dead_nodes_on_open = false;
        config.global.node.cleanup_dead_nodes_on_creation = false;
        config.global.node.cleanup_dead_nodes_on_destruction = false;
        let node = NodeBuilder::new()
            .name(&NodeName::new(name).map_err(|e| err(format!("node name {name}"), e))?)
            .config(&config)
            .signal_handling_mode(SignalHandlingMode::Disabled)
            .create::<ipc::Service>()
            .map_err(|e| match foreign_shm_file(prefix) {
                Some(why) => TransportError::new(NAME, "creating the node", why),
                None => err("creating the node", e),
            })?;
        restrict_shm_files(prefix);
        remove_dead_nodes(node.config(), &dead_event_readers_to_keep(&node)?)?;
        Ok(Iox2 { node })
    }

    fn events_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, AnnihilationEvent, ()>,
        TransportError,
    > {
        self.open_service(EVENTS_SERVICE, EVENTS_SERVICE, |name| {
            self.node
                .service_builder(name)
                .publish_subscribe::<AnnihilationEvent>()
                .history_size(EVENTS_HISTORY)
                .subscriber_max_buffer_size(EVENTS_SUBSCRIBER_BUFFER)
                .max_subscribers(EVENTS_MAX_SUBSCRIBERS)
                .max_publishers(EVENTS_MAX_PUBLISHERS)
                .max_nodes(MAX_NODES)
                .enable_safe_overflow(false)
                .open_or_create()
        })
    }

    fn event_service(
        &self,
        name: &str,
    ) -> Result<iceoryx2::service::port_factory::event::PortFactory<ipc::Service>, TransportError> {
        self.open_service(name, &format!("the event service {name}"), |name| {
            self.node
                .service_builder(name)
                .event()
                .max_notifiers(EVENT_SERVICE_MAX_NOTIFIERS)
                .max_listeners(EVENT_SERVICE_MAX_LISTENERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
    }

    fn estimate_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, GravityEstimate, ()>,
        TransportError,
    > {
        self.open_service(ESTIMATE_SERVICE, ESTIMATE_SERVICE, |name| {
            self.node
                .service_builder(name)
                .publish_subscribe::<GravityEstimate>()
                .history_size(STATE_HISTORY)
                .subscriber_max_buffer_size(STATE_SUBSCRIBER_BUFFER)
                .max_subscribers(STATE_MAX_SUBSCRIBERS)
                .max_publishers(STATE_MAX_PUBLISHERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
    }

    #[allow(clippy::type_complexity)]
    fn likelihood_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [f64], LikelihoodHeader>,
        TransportError,
    > {
        self.open_service(LIKELIHOOD_SERVICE, LIKELIHOOD_SERVICE, |name| {
            self.node
                .service_builder(name)
                .publish_subscribe::<[f64]>()
                .user_header::<LikelihoodHeader>()
                .history_size(STATE_HISTORY)
                .subscriber_max_buffer_size(STATE_SUBSCRIBER_BUFFER)
                .max_subscribers(STATE_MAX_SUBSCRIBERS)
                .max_publishers(STATE_MAX_PUBLISHERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
    }

    #[allow(clippy::type_complexity)]
    fn run_info_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, [u8], RunInfoHeader>,
        TransportError,
    > {
        self.open_service(RUN_INFO_SERVICE, RUN_INFO_SERVICE, |name| {
            self.node
                .service_builder(name)
                .publish_subscribe::<[u8]>()
                .user_header::<RunInfoHeader>()
                .history_size(RUN_INFO_HISTORY)
                .subscriber_max_buffer_size(RUN_INFO_SUBSCRIBER_BUFFER)
                .max_subscribers(EVENTS_MAX_SUBSCRIBERS)
                .max_publishers(EVENTS_MAX_PUBLISHERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
    }

    fn journaled_service(
        &self,
    ) -> Result<
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, JournalAck, ()>,
        TransportError,
    > {
        self.open_service(JOURNALED_SERVICE, JOURNALED_SERVICE, |name| {
            self.node
                .service_builder(name)
                .publish_subscribe::<JournalAck>()
                .history_size(STATE_HISTORY)
                .subscriber_max_buffer_size(STATE_SUBSCRIBER_BUFFER)
                .max_subscribers(EVENTS_MAX_SUBSCRIBERS)
                .max_publishers(STATE_MAX_PUBLISHERS)
                .max_nodes(MAX_NODES)
                .open_or_create()
        })
    }

    /// Open or create the service `name` with `open` (`what` names it in errors); when its creator died half-way (iceoryx2
    /// reports `HangsInCreation` after its creation timeout), remove the unfinished description
    /// and try once more.
    fn open_service<T, E: std::error::Error + Send + Sync + 'static>(
        &self,
        name: &str,
        what: &str,
        open: impl Fn(&ServiceName) -> Result<T, E>,
    ) -> Result<T, TransportError> {
        let service = service_name(name)?;
        match open(&service) {
            Err(e)
                if format!("{e:?}").contains("HangsInCreation")
                    && remove_unfinished_services(self.node.config()) > 0 =>
            {
                open(&service)
            }
            r => r,
        }
        .map_err(|e| {
            let library = format!("{e:?}");
            if library.contains("Incompatible") || library.contains("DoesNotSupportRequested") {
                TransportError::Refused {
                    transport: NAME,
                    what: format!("opening {what}"),
                    message: format!(
                        "{library}: {name} exists under the prefix `{prefix}` with another type or other limits than gbar's: \
                         another process created it before gbar (gbar's nodes all create it alike). A peer must open gbar's \
                         services with the type names and limits of msg/include/gbar_shm.h (GBAR_ANNIHILATION_EVENT_TYPE_NAME, \
                         GBAR_EVENTS_MAX_PUBLISHERS, …) or python/gbar_shm.py, and should only open them: stop the processes \
                         that hold it, start gbar first, then the peer",
                        prefix = self.prefix(),
                    ),
                }
            } else {
                err(format!("opening {what}"), e)
            }
        })
    }

    /// The publisher of `gbar/events` (and its notifier).
    pub fn event_publisher(&self) -> Result<EventPublisher, TransportError> {
        let service = self.events_service()?;
        // A first source: the queues of dead readers hold nothing that it will send, and must
        // not count as its readers (`--wait-for-readers`).
        if live_publishers(service.dynamic_config(), &dead_nodes(self.node.config())?) == 0 {
            remove_dead_nodes(self.node.config(), &[])?;
        }
        // A full queue blocks the send (backpressure), but at most the source's hold timeout:
        // a reader that died with a full queue, or takes nothing for that long, must not stop
        // the run for every other reader (it blocked the source for ever). Its events beyond
        // are then dropped for it alone, counted, and reported at the end.
        let block_limit_ns = Arc::new(AtomicU64::new(u64::MAX));
        let undelivered = Arc::new(AtomicU64::new(0));
        let (limit, dropped) = (block_limit_ns.clone(), undelivered.clone());
        let publisher = service
            .publisher_builder()
            .backpressure_strategy(BackpressureStrategy::RetryUntilDelivered)
            .set_backpressure_handler(move |info: &iceoryx2::port::BackpressureInfo| {
                if info.elapsed_time.as_nanos() < u128::from(limit.load(Ordering::Relaxed)) {
                    iceoryx2::port::BackpressureAction::Retry
                } else {
                    dropped.fetch_add(1, Ordering::Relaxed);
                    iceoryx2::port::BackpressureAction::DiscardData
                }
            })
            .create()
            .map_err(|e| err(format!("creating a publisher on {EVENTS_SERVICE}"), e))?;
        let notifier = self
            .event_service(EVENTS_SERVICE)?
            .notifier_builder()
            .create()
            .map_err(|e| err(format!("creating a notifier on {EVENTS_SERVICE}"), e))?;
        let run_info = self
            .run_info_service()?
            .publisher_builder()
            .initial_max_slice_len(4096)
            .allocation_strategy(AllocationStrategy::PowerOfTwo)
            .create()
            .map_err(|e| err(format!("creating a publisher on {RUN_INFO_SERVICE}"), e))?;
        let journaled = self
            .journaled_service()?
            .subscriber_builder()
            .create()
            .map_err(|e| err(format!("creating a subscriber on {JOURNALED_SERVICE}"), e))?;
        Ok(EventPublisher {
            block_limit_ns,
            undelivered,
            service,
            publisher,
            notifier,
            run_info,
            journaled,
            acked: None,
            sent: None,
            config: self.node.config().clone(),
        })
    }

    /// A reader of `gbar/events` (receives the history, then every event) and `gbar/run_info`.
    ///
    /// Its subscriber port is created only once a publisher exists (see [`EventSubscriber`]).
    pub fn event_subscriber(&self) -> Result<EventSubscriber, TransportError> {
        let service = self.events_service()?;
        let listener = self
            .event_service(EVENTS_SERVICE)?
            .listener_builder()
            .create()
            .map_err(|e| err(format!("creating a listener on {EVENTS_SERVICE}"), e))?;
        let run_info = self
            .run_info_service()?
            .subscriber_builder()
            .create()
            .map_err(|e| err(format!("creating a subscriber on {RUN_INFO_SERVICE}"), e))?;
        let mut reader = EventSubscriber {
            service,
            subscriber: None,
            publishers: 0,
            listener,
            run_info,
            ends: Vec::new(),
            journaled: None,
            journaled_service: self.journaled_service()?,
            config: self.node.config().clone(),
        };
        reader.connect()?;
        Ok(reader)
    }

    /// The publishers of `gbar/estimate` and `gbar/likelihood`, for a grid of `grid_points`.
    /// Refused when another estimator publishes on this prefix (one per prefix).
    pub fn estimate_publisher(&self, grid_points: usize) -> Result<EstimatePublisher, TransportError> {
        let estimate_service = self.estimate_service()?;
        let estimate = self.sole_publisher(ESTIMATE_SERVICE, || estimate_service.publisher_builder().create())?;
        let likelihood_service = self.likelihood_service()?;
        let likelihood = self.sole_publisher(LIKELIHOOD_SERVICE, || {
            likelihood_service
                .publisher_builder()
                .initial_max_slice_len(grid_points)
                .allocation_strategy(AllocationStrategy::PowerOfTwo)
                .create()
        })?;
        let estimate_notifier = self
            .event_service(ESTIMATE_SERVICE)?
            .notifier_builder()
            .create()
            .map_err(|e| err(format!("creating a notifier on {ESTIMATE_SERVICE}"), e))?;
        let likelihood_notifier = self
            .event_service(LIKELIHOOD_SERVICE)?
            .notifier_builder()
            .create()
            .map_err(|e| err(format!("creating a notifier on {LIKELIHOOD_SERVICE}"), e))?;
        Ok(EstimatePublisher {
            subscribers: estimate_service.dynamic_config().number_of_subscribers(),
            estimate_service,
            estimate,
            likelihood,
            estimate_notifier,
            likelihood_notifier,
        })
    }

    /// Create the one publisher a state service allows (one estimator per prefix). When the
    /// slot is taken, it may be a killed estimator's whose node iceoryx2 has not yet seen
    /// dead (seen under load: a restarted estimator refused, and the events of the run sent
    /// to nobody): dead nodes are cleaned up and the creation retried for
    /// [`DEAD_PUBLISHER_GRACE`]; only then is a live second estimator refused.
    fn sole_publisher<P>(
        &self,
        service: &str,
        create: impl Fn() -> Result<P, iceoryx2::port::publisher::PublisherCreateError>,
    ) -> Result<P, TransportError> {
        use iceoryx2::port::publisher::PublisherCreateError::ExceedsMaxSupportedPublishers;
        let deadline = Instant::now() + DEAD_PUBLISHER_GRACE;
        loop {
            match create() {
                Ok(p) => return Ok(p),
                Err(ExceedsMaxSupportedPublishers) if Instant::now() < deadline => {
                    remove_dead_nodes(self.node.config(), &dead_event_readers_to_keep(&self.node)?)?;
                    std::thread::sleep(Duration::from_millis(50));
                }
                Err(ExceedsMaxSupportedPublishers) => {
                    return Err(TransportError::new(
                        NAME,
                        format!("creating a publisher on {service}"),
                        format!(
                            "another estimator already publishes on {service} under the prefix `{}`: \
                             stop it, or give this one another --iox2-prefix (one estimator per prefix)",
                            self.node.config().global.prefix
                        ),
                    ));
                }
                Err(e) => return Err(err(format!("creating a publisher on {service}"), e)),
            }
        }
    }

    /// Subscribers of `gbar/estimate` and `gbar/likelihood` (they get the latest state at once).
    pub fn estimate_subscriber(&self) -> Result<EstimateSubscriber, TransportError> {
        let estimate_service = self.estimate_service()?;
        let estimate = estimate_service
            .subscriber_builder()
            .create()
            .map_err(|e| err(format!("creating a subscriber on {ESTIMATE_SERVICE}"), e))?;
        let likelihood = self
            .likelihood_service()?
            .subscriber_builder()
            .create()
            .map_err(|e| err(format!("creating a subscriber on {LIKELIHOOD_SERVICE}"), e))?;
        let listener = self
            .event_service(ESTIMATE_SERVICE)?
            .listener_builder()
            .create()
            .map_err(|e| err(format!("creating a listener on {ESTIMATE_SERVICE}"), e))?;
        Ok(EstimateSubscriber {
            estimate,
            likelihood,
            listener,
            estimate_service,
            config: self.node.config().clone(),
        })
    }
}

/// Where POSIX shared memory lives (iceoryx2's segments, named `<prefix>…`).
const SHM_DIR: &str = "/dev/shm";

fn own_uid() -> u32 {
    // SAFETY: geteuid has no preconditions and cannot fail.
    unsafe { libc::geteuid() }
}

/// Take group and other access away from our files of `prefix` in /dev/shm. iceoryx2 creates
/// its node-id counter (`<prefix>…_node.<version>.global_mgmt`) readable and writable by
/// everyone, so that any user's nodes can share it; any other user could then write 4 bytes
/// into it and every gbar node of the prefix failed to start. gbar's nodes are one user's, so
/// the file is made the owner's alone. Files in creation (iceoryx2 marks them owner-write
/// only) have no group or other bits and are not touched.
fn restrict_shm_files(prefix: &str) {
    use std::os::unix::fs::{MetadataExt, PermissionsExt};
    for (path, meta) in shm_files(prefix) {
        let mode = meta.permissions().mode();
        if meta.uid() == own_uid() && mode & 0o077 != 0 {
            let _ = std::fs::set_permissions(path, std::fs::Permissions::from_mode(mode & 0o700));
        }
    }
}

/// The files of `prefix` in /dev/shm, with their metadata.
fn shm_files(prefix: &str) -> impl Iterator<Item = (std::path::PathBuf, std::fs::Metadata)> + '_ {
    std::fs::read_dir(SHM_DIR)
        .into_iter()
        .flatten()
        .flatten()
        .filter(move |e| e.file_name().to_string_lossy().starts_with(prefix))
        .filter_map(|e| Some((e.path(), e.metadata().ok()?)))
}

/// When a node cannot be created: a file of `prefix` in /dev/shm that another user owns (one
/// who created iceoryx2's node-id counter of this prefix first, by mistake or to stop gbar),
/// described so that the user knows what to do.
fn foreign_shm_file(prefix: &str) -> Option<String> {
    use std::os::unix::fs::MetadataExt;
    let (path, meta) = shm_files(prefix).find(|(_, meta)| meta.uid() != own_uid())?;
    Some(format!(
        "{} belongs to uid {} (not to you, uid {}): another user holds this iceoryx2 prefix; \
         remove the file (as its owner or root) or choose another prefix (--iox2-prefix, \
         [transport] iox2_prefix)",
        path.display(),
        meta.uid(),
        own_uid()
    ))
}

/// Remove the unfinished descriptions of services whose creator died while creating them
/// (iceoryx2 marks a description in creation by its permissions, owner read-write, until it is
/// complete; one older than the creation timeout belongs to a dead creator). Returns how many.
fn remove_unfinished_services(config: &iceoryx2::config::Config) -> usize {
    use std::os::unix::fs::PermissionsExt;
    let dir = std::path::PathBuf::from(config.global.service_dir().to_string());
    let prefix = config.global.prefix.to_string();
    let Ok(entries) = std::fs::read_dir(&dir) else {
        return 0;
    };
    let mut removed = 0;
    for entry in entries.flatten() {
        let name = entry.file_name().to_string_lossy().into_owned();
        let Ok(meta) = entry.metadata() else { continue };
        let unfinished = meta.permissions().mode() & 0o777 == 0o600;
        let old = meta
            .modified()
            .ok()
            .and_then(|m| m.elapsed().ok())
            .is_some_and(|age| age > config.global.creation_timeout);
        if name.starts_with(&prefix)
            && name.ends_with(".service")
            && unfinished
            && old
            && std::fs::remove_file(entry.path()).is_ok()
        {
            removed += 1;
        }
    }
    removed
}

/// Remove what nodes of this prefix that died without closing (a `kill -9`) left behind: their
/// ports then stop counting as publishers or subscribers. The dead nodes in `keep` stay.
///
/// Dead readers of `gbar/events` must be kept while a source publishes (see
/// [`dead_event_readers_to_keep`]); only a live reader that replaces them, once its own
/// subscriber is in place, or a first source removes them.
fn remove_dead_nodes(config: &iceoryx2::config::Config, keep: &[UniqueNodeId]) -> Result<(), TransportError> {
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state
            && !keep.contains(iceoryx2::node::NodeView::id(&view))
        {
            let _ = view.try_remove_stale_resources();
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))
}

/// The nodes of this prefix that died without closing.
fn dead_nodes(config: &iceoryx2::config::Config) -> Result<Vec<UniqueNodeId>, TransportError> {
    let mut dead = Vec::new();
    Node::<ipc::Service>::list(config, |state| {
        if let NodeState::Dead(view) = state {
            dead.push(*iceoryx2::node::NodeView::id(&view));
        }
        CallbackProgression::Continue
    })
    .map_err(|e| err("listing nodes", e))?;
    Ok(dead)
}

/// The nodes with a subscriber on `gbar/events`, while a source publishes there: the dead
/// ones among them must stay. A killed estimator's subscriber stays in the service until it
/// is removed, and the source blocks once its queue is full (backpressure), so that what it had
/// not taken is still in the history (the last [`EVENTS_HISTORY`] events) when the restarted
/// estimator subscribes. Removed by any node that started meanwhile (a monitor, a recorder, a
/// restarted estimator killed again before it subscribed), the source ran on to nobody and
/// the events beyond the history were lost (11121 of 20000 in
/// `crash::a_node_started_while_the_estimator_is_down…`).
fn dead_event_readers_to_keep(node: &Node<ipc::Service>) -> Result<Vec<UniqueNodeId>, TransportError> {
    let service = match node
        .service_builder(&service_name(EVENTS_SERVICE)?)
        .publish_subscribe::<AnnihilationEvent>()
        .open()
    {
        Ok(s) => s,
        // Absent (no reader to keep), or not openable with gbar's type: the port that needs
        // the service reports that.
        Err(_) => return Ok(Vec::new()),
    };
    let dead = dead_nodes(node.config())?;
    let mut readers = Vec::new();
    if live_publishers(service.dynamic_config(), &dead) > 0 {
        service.dynamic_config().list_subscribers(|d| {
            if dead.contains(&d.node_id) {
                readers.push(d.node_id);
            }
            CallbackProgression::Continue
        });
    }
    Ok(readers)
}

/// The publishers of a service whose nodes are not among the `dead`.
fn live_publishers(
    service: &iceoryx2::service::dynamic_config::publish_subscribe::DynamicConfig<
        <ipc::Service as iceoryx2::service::Service>::Bag,
    >,
    dead: &[UniqueNodeId],
) -> usize {
    let mut alive = 0;
    service.list_publishers(|d| {
        alive += usize::from(!dead.contains(&d.node_id));
        CallbackProgression::Continue
    });
    alive
}

/// Publishes `gbar/events` and `gbar/run_info`.
pub struct EventPublisher {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, AnnihilationEvent, ()>,
    publisher: iceoryx2::port::publisher::Publisher<ipc::Service, AnnihilationEvent, ()>,
    notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    run_info: iceoryx2::port::publisher::Publisher<ipc::Service, [u8], RunInfoHeader>,
    /// The estimators' reports of what their journal holds, and the latest of them.
    journaled: iceoryx2::port::subscriber::Subscriber<ipc::Service, JournalAck, ()>,
    acked: Option<JournalAck>,
    /// The run and the id after the last event sent.
    sent: Option<(u32, u64)>,
    /// How long a send may block on a full queue, ns (the source's hold timeout), and the
    /// deliveries given up meanwhile.
    block_limit_ns: Arc<AtomicU64>,
    undelivered: Arc<AtomicU64>,
    config: iceoryx2::config::Config,
}

impl EventPublisher {
    /// Take the estimators' latest report of their journal.
    fn read_acks(&mut self) {
        while let Ok(Some(s)) = self.journaled.receive() {
            self.acked = Some(*s);
        }
    }
}

impl EventSink for EventPublisher {
    fn run_info(&mut self, info: &msg::RunInfo) -> Result<(), TransportError> {
        let bytes = info.config_toml.as_bytes();
        let mut sample = self
            .run_info
            .loan_slice_uninit(bytes.len())
            .map_err(|e| err(format!("loaning on {RUN_INFO_SERVICE}"), e))?;
        *sample.user_header_mut() = RunInfoHeader {
            stamp_ns: info.stamp.as_ns(),
            run_id: info.run_id,
            ended: info.ended as u8,
            interrupted: info.interrupted as u8,
            _reserved: [0; 2],
            n_events: info.n_events,
        };
        sample
            .write_from_slice(bytes)
            .send()
            .map_err(|e| err(format!("publishing on {RUN_INFO_SERVICE}"), e))?;
        self.flush()
    }

    fn event(&mut self, event: &msg::AnnihilationEvent) -> Result<(), TransportError> {
        self.publisher
            .send_copy(AnnihilationEvent::from(event))
            .map_err(|e| err(format!("publishing on {EVENTS_SERVICE}"), e))?;
        self.sent = Some((event.run_id, event.event_id + 1));
        Ok(())
    }

    fn flush(&mut self) -> Result<(), TransportError> {
        // A reader that joined mid-run gets the run's announcement (the history of
        // `gbar/run_info`) only once this publisher updates its connections: without this, at
        // the end of the run (a restarted estimator said "following run" only then).
        let _ = self.run_info.update_connections();
        self.notifier
            .notify()
            .map_err(|e| err(format!("notifying {EVENTS_SERVICE}"), e))?;
        Ok(())
    }

    fn readers(&mut self) -> usize {
        // Keep the connections current, so a subscriber that joined gets the history now.
        let _ = self.publisher.update_connections();
        self.service.dynamic_config().number_of_subscribers()
    }

    fn may_send(&mut self, event: &msg::AnnihilationEvent) -> bool {
        let within = |a: &Option<JournalAck>| match a {
            Some(a) if a.run_id == event.run_id => event.event_id < a.journaled_below + EVENTS_CREDIT,
            _ => true,
        };
        // Read at every event: the first report of a run must be seen as soon as it is sent
        // (until then the source is not held back), and a receive is one atomic load when
        // nothing came.
        self.read_acks();
        if within(&self.acked) {
            return true;
        }
        // While the source waits, a restarted estimator must get the history, which iceoryx2
        // hands a new subscriber only when the publisher updates its connections (else it
        // waited for the credit that only its journal could give, held until the hold timed
        // out).
        let _ = self.publisher.update_connections();
        let _ = self.run_info.update_connections();
        false
    }

    fn set_hold_timeout(&mut self, hold: Duration) {
        self.block_limit_ns
            .store(u64::try_from(hold.as_nanos()).unwrap_or(u64::MAX), Ordering::Relaxed);
    }

    fn release_dead_readers(&mut self) {
        let _ = remove_dead_nodes(&self.config, &[]);
        // A dead estimator's last report must not hold the run a second time (flow control);
        // a restarted estimator reports afresh.
        self.acked = None;
    }

    fn dead_readers(&mut self) -> usize {
        // Kept until a live reader replaces them (see `dead_event_readers_to_keep`).
        let Ok(dead) = dead_nodes(&self.config) else {
            return 0;
        };
        let mut n = 0;
        self.service.dynamic_config().list_subscribers(|d| {
            n += usize::from(dead.contains(&d.node_id));
            CallbackProgression::Continue
        });
        n
    }

    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError> {
        // A subscriber keeps the samples of a publisher that is gone only if it has connected
        // to that publisher's data segment, which it does when it next receives; so stay
        // alive a little (notifying) for subscribers that have not looked yet.
        self.flush()?;
        std::thread::sleep(timeout.min(PUBLISHER_LINGER));
        let _ = self.publisher.update_connections();
        let _ = self.run_info.update_connections();
        self.flush()?;
        // An estimator with a journal that has not journaled the whole run and its end yet
        // (slow, or killed and restarting) gets the rest only from this publisher's history:
        // stay until it has, at most `timeout` of a live estimator's time plus, while a reader
        // is dead, the hold timeout (the restarted estimator's start counts as a dead
        // reader's); a live estimator that stops advancing for `STALLED_ESTIMATOR` (an id the
        // source skipped, an end it does not keep) has all it will get.
        let hold = Duration::from_nanos(self.block_limit_ns.load(Ordering::Relaxed));
        let undelivered = |p: &Self| match p.undelivered.load(Ordering::Relaxed) {
            0 => Ok(()),
            n => Err(TransportError::new(
                NAME,
                "finishing the run",
                format!(
                    "{n} deliveries to readers whose queue stayed full for {:.1} s were given up",
                    hold.as_secs_f64()
                ),
            )),
        };
        let progress = |a: &JournalAck| (a.journaled_below, a.end_journaled);
        let mut live_waited = Duration::ZERO;
        let mut dead_waited = Duration::ZERO;
        let mut advanced = (Instant::now(), self.acked.as_ref().map(progress));
        let mut last = Instant::now();
        loop {
            self.read_acks();
            let (Some((run, sent)), Some(acked)) = (self.sent, self.acked) else {
                return undelivered(self);
            };
            if acked.run_id != run || (acked.journaled_below >= sent && acked.end_journaled != 0) {
                return undelivered(self);
            }
            let step = last.elapsed();
            last = Instant::now();
            if self.dead_readers() > 0 {
                dead_waited += step;
                advanced.0 = Instant::now();
                if dead_waited >= hold {
                    self.release_dead_readers();
                }
            } else {
                live_waited += step;
                if advanced.1 != Some(progress(&acked)) {
                    advanced = (Instant::now(), Some(progress(&acked)));
                } else if advanced.0.elapsed() > STALLED_ESTIMATOR {
                    return undelivered(self);
                }
            }
            if live_waited >= timeout {
                return Err(TransportError::new(
                    NAME,
                    "finishing the run",
                    format!(
                        "the estimator had journaled {} of the {sent} events of run {run}{} after {:.0} s",
                        acked.journaled_below,
                        if acked.end_journaled != 0 { "" } else { ", not its end," },
                        timeout.as_secs_f64()
                    ),
                ));
            }
            std::thread::sleep(Duration::from_millis(10));
            let _ = self.publisher.update_connections();
            let _ = self.run_info.update_connections();
            self.flush()?;
        }
    }
}

/// Wait for a notification, at most `timeout`. A signal (Ctrl-C, SIGTERM) interrupts the wait
/// like a timeout: the caller's loop then sees its stop flag.
fn wait(
    listener: &iceoryx2::port::listener::Listener<ipc::Service>,
    timeout: Duration,
) -> Result<(), iceoryx2::port::listener::ListenerWaitError> {
    // A timeout that the socket timeout would round down to zero means "block forever" to
    // the operating system: below a millisecond, only clear pending notifications.
    let r = if timeout < Duration::from_millis(1) {
        listener.try_wait(|_| {})
    } else {
        listener.timed_wait(|_| {}, timeout)
    };
    match r {
        Ok(_) | Err(iceoryx2::port::listener::ListenerWaitError::InterruptSignal) => Ok(()),
        Err(e) => Err(e),
    }
}

/// Receives `gbar/events` and `gbar/run_info`.
///
/// The subscriber port is created only once a publisher of `gbar/events` exists. iceoryx2
/// connects a new subscriber to the publishers that exist at its creation before it becomes
/// visible to them; but a subscriber created before a publisher is connected to it only at
/// its own next receive, and until then the publisher, once the subscriber's queue (4096) is
/// full, drops what it sends to it instead of blocking. A source that found its reader
/// waiting and sent a run faster than the reader's next look lost the rest of it, silently
/// (one run in four, 8000 events). Created after the publisher, the subscriber is connected
/// before the source can count it, so the source's backpressure holds from the first event.
/// A publisher that appears later (a restarted source) is connected at once when seen, within
/// the 20 ms of a wait; what a reader still misses then shows as missing at the end of run.
pub struct EventSubscriber {
    service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, AnnihilationEvent, ()>,
    subscriber: Option<iceoryx2::port::subscriber::Subscriber<ipc::Service, AnnihilationEvent, ()>>,
    /// Publishers of `gbar/events` at the last look.
    publishers: usize,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    run_info: iceoryx2::port::subscriber::Subscriber<ipc::Service, [u8], RunInfoHeader>,
    /// Ends of runs received but not yet handed out: events taken after them come first.
    ends: Vec<Incoming>,
    /// `gbar/journaled`, created when this reader first reports its journal (estimators only).
    journaled: Option<iceoryx2::port::publisher::Publisher<ipc::Service, JournalAck, ()>>,
    journaled_service: iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, JournalAck, ()>,
    config: iceoryx2::config::Config,
}

impl EventSubscriber {
    /// Create the subscriber once a publisher exists; connect to a publisher that appeared.
    fn connect(&mut self) -> Result<(), TransportError> {
        let now = self.service.dynamic_config().number_of_publishers();
        if now == 0 {
            self.publishers = 0;
            return Ok(());
        }
        match &self.subscriber {
            None => {
                let create = || {
                    self.service
                        .subscriber_builder()
                        .buffer_size(EVENTS_SUBSCRIBER_BUFFER)
                        .create()
                };
                let subscriber = match create() {
                    // Every slot held, by dead readers too: they must go before this one can
                    // take their place (what they had not taken is then in the history only if
                    // the source had blocked on them).
                    Err(iceoryx2::port::subscriber::SubscriberCreateError::ExceedsMaxSupportedSubscribers) => {
                        remove_dead_nodes(&self.config, &[])?;
                        create()
                    }
                    r => r,
                }
                .map_err(|e| err(format!("creating a subscriber on {EVENTS_SERVICE}"), e))?;
                self.subscriber = Some(subscriber);
                // This reader is in place: the dead ones it replaces may go now (see
                // `dead_event_readers_to_keep`), and the source's backpressure holds on it.
                remove_dead_nodes(&self.config, &[])?;
            }
            Some(s) if now > self.publishers => {
                s.update_connections()
                    .map_err(|e| err(format!("connecting to the publishers of {EVENTS_SERVICE}"), e))?;
            }
            Some(_) => {}
        }
        self.publishers = now;
        Ok(())
    }

    /// Take what has arrived. The run infos are taken first and the ends of runs handed out
    /// after the events: the source sends an end once its last event is in every reader's
    /// queue, so every event of the run comes before its end.
    fn drain(&mut self, out: &mut Vec<Incoming>) -> Result<usize, TransportError> {
        let mut ends = std::mem::take(&mut self.ends);
        let mut n = 0;
        while let Some(s) = self
            .run_info
            .receive()
            .map_err(|e| err(format!("receiving from {RUN_INFO_SERVICE}"), e))?
        {
            let h = *s.user_header();
            let item = match std::str::from_utf8(s.payload()) {
                Ok(text) => Incoming::RunInfo(msg::RunInfo {
                    stamp: Time::from_ns(h.stamp_ns),
                    run_id: h.run_id,
                    config_toml: text.to_string(),
                    ended: h.ended != 0,
                    n_events: h.n_events,
                    interrupted: h.interrupted != 0,
                }),
                Err(e) => Incoming::Malformed {
                    what: format!("{RUN_INFO_SERVICE}: the configuration is not UTF-8 ({e})"),
                },
            };
            n += 1;
            match &item {
                Incoming::RunInfo(i) if i.ended => ends.push(item),
                _ => out.push(item),
            }
        }
        self.connect()?;
        let mut taken = 0;
        while taken < EVENTS_TAKE_MAX
            && let Some(sample) = match &self.subscriber {
                Some(s) => s
                    .receive()
                    .map_err(|e| err(format!("receiving from {EVENTS_SERVICE}"), e))?,
                None => None,
            }
        {
            out.push(Incoming::Event(msg::AnnihilationEvent::from(&*sample)));
            n += 1;
            taken += 1;
        }
        if taken == EVENTS_TAKE_MAX {
            // More events may wait in the queue: the ends come after them.
            self.ends = ends;
        } else {
            out.append(&mut ends);
        }
        Ok(n)
    }
}

impl EventInput for EventSubscriber {
    fn journaled(&mut self, run_id: u32, below: u64, end: bool) -> Result<(), TransportError> {
        if self.journaled.is_none() {
            // One estimator per prefix: a killed one's port goes with its node, which this
            // reader, subscribed and journaling, replaces (see `connect`); until the slot is
            // free the report waits for the next one.
            remove_dead_nodes(&self.config, &[])?;
            self.journaled = self.journaled_service.publisher_builder().create().ok();
        }
        if let Some(p) = &self.journaled {
            p.send_copy(JournalAck {
                run_id,
                end_journaled: u32::from(end),
                journaled_below: below,
            })
            .map_err(|e| err(format!("publishing on {JOURNALED_SERVICE}"), e))?;
        }
        Ok(())
    }

    fn wait(&mut self, timeout: Duration, out: &mut Vec<Incoming>) -> Result<(), TransportError> {
        if self.drain(out)? > 0 {
            return Ok(());
        }
        let deadline = Instant::now() + timeout;
        loop {
            // The listener wakes on a notification; the short slices bound the wait for a
            // publisher that has not notified yet (it notifies after each burst).
            let left = deadline.saturating_duration_since(Instant::now());
            wait(&self.listener, left.min(Duration::from_millis(20)))
                .map_err(|e| err(format!("waiting on {EVENTS_SERVICE}"), e))?;
            if self.drain(out)? > 0 || Instant::now() >= deadline {
                return Ok(());
            }
        }
    }
}

/// Publishes `gbar/estimate` and `gbar/likelihood`.
pub struct EstimatePublisher {
    estimate_service:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, GravityEstimate, ()>,
    /// Subscribers of `gbar/estimate` at the last look (see [`EstimateSink::poll`]).
    subscribers: usize,
    estimate: iceoryx2::port::publisher::Publisher<ipc::Service, GravityEstimate, ()>,
    likelihood: iceoryx2::port::publisher::Publisher<ipc::Service, [f64], LikelihoodHeader>,
    estimate_notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
    likelihood_notifier: iceoryx2::port::notifier::Notifier<ipc::Service>,
}

impl EstimateSink for EstimatePublisher {
    fn publish(&mut self, e: &msg::GravityEstimate, l: &msg::Likelihood) -> Result<(), TransportError> {
        let mut sample = self
            .likelihood
            .loan_slice_uninit(l.likelihood.len())
            .map_err(|x| err(format!("loaning on {LIKELIHOOD_SERVICE}"), x))?;
        *sample.user_header_mut() = LikelihoodHeader {
            stamp_ns: l.stamp.as_ns(),
            run_id: l.run_id,
            _reserved: 0,
            n_used: l.n_used,
            g_first_m_s2: l.g_first_m_s2,
            g_step_m_s2: l.g_step_m_s2,
        };
        let sample = sample.write_from_slice(&l.likelihood);
        sample
            .send()
            .map_err(|x| err(format!("publishing on {LIKELIHOOD_SERVICE}"), x))?;
        self.likelihood_notifier
            .notify()
            .map_err(|x| err(format!("notifying {LIKELIHOOD_SERVICE}"), x))?;
        self.estimate
            .send_copy(GravityEstimate::from(e))
            .map_err(|x| err(format!("publishing on {ESTIMATE_SERVICE}"), x))?;
        self.estimate_notifier
            .notify()
            .map_err(|x| err(format!("notifying {ESTIMATE_SERVICE}"), x))?;
        Ok(())
    }

    fn poll(&mut self) -> Result<(), TransportError> {
        // A subscriber that joined since the last publication gets the latest estimate and
        // likelihood (the history) only when the publisher updates its connections: do it now,
        // and wake the readers, so a monitor started in a quiet run shows the state at once.
        // (Readers also look every 20 ms, so the notification only saves them that wait.)
        self.likelihood
            .update_connections()
            .map_err(|x| err(format!("connecting on {LIKELIHOOD_SERVICE}"), x))?;
        self.estimate
            .update_connections()
            .map_err(|x| err(format!("connecting on {ESTIMATE_SERVICE}"), x))?;
        let now = self.estimate_service.dynamic_config().number_of_subscribers();
        if now != self.subscribers {
            self.subscribers = now;
            self.likelihood_notifier
                .notify()
                .map_err(|x| err(format!("notifying {LIKELIHOOD_SERVICE}"), x))?;
            self.estimate_notifier
                .notify()
                .map_err(|x| err(format!("notifying {ESTIMATE_SERVICE}"), x))?;
        }
        Ok(())
    }
}

/// Receives `gbar/estimate` and `gbar/likelihood`.
pub struct EstimateSubscriber {
    estimate: iceoryx2::port::subscriber::Subscriber<ipc::Service, GravityEstimate, ()>,
    likelihood: iceoryx2::port::subscriber::Subscriber<ipc::Service, [f64], LikelihoodHeader>,
    listener: iceoryx2::port::listener::Listener<ipc::Service>,
    estimate_service:
        iceoryx2::service::port_factory::publish_subscribe::PortFactory<ipc::Service, GravityEstimate, ()>,
    config: iceoryx2::config::Config,
}

impl EstimateInput for EstimateSubscriber {
    fn publishers(&mut self) -> Option<usize> {
        // Publishers of live nodes only: a killed estimator's node may stay until a reader of
        // the events replaces it (see `dead_event_readers_to_keep`).
        let dead = dead_nodes(&self.config).ok()?;
        Some(live_publishers(self.estimate_service.dynamic_config(), &dead))
    }

    fn estimates(&mut self, timeout: Duration) -> Result<Vec<msg::GravityEstimate>, TransportError> {
        let deadline = Instant::now() + timeout;
        loop {
            let mut out = Vec::new();
            while let Some(s) = self
                .estimate
                .receive()
                .map_err(|e| err(format!("receiving from {ESTIMATE_SERVICE}"), e))?
            {
                out.push(msg::GravityEstimate::from(&*s));
            }
            let left = deadline.saturating_duration_since(Instant::now());
            if !out.is_empty() || left.is_zero() {
                return Ok(out);
            }
            wait(&self.listener, left.min(Duration::from_millis(20)))
                .map_err(|e| err(format!("waiting on {ESTIMATE_SERVICE}"), e))?;
        }
    }

    fn likelihoods(&mut self) -> Result<Vec<msg::Likelihood>, TransportError> {
        let mut out = Vec::new();
        while let Some(s) = self
            .likelihood
            .receive()
            .map_err(|e| err(format!("receiving from {LIKELIHOOD_SERVICE}"), e))?
        {
            let h = *s.user_header();
            out.push(msg::Likelihood {
                stamp: Time::from_ns(h.stamp_ns),
                run_id: h.run_id,
                n_used: h.n_used,
                g_first_m_s2: h.g_first_m_s2,
                g_step_m_s2: h.g_step_m_s2,
                likelihood: s.payload().to_vec(),
            });
        }
        Ok(out)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_published_type_names_are_those_iceoryx2_uses() {
        // SAFETY: type_name only reads the derive's constant.
        let used = unsafe {
            [
                AnnihilationEvent::type_name(),
                GravityEstimate::type_name(),
                LikelihoodHeader::type_name(),
                RunInfoHeader::type_name(),
            ]
        };
        assert_eq!(
            used,
            [
                ANNIHILATION_EVENT_TYPE_NAME,
                GRAVITY_ESTIMATE_TYPE_NAME,
                LIKELIHOOD_HEADER_TYPE_NAME,
                RUN_INFO_HEADER_TYPE_NAME
            ]
        );
    }
}

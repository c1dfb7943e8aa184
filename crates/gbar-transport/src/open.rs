//! The one way a process opens its ports: [`Nodes`] creates at most one node per transport (on
//! first use, named as the process, e.g. `gbar_estimator`) and returns each port boxed together
//! with a share of its node, so that a node lives exactly as long as the last of its ports and
//! is dropped after it (iceoryx2 and RustDDS both need the node to outlive its ports).

use std::rc::Rc;
use std::time::Duration;

use gbar_core::config::Config;
use gbar_live::msg::{AnnihilationEvent, GravityEstimate, Likelihood, RunInfo};
use gbar_live::names::TopicNames;
use gbar_live::{EstimateInput, EstimateSink, EventInput, EventSink, Incoming, Transport, TransportError};

use crate::iox2::Iox2;
use crate::ros2::Ros2;

/// The nodes of one process, one per transport, created when a port first needs them.
pub struct Nodes<'c> {
    config: &'c Config,
    name: String,
    /// The ROS 2 namespace (`/` by default).
    namespace: String,
    /// The ROS 2 topic names (remapped or not).
    topics: TopicNames,
    iox: Option<Rc<Iox2>>,
    ros: Option<Rc<std::cell::RefCell<Ros2>>>,
}

/// A port with (a share of) the node it lives on. Fields drop in order: the port first, then
/// the node with its last port.
struct Owned<P, N> {
    inner: P,
    _node: Rc<N>,
}

impl<'c> Nodes<'c> {
    /// The nodes of process `name` (a ROS 2 node name such as `gbar_estimator`) with the
    /// transport settings of `config`.
    pub fn new(config: &'c Config, name: &str) -> Nodes<'c> {
        Nodes {
            config,
            name: name.to_string(),
            namespace: "/".to_string(),
            topics: TopicNames::default(),
            iox: None,
            ros: None,
        }
    }

    /// The same nodes in the ROS 2 namespace `namespace` (e.g. `/lab`; before any is created).
    pub fn in_namespace(mut self, namespace: &str) -> Nodes<'c> {
        self.namespace = namespace.to_string();
        self
    }

    /// The same nodes with ROS 2 topic names `topics` (remapped; before any is created).
    pub fn with_topics(mut self, topics: TopicNames) -> Nodes<'c> {
        self.topics = topics;
        self
    }

    /// Create now the nodes of `transports` (iceoryx2 first, then ROS 2), before any port.
    pub fn create(&mut self, transports: &[Transport]) -> Result<(), TransportError> {
        if transports.contains(&Transport::Iox2) {
            self.iox()?;
        }
        if transports.contains(&Transport::Ros2) {
            self.ros()?;
        }
        Ok(())
    }

    fn iox(&mut self) -> Result<Rc<Iox2>, TransportError> {
        if self.iox.is_none() {
            self.iox = Some(Rc::new(Iox2::new(self.config.transport().iox2_prefix(), &self.name)?));
        }
        Ok(self.iox.clone().expect("created above"))
    }

    fn ros(&mut self) -> Result<Rc<std::cell::RefCell<Ros2>>, TransportError> {
        if self.ros.is_none() {
            self.ros = Some(Rc::new(std::cell::RefCell::new(Ros2::new(
                self.config,
                &self.namespace,
                &self.name,
                self.topics.clone(),
            )?)));
        }
        Ok(self.ros.clone().expect("created above"))
    }

    /// The `/rosout` writer of this process's ROS 2 node, once it exists.
    pub fn ros_logger(&self) -> Option<crate::ros2::RosLogger> {
        self.ros.as_ref().map(|n| n.borrow().logger())
    }

    /// A port made on this process's iceoryx2 node, owning a share of it.
    fn on_iox<P>(
        &mut self,
        make: impl FnOnce(&Iox2) -> Result<P, TransportError>,
    ) -> Result<Owned<P, Iox2>, TransportError> {
        let node = self.iox()?;
        let inner = make(&node)?;
        Ok(Owned { inner, _node: node })
    }

    /// A port made on this process's ROS 2 node, owning a share of it.
    fn on_ros<P>(
        &mut self,
        make: impl FnOnce(&mut Ros2) -> Result<P, TransportError>,
    ) -> Result<Owned<P, std::cell::RefCell<Ros2>>, TransportError> {
        let node = self.ros()?;
        let inner = make(&mut node.borrow_mut())?;
        Ok(Owned { inner, _node: node })
    }

    /// Where a source publishes its events on `transport`.
    pub fn event_sink(&mut self, transport: Transport) -> Result<Box<dyn EventSink>, TransportError> {
        Ok(match transport {
            Transport::Iox2 => Box::new(self.on_iox(|n| n.event_publisher())?),
            Transport::Ros2 => Box::new(self.on_ros(|n| n.event_publisher())?),
        })
    }

    /// Where an estimator (or a recorder, an echo) reads the events on `transport`.
    pub fn event_input(&mut self, transport: Transport) -> Result<Box<dyn EventInput>, TransportError> {
        Ok(match transport {
            Transport::Iox2 => Box::new(self.on_iox(|n| n.event_subscriber())?),
            Transport::Ros2 => Box::new(self.on_ros(|n| n.event_subscriber())?),
        })
    }

    /// Where an estimator publishes its estimate and likelihood of `grid_points` values.
    pub fn estimate_sink(
        &mut self,
        transport: Transport,
        grid_points: usize,
    ) -> Result<Box<dyn EstimateSink>, TransportError> {
        Ok(match transport {
            Transport::Iox2 => Box::new(self.on_iox(|n| n.estimate_publisher(grid_points))?),
            Transport::Ros2 => Box::new(self.on_ros(|n| n.estimate_publisher())?),
        })
    }

    /// Where a reader of the estimator's output (monitor, echo, recorder) reads.
    pub fn estimate_input(&mut self, transport: Transport) -> Result<Box<dyn EstimateInput>, TransportError> {
        Ok(match transport {
            Transport::Iox2 => Box::new(self.on_iox(|n| n.estimate_subscriber())?),
            Transport::Ros2 => Box::new(self.on_ros(|n| n.estimate_subscriber())?),
        })
    }
}

impl<P: EventSink, N> EventSink for Owned<P, N> {
    fn run_info(&mut self, info: &RunInfo) -> Result<(), TransportError> {
        self.inner.run_info(info)
    }
    fn event(&mut self, event: &AnnihilationEvent) -> Result<(), TransportError> {
        self.inner.event(event)
    }
    fn flush(&mut self) -> Result<(), TransportError> {
        self.inner.flush()
    }
    fn readers(&mut self) -> usize {
        self.inner.readers()
    }
    fn dead_readers(&mut self) -> usize {
        self.inner.dead_readers()
    }
    fn release_dead_readers(&mut self) {
        self.inner.release_dead_readers()
    }
    fn set_hold_timeout(&mut self, hold: Duration) {
        self.inner.set_hold_timeout(hold)
    }
    fn may_send(&mut self, event: &AnnihilationEvent) -> bool {
        self.inner.may_send(event)
    }
    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.inner.finish(timeout)
    }
}

impl<P: EventInput, N> EventInput for Owned<P, N> {
    fn wait(&mut self, timeout: Duration, out: &mut Vec<Incoming>) -> Result<(), TransportError> {
        self.inner.wait(timeout, out)
    }
    fn max_queued(&self) -> usize {
        self.inner.max_queued()
    }
    fn journaled(&mut self, run_id: u32, below: u64, end: bool) -> Result<(), TransportError> {
        self.inner.journaled(run_id, below, end)
    }
}

impl<P: EstimateSink, N> EstimateSink for Owned<P, N> {
    fn publish(&mut self, estimate: &GravityEstimate, likelihood: &Likelihood) -> Result<(), TransportError> {
        self.inner.publish(estimate, likelihood)
    }
    fn poll(&mut self) -> Result<(), TransportError> {
        self.inner.poll()
    }
    fn finish(&mut self, timeout: Duration) -> Result<(), TransportError> {
        self.inner.finish(timeout)
    }
}

impl<P: EstimateInput, N> EstimateInput for Owned<P, N> {
    fn estimates(&mut self, timeout: Duration) -> Result<Vec<GravityEstimate>, TransportError> {
        self.inner.estimates(timeout)
    }
    fn likelihoods(&mut self) -> Result<Vec<Likelihood>, TransportError> {
        self.inner.likelihoods()
    }
    fn publishers(&mut self) -> Option<usize> {
        self.inner.publishers()
    }
}

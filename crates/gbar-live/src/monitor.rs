//! What the shift crew's monitor shows, computed from the estimator's output alone (no
//! transport, no terminal; `gbar monitor` draws it): the latest estimate and likelihood, the
//! estimate's history against the number of events used, the event rate, the time since the
//! last event, and whether the estimator is live, silent or gone.
//!
//! Times of events come from the estimates' stamps (the estimator publishes right after it has
//! taken events), so a monitor that starts late, from the latched estimate, still shows how long
//! ago the last event arrived.

use std::collections::VecDeque;
use std::time::Duration;

use crate::msg::{GravityEstimate, Likelihood};

/// An estimator that has published nothing for this long is shown as silent.
pub const SILENT_AFTER: Duration = Duration::from_secs(5);
/// The event rate is averaged over this window.
pub const RATE_WINDOW: Duration = Duration::from_secs(10);
/// The history keeps a point when the events used grew by at least this fraction since the
/// last point kept (every event below 100), so a long run keeps about 460 points per decade.
pub const HISTORY_STEP: f64 = 0.005;

/// One point of the estimate's history.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct HistoryPoint {
    pub n_used: u64,
    pub g_mean_m_s2: f64,
    pub g_std_m_s2: f64,
}

/// The estimator as the monitor sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Status {
    /// No estimate yet, and no estimator known to be there.
    Waiting,
    /// Estimates arrive (the last less than [`SILENT_AFTER`] ago).
    Live,
    /// The estimator is there (or the transport cannot tell) but has published nothing for this
    /// long: no event arrives.
    Silent { for_s: f64 },
    /// The estimator that published is gone (no publisher of estimates any more).
    Gone,
}

/// The Cramér–Rao expectation for the configuration: the spread of ǧ after N events is at
/// least `sigma_sqrt_n_m_s2 / √N` around the configuration's `g_m_s2`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Expectation {
    pub g_m_s2: f64,
    pub sigma_sqrt_n_m_s2: f64,
}

/// Atoms simulated for the Fisher information of the expectation (≈ 2 % Monte Carlo error on
/// the bound; about a second on two cores).
pub const FISHER_ATOMS: u64 = 300_000;

impl Expectation {
    /// The expectation for a configuration: its g and the Cramér–Rao bound per event
    /// ([`gbar_core::fisher::FisherReport::crb_sigma_sqrt_events_m_s2`], seed 1).
    pub fn of(config: &gbar_core::config::Config) -> Expectation {
        let model = gbar_core::simulate::Model::from_config(config);
        let report = gbar_core::fisher::fisher(&model, config.estimator().mode(), FISHER_ATOMS, 1);
        Expectation {
            g_m_s2: model.g_m_s2,
            sigma_sqrt_n_m_s2: report.crb_sigma_sqrt_events_m_s2(),
        }
    }

    pub fn sigma_m_s2(&self, n_used: u64) -> f64 {
        self.sigma_sqrt_n_m_s2 / (n_used.max(1) as f64).sqrt()
    }
}

/// The monitor's state. Feed it what arrives with the wall-clock time of arrival (seconds since
/// the Unix epoch, the clock of the estimates' stamps).
#[derive(Debug, Clone, Default)]
pub struct MonitorState {
    latest: Option<GravityEstimate>,
    likelihood: Option<Likelihood>,
    history: Vec<HistoryPoint>,
    /// (stamp, n_received) of recent estimates, for the rate.
    samples: VecDeque<(f64, u64)>,
    /// Stamp of the estimate where n_received last grew.
    last_event_s: Option<f64>,
    /// Arrival time of the last estimate (set with `latest`).
    last_message_s: Option<f64>,
    /// Publishers of estimates, where the transport tells.
    publishers: Option<usize>,
    /// Whether a publisher was ever seen.
    seen_publisher: bool,
    pub expectation: Option<Expectation>,
    /// Estimates received since the start.
    pub n_messages: u64,
}

impl MonitorState {
    pub fn new() -> Self {
        Self::default()
    }

    /// An estimate arrived at `now_s`.
    pub fn on_estimate(&mut self, e: &GravityEstimate, now_s: f64) {
        let stamp = e.stamp.as_ns() as f64 * 1e-9;
        let restarted = match &self.latest {
            Some(l) => l.run_id != e.run_id || e.n_received < l.n_received,
            None => true,
        };
        if restarted {
            // A new run (or a restarted estimator without journal): start the history again.
            self.history.clear();
            self.samples.clear();
            self.likelihood = self.likelihood.take().filter(|l| l.run_id == e.run_id);
            self.last_event_s = Some(stamp);
        } else if self.latest.is_some_and(|l| e.n_received > l.n_received) {
            self.last_event_s = Some(stamp);
        }
        self.samples.push_back((stamp, e.n_received));
        while self.samples.len() > 2 && self.samples[1].0 <= now_s - RATE_WINDOW.as_secs_f64() {
            self.samples.pop_front();
        }
        if e.n_used > 0 && e.g_mean_m_s2.is_finite() {
            let p = HistoryPoint {
                n_used: e.n_used,
                g_mean_m_s2: e.g_mean_m_s2,
                g_std_m_s2: e.g_std_m_s2,
            };
            // The last point is always the latest estimate; it stays when far enough from the
            // one kept before it.
            let keep_last = match self.history.len() {
                0 => false,
                1 => true,
                k => {
                    let before = self.history[k - 2].n_used as f64;
                    let last = self.history[k - 1].n_used as f64;
                    last - before >= 1.0f64.max(HISTORY_STEP * before)
                }
            };
            match self.history.last_mut() {
                Some(last) if last.n_used == p.n_used || !keep_last => *last = p,
                _ => self.history.push(p),
            }
        }
        self.latest = Some(*e);
        self.last_message_s = Some(now_s);
        self.n_messages += 1;
    }

    /// A likelihood arrived.
    pub fn on_likelihood(&mut self, l: Likelihood) {
        self.likelihood = Some(l);
    }

    /// The transport's count of estimate publishers (None: it cannot tell).
    pub fn set_publishers(&mut self, n: Option<usize>) {
        if n.is_some_and(|n| n > 0) {
            self.seen_publisher = true;
        }
        self.publishers = n;
    }

    pub fn latest(&self) -> Option<&GravityEstimate> {
        self.latest.as_ref()
    }

    pub fn likelihood(&self) -> Option<&Likelihood> {
        self.likelihood.as_ref()
    }

    pub fn history(&self) -> &[HistoryPoint] {
        &self.history
    }

    pub fn publishers(&self) -> Option<usize> {
        self.publishers
    }

    pub fn status(&self, now_s: f64) -> Status {
        // Gone only once a publisher was seen: discovery can lag behind the latched sample.
        if self.seen_publisher && self.publishers == Some(0) {
            return Status::Gone;
        }
        // No estimate yet (whether or not a publisher is there).
        let Some(t) = self.last_message_s else {
            return Status::Waiting;
        };
        if now_s - t > SILENT_AFTER.as_secs_f64() {
            Status::Silent { for_s: now_s - t }
        } else {
            Status::Live
        }
    }

    /// Events received per second over the last [`RATE_WINDOW`] (0 when none arrived in it).
    pub fn event_rate_hz(&self, now_s: f64) -> Option<f64> {
        let (&(t0, n0), &(_, n1)) = (self.samples.front()?, self.samples.back()?);
        let window_start = now_s - RATE_WINDOW.as_secs_f64();
        // The count at the window's start is that of the last sample before it; without one,
        // count from the first sample.
        let (t_base, n_base) = match self.samples.iter().rev().find(|(t, _)| *t <= window_start) {
            Some(&(_, n)) => (window_start, n),
            None => (t0, n0),
        };
        let span = now_s - t_base;
        (span > 0.0).then(|| n1.saturating_sub(n_base) as f64 / span)
    }

    /// Seconds since the estimate where the events received last grew.
    pub fn since_last_event_s(&self, now_s: f64) -> Option<f64> {
        if self.latest.is_none_or(|l| l.n_received == 0) {
            return None;
        }
        self.last_event_s.map(|t| (now_s - t).max(0.0))
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::msg::Time;

    fn estimate(run_id: u32, stamp_s: f64, n_received: u64, n_used: u64, g: f64) -> GravityEstimate {
        let mut e = GravityEstimate::empty(Time::from_ns((stamp_s * 1e9) as i64), run_id);
        e.n_received = n_received;
        e.n_used = n_used;
        e.g_mean_m_s2 = g;
        e.g_std_m_s2 = 1.0 / (n_used.max(1) as f64).sqrt();
        e
    }

    #[test]
    fn rate_time_since_last_event_and_history_follow_the_estimates() {
        let mut m = MonitorState::new();
        assert_eq!(m.status(100.0), Status::Waiting);
        // 10 events per second for 30 s, one estimate per second.
        for k in 0..=30u64 {
            let t = 100.0 + k as f64;
            m.on_estimate(&estimate(1, t, 10 * k, 10 * k, 9.8), t + 0.001);
        }
        m.set_publishers(Some(1));
        let rate = m.event_rate_hz(130.001).unwrap();
        assert!((rate - 10.0).abs() < 1e-3 * 10.0, "{rate}");
        assert_eq!(m.status(131.0), Status::Live);
        assert!((m.since_last_event_s(131.0).unwrap() - 1.0).abs() < 1e-6);
        // 20 s later, no estimate: silent, and the rate has fallen to 0.
        assert_eq!(m.status(150.0), Status::Silent { for_s: 150.0 - 130.001 });
        assert_eq!(m.event_rate_hz(150.0), Some(0.0));
        // The estimator leaves.
        m.set_publishers(Some(0));
        assert_eq!(m.status(150.0), Status::Gone);
        // Each estimate with events is in the history (n_used 10..300, more than 0.5 % apart).
        let ns: Vec<u64> = m.history().iter().map(|p| p.n_used).collect();
        assert_eq!(ns, (1..=30).map(|k| 10 * k).collect::<Vec<_>>());
        // A new run starts the history again.
        m.on_estimate(&estimate(2, 200.0, 1, 1, 9.0), 200.0);
        assert_eq!(m.history().len(), 1);
        assert_eq!(m.latest().unwrap().run_id, 2);
    }

    #[test]
    fn history_thins_a_long_run_but_always_ends_at_the_latest_estimate() {
        let mut m = MonitorState::new();
        for n in 1..=100_000u64 {
            m.on_estimate(&estimate(1, n as f64 * 1e-3, n, n, 9.81), n as f64 * 1e-3);
        }
        let h = m.history();
        assert_eq!(h.last().unwrap().n_used, 100_000);
        assert_eq!(h[0].n_used, 1);
        // Every event up to 200 (steps of 1 ≥ 0.5 %), then about ln(500)/0.005 points.
        assert!(h.len() < 200 + 1300, "{}", h.len());
        for w in h.windows(2) {
            assert!(w[1].n_used > w[0].n_used);
        }
    }
}

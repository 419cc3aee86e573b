//! Prometheus metrics (`GET /metrics`, text exposition format) with `prometheus-client`: a
//! registry owned by the application rather than a process-global recorder, so tests can run
//! several servers in one process.

use prometheus_client::encoding::EncodeLabelSet;
use prometheus_client::metrics::counter::Counter;
use prometheus_client::metrics::family::Family;
use prometheus_client::metrics::gauge::Gauge;
use prometheus_client::metrics::histogram::{Histogram, exponential_buckets};
use prometheus_client::registry::Registry;

/// Labels of an upload rejection.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct ReasonLabel {
    pub reason: String,
}

/// Labels of a request latency sample.
#[derive(Clone, Debug, Hash, PartialEq, Eq, EncodeLabelSet)]
pub struct RouteLabel {
    pub method: String,
    pub route: String,
    pub status: u16,
}

fn latency_histogram() -> Histogram {
    // 50 us .. ~1.6 s.
    Histogram::new(exponential_buckets(0.000_05, 2.0, 16))
}

/// Every metric the core exports.
pub struct Metrics {
    registry: Registry,
    pub reports: Counter,
    pub report_replays: Counter,
    pub scans: Counter,
    pub confirmations: Counter,
    pub joins: Counter,
    pub rounds: Counter,
    pub uploads: Counter,
    pub upload_rejections: Family<ReasonLabel, Counter>,
    pub agents_active: Gauge,
    pub agents_lost: Counter,
    pub journal_batch: Histogram,
    pub requests: Family<RouteLabel, Histogram, fn() -> Histogram>,
    pub viewers: Gauge,
    pub viewers_dropped: Counter,
    pub events_published: Counter,
    pub cot_sent: Counter,
    pub cot_dropped: Counter,
    pub cot_connects: Counter,
    pub journal_failures: Counter,
    pub store_recoveries: Counter,
    pub region_merges: Counter,
    pub team_models_published: Counter,
    pub team_models_rejected: Counter,
    pub region_prior_merges: Counter,
    pub team_priors_published: Counter,
    pub team_priors_rejected: Counter,
}

impl std::fmt::Debug for Metrics {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Metrics").finish_non_exhaustive()
    }
}

impl Default for Metrics {
    fn default() -> Self {
        Self::new()
    }
}

impl Metrics {
    pub fn new() -> Self {
        let mut registry = Registry::with_prefix("xface");
        let m = Self {
            reports: Counter::default(),
            report_replays: Counter::default(),
            scans: Counter::default(),
            confirmations: Counter::default(),
            joins: Counter::default(),
            rounds: Counter::default(),
            uploads: Counter::default(),
            upload_rejections: Family::default(),
            agents_active: Gauge::default(),
            agents_lost: Counter::default(),
            journal_batch: Histogram::new(exponential_buckets(1.0, 2.0, 10)),
            requests: Family::new_with_constructor(latency_histogram),
            viewers: Gauge::default(),
            viewers_dropped: Counter::default(),
            events_published: Counter::default(),
            cot_sent: Counter::default(),
            cot_dropped: Counter::default(),
            cot_connects: Counter::default(),
            journal_failures: Counter::default(),
            store_recoveries: Counter::default(),
            region_merges: Counter::default(),
            team_models_published: Counter::default(),
            team_models_rejected: Counter::default(),
            region_prior_merges: Counter::default(),
            team_priors_published: Counter::default(),
            team_priors_rejected: Counter::default(),
            registry: Registry::default(),
        };
        registry.register("reports", "Reports applied", m.reports.clone());
        registry.register(
            "journal_failures",
            "Journal writes that failed (writes refused with 503 until recovered)",
            m.journal_failures.clone(),
        );
        registry.register(
            "store_recoveries",
            "Times the state was rebuilt from the journal after a failed write",
            m.store_recoveries.clone(),
        );
        registry.register(
            "report_replays",
            "Report replays answered without applying",
            m.report_replays.clone(),
        );
        registry.register(
            "scans",
            "Scanned cells folded into the heatmap",
            m.scans.clone(),
        );
        registry.register(
            "confirmations",
            "Survivors confirmed",
            m.confirmations.clone(),
        );
        registry.register("joins", "Agent joins", m.joins.clone());
        registry.register(
            "region_merges",
            "Region merges of the teams' models installed as the global model",
            m.region_merges.clone(),
        );
        registry.register(
            "team_models_published",
            "Team models put into the team's object store bucket",
            m.team_models_published.clone(),
        );
        registry.register(
            "team_models_rejected",
            "Other teams' models refused (unreadable, malformed metadata or model)",
            m.team_models_rejected.clone(),
        );
        registry.register(
            "region_prior_merges",
            "Region merges of the teams' priors set as the belief's anchor",
            m.region_prior_merges.clone(),
        );
        registry.register(
            "team_priors_published",
            "Team priors put into the team's object store bucket",
            m.team_priors_published.clone(),
        );
        registry.register(
            "team_priors_rejected",
            "Other teams' priors refused (unreadable, malformed metadata or model)",
            m.team_priors_rejected.clone(),
        );
        registry.register("rounds", "Federation rounds closed", m.rounds.clone());
        registry.register("uploads", "Model uploads accepted", m.uploads.clone());
        registry.register(
            "upload_rejections",
            "Model uploads rejected, by reason",
            m.upload_rejections.clone(),
        );
        registry.register(
            "agents_active",
            "Agents heard from within the timeout",
            m.agents_active.clone(),
        );
        registry.register("agents_lost", "Agents marked lost", m.agents_lost.clone());
        registry.register(
            "journal_batch_records",
            "Records per journal group commit",
            m.journal_batch.clone(),
        );
        registry.register(
            "http_request_duration_seconds",
            "HTTP request latency",
            m.requests.clone(),
        );
        registry.register(
            "viewers",
            "Live-view clients connected to /v1/events",
            m.viewers.clone(),
        );
        registry.register(
            "viewers_dropped",
            "Live-view clients dropped for falling behind",
            m.viewers_dropped.clone(),
        );
        registry.register(
            "events_published",
            "Live-view events published",
            m.events_published.clone(),
        );
        registry.register(
            "cot_sent",
            "Cursor-on-Target events sent",
            m.cot_sent.clone(),
        );
        registry.register(
            "cot_dropped",
            "Cursor-on-Target events dropped (queue full or link down)",
            m.cot_dropped.clone(),
        );
        registry.register(
            "cot_connects",
            "Cursor-on-Target connections made",
            m.cot_connects.clone(),
        );
        Self { registry, ..m }
    }

    /// The text exposition.
    pub fn encode(&self) -> String {
        let mut out = String::new();
        if prometheus_client::encoding::text::encode(&mut out, &self.registry).is_err() {
            out.clear();
        }
        out
    }

    pub fn reject(&self, reason: &str) {
        self.upload_rejections
            .get_or_create(&ReasonLabel {
                reason: reason.to_owned(),
            })
            .inc();
    }
}

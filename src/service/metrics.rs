//! Prometheus series, all prefixed `collab_`.

use prometheus::{
    Encoder, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, IntGaugeVec, Opts, Registry,
};

pub struct Metrics {
    registry: Registry,
    pub ingested_episodes: IntCounter,
    pub ingested_bytes: IntCounter,
    pub rejections: IntCounterVec,
    pub requests: IntCounterVec,
    pub request_seconds: HistogramVec,
    pub buffer_expert_frames: IntGaugeVec,
    pub job_seconds: HistogramVec,
    pub compactions: IntCounterVec,
    pub gc_bytes_freed: IntCounter,
}

impl Metrics {
    pub fn new() -> Self {
        let registry = Registry::new();
        let ingested_episodes = IntCounter::new(
            "collab_ingested_episodes_total",
            "Episodes added to datasets by uploads",
        )
        .expect("valid metric");
        let ingested_bytes = IntCounter::new(
            "collab_ingested_bytes_total",
            "Bytes of recordings accepted by uploads",
        )
        .expect("valid metric");
        let rejections = IntCounterVec::new(
            Opts::new(
                "collab_rejections_total",
                "Uploaded recordings rejected, by kind",
            ),
            &["kind"],
        )
        .expect("valid metric");
        let requests = IntCounterVec::new(
            Opts::new(
                "collab_http_requests_total",
                "HTTP requests, by route and status",
            ),
            &["route", "status"],
        )
        .expect("valid metric");
        let request_seconds = HistogramVec::new(
            HistogramOpts::new(
                "collab_http_request_duration_seconds",
                "HTTP request latency",
            )
            .buckets(vec![
                0.0001, 0.00025, 0.0005, 0.001, 0.0025, 0.005, 0.01, 0.05, 0.1, 0.5, 1.0, 5.0, 30.0,
            ]),
            &["route"],
        )
        .expect("valid metric");
        let buffer_expert_frames = IntGaugeVec::new(
            Opts::new(
                "collab_buffer_expert_frames",
                "Expert frames committed since the model's last training trigger",
            ),
            &["model"],
        )
        .expect("valid metric");
        let job_seconds = HistogramVec::new(
            HistogramOpts::new(
                "collab_job_duration_seconds",
                "Scheduler jobs, by kind and outcome",
            )
            .buckets(vec![
                1.0, 10.0, 30.0, 60.0, 300.0, 900.0, 1800.0, 3600.0, 7200.0, 14400.0,
            ]),
            &["kind", "outcome"],
        )
        .expect("valid metric");
        let compactions = IntCounterVec::new(
            Opts::new(
                "collab_compactions_total",
                "Compaction commits the maintenance pass made, by dataset",
            ),
            &["dataset"],
        )
        .expect("valid metric");
        let gc_bytes_freed = IntCounter::new(
            "collab_gc_bytes_freed_total",
            "Bytes the maintenance pass's gc removed (replaced and stray files)",
        )
        .expect("valid metric");
        registry
            .register(Box::new(compactions.clone()))
            .expect("unique");
        registry
            .register(Box::new(buffer_expert_frames.clone()))
            .expect("unique");
        registry
            .register(Box::new(job_seconds.clone()))
            .expect("unique");
        for c in [&ingested_episodes, &ingested_bytes, &gc_bytes_freed] {
            registry.register(Box::new(c.clone())).expect("unique");
        }
        registry
            .register(Box::new(rejections.clone()))
            .expect("unique");
        registry
            .register(Box::new(requests.clone()))
            .expect("unique");
        registry
            .register(Box::new(request_seconds.clone()))
            .expect("unique");
        Metrics {
            registry,
            ingested_episodes,
            ingested_bytes,
            rejections,
            requests,
            request_seconds,
            buffer_expert_frames,
            job_seconds,
            compactions,
            gc_bytes_freed,
        }
    }

    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        let _ = prometheus::TextEncoder::new().encode(&self.registry.gather(), &mut buf);
        String::from_utf8(buf).unwrap_or_default()
    }
}

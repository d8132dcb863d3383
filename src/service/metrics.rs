//! Prometheus series, all prefixed `collab_`.

use prometheus::{Encoder, HistogramOpts, HistogramVec, IntCounter, IntCounterVec, Opts, Registry};

pub struct Metrics {
    registry: Registry,
    pub ingested_episodes: IntCounter,
    pub ingested_bytes: IntCounter,
    pub rejections: IntCounterVec,
    pub requests: IntCounterVec,
    pub request_seconds: HistogramVec,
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
        for c in [&ingested_episodes, &ingested_bytes] {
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
        }
    }

    /// The text exposition format.
    pub fn render(&self) -> String {
        let mut buf = Vec::new();
        let _ = prometheus::TextEncoder::new().encode(&self.registry.gather(), &mut buf);
        String::from_utf8(buf).unwrap_or_default()
    }
}

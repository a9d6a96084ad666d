//! What crt-node reports on `robot/health/<node>`: a `crt.v1.NodeHealth` built from counters
//! and latency histograms that the frame loop records into and the health task reads
//! (atomics and short locks, so a query never waits for an inference to finish).
//!
//! The report: inputs and outputs (its two keys); messages (the subscriber's counts, frames out,
//! frames with a failed image); components `model` and, with `--gate detect`, `detector` (id,
//! SHA-256, path as given); latency `inference` (the restorer alone) and `hop` (receipt to
//! send); settings `gate`, `threshold` (detect only), `provider`, `threads`, `images_failed`,
//! `images_passed_through`, `shm` (and with a pool `shm_written`, `shm_fallbacks`). Name, program, pid and start time are stamped by
//! [`crt_bus::health`].

use std::collections::BTreeMap;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crt_bus::health::{counters, Component, LatencySummary, NodeHealth};
use crt_bus::subscriber::SubscriberStats;
use crt_bus::ShmPool;
use hdrhistogram::Histogram;

use crate::restorer::Gate;

/// Latencies are recorded in microseconds, up to a minute, 3 significant digits.
const MAX_MICROS: u64 = 60_000_000;

/// What the node runs and how, fixed at start-up.
#[derive(Debug, Clone)]
pub struct Setup {
    pub input_key: String,
    pub output_key: String,
    pub model: Component,
    pub detector: Option<Component>,
    pub gate: Gate,
    /// The provider that actually runs the model (after any fallback to the CPU).
    pub provider: String,
    pub threads: usize,
}

pub struct Health {
    setup: Setup,
    input: Arc<SubscriberStats>,
    shm: Option<Arc<ShmPool>>,
    frames_out: AtomicU64,
    frames_failed: AtomicU64,
    images_failed: AtomicU64,
    images_passed: AtomicU64,
    inference_us: Mutex<Histogram<u64>>,
    hop_us: Mutex<Histogram<u64>>,
}

impl Health {
    pub fn new(setup: Setup, input: Arc<SubscriberStats>) -> Self {
        let histogram =
            || Mutex::new(Histogram::new_with_max(MAX_MICROS, 3).expect("valid bounds"));
        Self {
            setup,
            input,
            shm: None,
            frames_out: AtomicU64::new(0),
            frames_failed: AtomicU64::new(0),
            images_failed: AtomicU64::new(0),
            images_passed: AtomicU64::new(0),
            inference_us: histogram(),
            hop_us: histogram(),
        }
    }

    /// Reports the output's shared-memory pool (`shm`, `shm_written`, `shm_fallbacks`).
    pub fn with_shm(mut self, pool: Option<Arc<ShmPool>>) -> Self {
        self.shm = pool;
        self
    }

    /// Records one published frame: its inference time, its whole time in this node, how many
    /// of its images failed and how many the gate passed through.
    pub fn record(
        &self,
        inference_us: u64,
        hop_us: u64,
        failed_images: usize,
        passed_images: usize,
    ) {
        self.images_passed
            .fetch_add(passed_images as u64, Ordering::Relaxed);
        self.frames_out.fetch_add(1, Ordering::Relaxed);
        if failed_images > 0 {
            self.frames_failed.fetch_add(1, Ordering::Relaxed);
            self.images_failed
                .fetch_add(failed_images as u64, Ordering::Relaxed);
        }
        record_clamped(&self.inference_us, inference_us);
        record_clamped(&self.hop_us, hop_us);
    }

    /// The report as of now (the identity fields are left for the health queryable to stamp).
    pub fn report(&self) -> NodeHealth {
        let setup = &self.setup;
        let mut settings = BTreeMap::from([
            ("gate".to_owned(), setup.gate.name().to_owned()),
            ("provider".to_owned(), setup.provider.clone()),
            ("threads".to_owned(), setup.threads.to_string()),
            (
                "images_failed".to_owned(),
                self.images_failed.load(Ordering::Relaxed).to_string(),
            ),
            (
                "images_passed_through".to_owned(),
                self.images_passed.load(Ordering::Relaxed).to_string(),
            ),
        ]);
        if let Gate::Detect { threshold } = setup.gate {
            settings.insert("threshold".to_owned(), threshold.to_string());
        }
        settings.extend(crt_bus::shm::health_settings(self.shm.as_deref()));
        NodeHealth {
            inputs: vec![setup.input_key.clone()],
            outputs: vec![setup.output_key.clone()],
            messages: Some(counters(
                &self.input.snapshot(),
                self.frames_out.load(Ordering::Relaxed),
                self.frames_failed.load(Ordering::Relaxed),
            )),
            components: std::iter::once(setup.model.clone())
                .chain(setup.detector.clone())
                .collect(),
            latency: vec![
                summary("inference", &self.inference_us),
                summary("hop", &self.hop_us),
            ],
            settings,
            ..NodeHealth::default()
        }
    }
}

fn record_clamped(histogram: &Mutex<Histogram<u64>>, micros: u64) {
    let mut histogram = histogram.lock().unwrap_or_else(|p| p.into_inner());
    // Within the bounds by construction, so this cannot fail.
    let _ = histogram.record(micros.clamp(1, MAX_MICROS));
}

/// Percentiles of one span; a span with no samples yet has count 0 and zeros.
fn summary(name: &str, histogram: &Mutex<Histogram<u64>>) -> LatencySummary {
    let histogram = histogram.lock().unwrap_or_else(|p| p.into_inner());
    if histogram.is_empty() {
        return LatencySummary {
            name: name.to_owned(),
            ..LatencySummary::default()
        };
    }
    LatencySummary {
        name: name.to_owned(),
        count: histogram.len(),
        p50_us: histogram.value_at_quantile(0.50),
        p90_us: histogram.value_at_quantile(0.90),
        p99_us: histogram.value_at_quantile(0.99),
        max_us: histogram.max(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn setup(gate: Gate, detector: bool) -> Setup {
        let component = |role: &str| Component {
            role: role.into(),
            id: format!("{role}-id"),
            sha256: "ab".repeat(32),
            path: format!("/models/{role}.onnx"),
        };
        Setup {
            input_key: "in".into(),
            output_key: "out".into(),
            model: component("model"),
            detector: detector.then(|| component("detector")),
            gate,
            provider: "cpu".into(),
            threads: 2,
        }
    }

    #[test]
    fn a_report_holds_every_counter_and_setting() {
        let health = Health::new(
            setup(Gate::Detect { threshold: 0.25 }, true),
            Arc::default(),
        );
        health.record(100, 150, 0, 1);
        health.record(300, 350, 2, 0);
        let report = health.report();
        let messages = report.messages.unwrap();
        assert_eq!((messages.out, messages.failed), (2, 1));
        let roles: Vec<&str> = report.components.iter().map(|c| c.role.as_str()).collect();
        assert_eq!(roles, ["model", "detector"]);
        assert_eq!(report.components[0].path, "/models/model.onnx");
        let setting = |name: &str| report.settings.get(name).map(String::as_str);
        assert_eq!(setting("gate"), Some("detect"));
        assert_eq!(setting("threshold"), Some("0.25"));
        assert_eq!(setting("provider"), Some("cpu"));
        assert_eq!(setting("threads"), Some("2"));
        assert_eq!(setting("images_failed"), Some("2"));
        assert_eq!(setting("images_passed_through"), Some("1"));
        let inference = &report.latency[0];
        assert_eq!((inference.name.as_str(), inference.count), ("inference", 2));
        assert!(
            inference.p50_us >= 100 && inference.max_us >= 300,
            "{inference:?}"
        );
        assert_eq!(report.latency[1].name, "hop");
    }

    #[test]
    fn without_a_detector_there_is_neither_its_component_nor_a_threshold() {
        let report = Health::new(setup(Gate::Always, false), Arc::default()).report();
        assert_eq!(report.components.len(), 1);
        assert!(!report.settings.contains_key("threshold"));
        assert_eq!(
            report.latency[0],
            LatencySummary {
                name: "inference".into(),
                ..LatencySummary::default()
            }
        );
    }
}

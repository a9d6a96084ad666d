//! Counters and latency percentiles, served as JSON by a Zenoh queryable.

use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::{Arc, Mutex};

use crt_bus::subscriber::SubscriberStats;
use hdrhistogram::Histogram;

/// Latencies are recorded in microseconds, up to a minute, 3 significant digits.
const MAX_MICROS: u64 = 60_000_000;

pub struct Health {
    pub model_id: String,
    pub model_sha256: String,
    pub provider: String,
    pub gate: String,
    pub input_key: String,
    pub output_key: String,
    input: Arc<SubscriberStats>,
    frames_out: AtomicU64,
    frames_failed: AtomicU64,
    images_failed: AtomicU64,
    images_passed: AtomicU64,
    inference_us: Mutex<Histogram<u64>>,
    hop_us: Mutex<Histogram<u64>>,
}

impl Health {
    pub fn new(
        model_id: String,
        model_sha256: String,
        provider: String,
        gate: String,
        input_key: String,
        output_key: String,
        input: Arc<SubscriberStats>,
    ) -> Self {
        let histogram =
            || Mutex::new(Histogram::new_with_max(MAX_MICROS, 3).expect("valid bounds"));
        Self {
            model_id,
            model_sha256,
            provider,
            gate,
            input_key,
            output_key,
            input,
            frames_out: AtomicU64::new(0),
            frames_failed: AtomicU64::new(0),
            images_failed: AtomicU64::new(0),
            images_passed: AtomicU64::new(0),
            inference_us: histogram(),
            hop_us: histogram(),
        }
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

    pub fn report(&self) -> serde_json::Value {
        let input = self.input.snapshot();
        serde_json::json!({
            "model": { "id": self.model_id, "sha256": self.model_sha256 },
            "provider": self.provider,
            "gate": self.gate,
            "input_key": self.input_key,
            "output_key": self.output_key,
            "frames": {
                "in": input.arrived,
                "accepted": input.accepted,
                "rejected": input.rejected,
                "rejected_by_kind": input.rejected_by_kind,
                "dropped": input.dropped,
                "out": self.frames_out.load(Ordering::Relaxed),
                "failed": self.frames_failed.load(Ordering::Relaxed),
                "images_failed": self.images_failed.load(Ordering::Relaxed),
                "images_passed_through": self.images_passed.load(Ordering::Relaxed),
            },
            "inference_us": percentiles(&self.inference_us),
            "hop_us": percentiles(&self.hop_us),
        })
    }
}

fn record_clamped(histogram: &Mutex<Histogram<u64>>, micros: u64) {
    let mut histogram = histogram.lock().unwrap_or_else(|p| p.into_inner());
    // Within the bounds by construction, so this cannot fail.
    let _ = histogram.record(micros.clamp(1, MAX_MICROS));
}

fn percentiles(histogram: &Mutex<Histogram<u64>>) -> serde_json::Value {
    let histogram = histogram.lock().unwrap_or_else(|p| p.into_inner());
    if histogram.is_empty() {
        return serde_json::json!({ "count": 0 });
    }
    serde_json::json!({
        "count": histogram.len(),
        "p50": histogram.value_at_quantile(0.50),
        "p90": histogram.value_at_quantile(0.90),
        "p99": histogram.value_at_quantile(0.99),
        "max": histogram.max(),
    })
}

//! Command line of crt-node.

use std::path::PathBuf;

use clap::Parser;
use crt_bus::{keys, BusArgs};

use crate::model::Provider;
use crate::restorer::Gate;

#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum GateMode {
    Always,
    Detect,
    Blend,
}

/// `--gate detect`'s threshold when neither `--threshold` nor the detector's metadata gives one.
pub const DEFAULT_THRESHOLD: f32 = 0.5;

impl Args {
    /// The gate; `calibrated` is the detector's own threshold (its metadata), which `--threshold`
    /// overrides.
    pub fn gate(&self, calibrated: Option<f32>) -> Gate {
        match self.gate {
            GateMode::Always => Gate::Always,
            GateMode::Detect => Gate::Detect {
                threshold: self.threshold.or(calibrated).unwrap_or(DEFAULT_THRESHOLD),
            },
            GateMode::Blend => Gate::Blend,
        }
    }
}

#[derive(Debug, Parser)]
#[command(
    name = "crt-node",
    about = "Restore camera frames on the bus with an ONNX CRT model"
)]
pub struct Args {
    /// The ONNX model: input `image` float32 [N,3,H,W] in [0,1], output the same shape.
    #[arg(long, value_name = "FILE.onnx")]
    pub model: PathBuf,

    /// Key to restore frames from.
    #[arg(long, default_value = keys::CAM_CORRUPTED)]
    pub input: String,

    /// Key to publish restored frames on.
    #[arg(long, default_value = keys::CAM_RESTORED)]
    pub output: String,

    /// ONNX Runtime intra-op threads.
    #[arg(long, default_value_t = 1)]
    pub threads: usize,

    /// Execution provider; CUDA and TensorRT need the matching cargo feature and an ONNX Runtime
    /// build with that provider, and fall back to CPU (with a log line) when either is missing.
    #[arg(long, value_enum, default_value = "cpu")]
    pub provider: Provider,

    /// The libonnxruntime shared library (default: ORT_DYLIB_PATH, else the onnxruntime wheel
    /// in the nearest .venv).
    #[arg(long, value_name = "PATH")]
    pub ort_lib: Option<PathBuf>,

    /// When to restore: every image (the paper), only images the detector scores as corrupted,
    /// or everywhere but keeping the input where the model's own mask says it is clean.
    #[arg(long, value_enum, default_value = "always")]
    pub gate: GateMode,

    /// The corruption detector for `--gate detect` (output `score` [N] in [0,1]).
    #[arg(long, value_name = "FILE.onnx")]
    pub detector: Option<PathBuf>,

    /// `--gate detect`: images scoring at or above this are restored, the rest pass untouched.
    /// Default: the threshold the detector was calibrated to (metadata `crt.detector.threshold`),
    /// else 0.5.
    #[arg(long)]
    pub threshold: Option<f32>,

    /// Node name in hops and in the health key robot/health/<name>.
    #[arg(long, default_value = "crt-node")]
    pub name: String,

    #[command(flatten)]
    pub bus: BusArgs,
}

#[cfg(test)]
mod gate_tests {
    use super::*;

    fn args(extra: &[&str]) -> Args {
        let base = ["crt-node", "--model", "m.onnx", "--gate", "detect"];
        Args::try_parse_from(base.iter().chain(extra)).unwrap()
    }

    #[test]
    fn the_threshold_is_the_flag_then_the_detectors_calibration_then_one_half() {
        let threshold = |gate| match gate {
            Gate::Detect { threshold } => threshold,
            other => panic!("{other:?}"),
        };
        assert_eq!(
            threshold(args(&["--threshold", "0.7"]).gate(Some(0.95))),
            0.7
        );
        assert_eq!(threshold(args(&[]).gate(Some(0.95))), 0.95);
        assert_eq!(threshold(args(&[]).gate(None)), DEFAULT_THRESHOLD);
    }
}

//! The corruption detector of the `detect` gate: a small ONNX classifier scoring each image.
//!
//! The contract (what `crt-detector export` writes): one input `float32 [N, 3, H, W]` in [0, 1]
//! like the generator's (fixed or dynamic H, W); an output `score` `[N]` or `[N, 1]`: the
//! probability that the image is corrupted; optionally an output `kind_logits` `[N, K]` with the
//! class names in metadata `crt.detector.kinds` (comma-separated, K of them), naming the
//! corruption it saw; optionally metadata `crt.detector.threshold`, the threshold calibrated on
//! held-out scenes, which `--gate detect` uses unless `--threshold` is given.

use std::path::Path;

use anyhow::{bail, Context, Result};
use ort::session::Session;
use ort::value::TensorRef;

use crate::onnx::{self, float_tensor_dims, InputSize, LoadOptions};

/// One image's verdict.
#[derive(Debug, Clone, PartialEq)]
pub struct Detection {
    /// Probability the image is corrupted.
    pub score: f32,
    /// The most likely corruption kind, when the detector names kinds.
    pub kind: Option<String>,
}

pub struct Detector {
    session: Session,
    input_name: String,
    kinds: Vec<String>,
    has_kinds: bool,
    pub input_size: InputSize,
    pub id: String,
    pub sha256: String,
    /// The threshold it was calibrated to (metadata `crt.detector.threshold`), if any.
    pub calibrated_threshold: Option<f32>,
}

/// Metadata `crt.detector.threshold`: absent is fine, anything but a number in [0, 1] is refused.
pub fn calibrated_threshold(value: Option<&str>) -> Result<Option<f32>> {
    let Some(text) = value else {
        return Ok(None);
    };
    match text.trim().parse::<f32>() {
        Ok(threshold) if (0.0..=1.0).contains(&threshold) => Ok(Some(threshold)),
        _ => bail!("metadata crt.detector.threshold must be a number in [0, 1], not {text:?}"),
    }
}

impl Detector {
    pub fn load(
        environment: &ort::environment::Environment,
        path: &Path,
        options: &LoadOptions,
    ) -> Result<Self> {
        let loaded = onnx::load(environment, path, options, "detector")?;
        let checked = check_io(&loaded.session)
            .with_context(|| format!("{} does not fit the detector contract", path.display()))?;
        let (input_name, input_size, has_kinds) = checked;
        let kinds: Vec<String> = onnx::metadata(&loaded.session, "crt.detector.kinds")
            .map(|names| names.split(',').map(str::to_owned).collect())
            .unwrap_or_default();
        if has_kinds && kinds.is_empty() {
            bail!(
                "{}: output kind_logits needs metadata crt.detector.kinds",
                path.display()
            );
        }
        let threshold = onnx::metadata(&loaded.session, "crt.detector.threshold");
        let calibrated_threshold = calibrated_threshold(threshold.as_deref())
            .with_context(|| format!("{}", path.display()))?;
        tracing::info!(detector = %path.display(), id = %loaded.id, ?input_size, ?kinds, ?calibrated_threshold, "detector loaded");
        Ok(Self {
            session: loaded.session,
            input_name,
            kinds,
            has_kinds,
            input_size,
            id: loaded.id,
            sha256: loaded.sha256,
            calibrated_threshold,
        })
    }

    /// Scores a batch of `n` CHW images of `height` × `width`.
    pub fn run(
        &mut self,
        input: &[f32],
        (n, height, width): (usize, usize, usize),
    ) -> Result<Vec<Detection>> {
        let tensor = TensorRef::from_array_view(([n, 3, height, width], input))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])?;
        let (_, scores) = outputs["score"].try_extract_tensor::<f32>()?;
        if scores.len() != n {
            bail!("detector returned {} scores for {n} images", scores.len());
        }
        let kinds: Vec<Option<String>> = if self.has_kinds {
            let (_, logits) = outputs["kind_logits"].try_extract_tensor::<f32>()?;
            let k = self.kinds.len();
            if logits.len() != n * k {
                bail!(
                    "detector returned {} kind logits for {n} images of {k} kinds",
                    logits.len()
                );
            }
            logits
                .chunks(k)
                .map(|row| {
                    let best = row
                        .iter()
                        .enumerate()
                        .max_by(|a, b| a.1.total_cmp(b.1))
                        .map(|(i, _)| i);
                    best.map(|i| self.kinds[i].clone())
                })
                .collect()
        } else {
            vec![None; n]
        };
        Ok(scores
            .iter()
            .zip(kinds)
            .map(|(&score, kind)| Detection {
                // NaN would slip past any threshold comparison: treat it as "corrupted".
                score: if score.is_nan() {
                    1.0
                } else {
                    score.clamp(0.0, 1.0)
                },
                kind,
            })
            .collect())
    }
}

fn check_io(session: &Session) -> Result<(String, InputSize, bool)> {
    let (input_name, input_size) = onnx::image_input(session)?;
    let outputs = session.outputs();
    let score = outputs
        .iter()
        .find(|o| o.name() == "score")
        .context("no output called \"score\"")?;
    let dims = float_tensor_dims(score)?;
    if !(dims.len() == 1 || (dims.len() == 2 && dims[1] == 1)) {
        bail!("output \"score\" has dims {dims:?}; expected [N] or [N, 1]");
    }
    let kinds = outputs.iter().find(|o| o.name() == "kind_logits");
    if let Some(kinds) = kinds {
        let dims = float_tensor_dims(kinds)?;
        if dims.len() != 2 {
            bail!("output \"kind_logits\" has dims {dims:?}; expected [N, K]");
        }
    }
    Ok((input_name, input_size, kinds.is_some()))
}

#[cfg(test)]
mod threshold_tests {
    use super::calibrated_threshold;

    #[test]
    fn a_calibrated_threshold_is_read_when_it_is_a_probability() {
        assert_eq!(calibrated_threshold(None).unwrap(), None);
        assert_eq!(calibrated_threshold(Some("0.9375")).unwrap(), Some(0.9375));
        for bad in ["1.5", "-0.1", "high", "NaN", ""] {
            let err = calibrated_threshold(Some(bad)).unwrap_err().to_string();
            assert!(err.contains("crt.detector.threshold"), "{bad}: {err}");
        }
    }
}

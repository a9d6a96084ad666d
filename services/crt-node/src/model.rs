//! The restoration model: an ONNX file checked at start-up, run through ONNX Runtime.
//!
//! The contract (what `crt-export` writes): one input `float32 [N, 3, H, W]`, RGB in [0, 1]; one
//! output of the same shape. N must be dynamic (the cameras of a frame go in one batch). H and W
//! are either fixed (the model restores only that size; frames are resized in and out) or
//! dynamic (frames go in at their own size when it is a multiple of the model's patch size,
//! metadata key `crt.hw_multiple_of`). Metadata `crt.model_id` names the model, else the file
//! stem does. Anything else is refused before the node subscribes.

use std::path::Path;

use anyhow::{bail, Context, Result};
use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, TensorRef, ValueType};
use sha2::{Digest, Sha256};

/// Which execution provider runs the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Provider {
    Cpu,
    Cuda,
    Tensorrt,
}

/// Options for [`RestorationModel::load`].
#[derive(Debug, Clone)]
pub struct LoadOptions {
    pub threads: usize,
    pub provider: Provider,
}

/// What the model accepts, read from its graph and metadata.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum InputSize {
    /// Only this size (height, width).
    Fixed { height: usize, width: usize },
    /// Any size that is a multiple of `patch` on both sides.
    Dynamic { patch: usize },
}

impl InputSize {
    /// The size a `height` × `width` image is run at: its own where the model allows it, else the
    /// model's fixed size, else the nearest multiple of the patch (never below one patch).
    pub fn run_size(&self, height: usize, width: usize) -> (usize, usize) {
        match *self {
            Self::Fixed { height, width } => (height, width),
            Self::Dynamic { patch } => {
                let fit = |side: usize| (((side + patch / 2) / patch) * patch).max(patch);
                (fit(height), fit(width))
            }
        }
    }
}

/// A loaded, validated model.
pub struct RestorationModel {
    session: Session,
    input_name: String,
    output_name: String,
    pub input_size: InputSize,
    /// `crt.model_id` from the metadata, else the file stem.
    pub id: String,
    /// Hex SHA-256 of the model file.
    pub sha256: String,
    /// The provider that actually runs it (after any fallback).
    pub provider: Provider,
}

impl RestorationModel {
    pub fn load(
        environment: &ort::environment::Environment,
        path: &Path,
        options: &LoadOptions,
    ) -> Result<Self> {
        let bytes =
            std::fs::read(path).with_context(|| format!("cannot read model {}", path.display()))?;
        let sha256: String = Sha256::digest(&bytes)
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect();
        let (session, provider) = build_session(environment, &bytes, options)
            .with_context(|| format!("{} is not a loadable ONNX model", path.display()))?;

        let (input_name, input_size) = check_io(&session)
            .with_context(|| format!("{} does not fit the restoration contract", path.display()))?;
        let output_name = session.outputs()[0].name().to_owned();
        let (patch, model_id) = {
            let metadata = session.metadata().ok();
            let custom = |key: &str| metadata.as_ref().and_then(|m| m.custom(key));
            (custom("crt.hw_multiple_of"), custom("crt.model_id"))
        };
        let input_size = match input_size {
            Some((height, width)) => InputSize::Fixed { height, width },
            None => InputSize::Dynamic {
                patch: patch
                    .and_then(|p| p.parse().ok())
                    .filter(|&p| p > 0)
                    .unwrap_or(1),
            },
        };
        let id = model_id.unwrap_or_else(|| {
            path.file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default()
        });
        tracing::info!(model = %path.display(), %id, ?input_size, ?provider, "model loaded");
        Ok(Self {
            session,
            input_name,
            output_name,
            input_size,
            id,
            sha256,
            provider,
        })
    }

    /// Runs a batch of `n` CHW images of `height` × `width` and writes the output into `output`.
    pub fn run(
        &mut self,
        input: &[f32],
        n: usize,
        height: usize,
        width: usize,
        output: &mut Vec<f32>,
    ) -> Result<()> {
        let shape = [n, 3, height, width];
        let tensor = TensorRef::from_array_view((shape, input))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])?;
        let (out_shape, values) = outputs[self.output_name.as_str()].try_extract_tensor::<f32>()?;
        let expected: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        if **out_shape != expected[..] {
            bail!("model returned shape {out_shape:?}, expected {expected:?}");
        }
        output.clear();
        output.extend_from_slice(values);
        Ok(())
    }
}

fn build_session(
    environment: &ort::environment::Environment,
    bytes: &[u8],
    options: &LoadOptions,
) -> Result<(Session, Provider)> {
    let builder = || -> Result<ort::session::builder::SessionBuilder> {
        Session::builder(environment)?
            .with_optimization_level(GraphOptimizationLevel::Level3)
            .map_err(|err| anyhow::anyhow!("{err}"))?
            .with_intra_threads(options.threads)
            .map_err(|err| anyhow::anyhow!("{err}"))?
            // Spinning threads steal the cores the other nodes need on a small host.
            .with_intra_op_spinning(false)
            .map_err(|err| anyhow::anyhow!("{err}"))
    };
    if options.provider != Provider::Cpu {
        match accelerated_session(builder()?, bytes, options.provider) {
            Ok(session) => return Ok((session, options.provider)),
            Err(err) => tracing::warn!(
                provider = ?options.provider,
                "execution provider unavailable, falling back to CPU: {err:#}"
            ),
        }
    }
    let session = builder()?
        .commit_from_memory(bytes)
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    Ok((session, Provider::Cpu))
}

#[allow(unused_variables, unused_mut)]
fn accelerated_session(
    mut builder: ort::session::builder::SessionBuilder,
    bytes: &[u8],
    provider: Provider,
) -> Result<Session> {
    let providers: Vec<ort::ep::ExecutionProviderDispatch> = match provider {
        Provider::Cpu => Vec::new(),
        #[cfg(feature = "cuda")]
        Provider::Cuda => vec![ort::ep::CUDA::default().build().error_on_failure()],
        #[cfg(feature = "tensorrt")]
        Provider::Tensorrt => vec![ort::ep::TensorRT::default().build().error_on_failure()],
        #[allow(unreachable_patterns)]
        other => bail!("crt-node was built without the {other:?} provider (cargo feature)"),
    };
    builder = builder
        .with_execution_providers(providers)
        .map_err(|err| anyhow::anyhow!("{err}"))?;
    builder
        .commit_from_memory(bytes)
        .map_err(|err| anyhow::anyhow!("{err}"))
}

/// Checks the graph's inputs and outputs; returns the input name and, when fixed, (H, W).
fn check_io(session: &Session) -> Result<(String, Option<(usize, usize)>)> {
    let [input] = session.inputs() else {
        bail!(
            "expected exactly one input, found {}",
            session.inputs().len()
        );
    };
    let [output] = session.outputs() else {
        bail!(
            "expected exactly one output, found {}",
            session.outputs().len()
        );
    };
    let input_dims = image_tensor_dims(input.name(), input.dtype())?;
    let output_dims = image_tensor_dims(output.name(), output.dtype())?;
    if input_dims[0] > 0 {
        bail!(
            "input {:?} has a fixed batch of {}; the batch must be dynamic",
            input.name(),
            input_dims[0]
        );
    }
    let spatial = |dims: &[i64]| (dims[2], dims[3]);
    let (height, width) = spatial(&input_dims);
    let fixed = match (height > 0, width > 0) {
        (true, true) => Some((height as usize, width as usize)),
        (false, false) => None,
        _ => bail!(
            "input {:?} fixes one spatial side but not the other: {input_dims:?}",
            input.name()
        ),
    };
    let (out_h, out_w) = spatial(&output_dims);
    if fixed.is_some() && (out_h, out_w) != (height, width) && out_h > 0 {
        bail!(
            "output {:?} is {out_h}x{out_w}, input is {height}x{width}",
            output.name()
        );
    }
    Ok((input.name().to_owned(), fixed))
}

/// The dims of a `float32 [N, 3, H, W]` tensor (-1 where dynamic), or why it is not one.
fn image_tensor_dims(name: &str, dtype: &ValueType) -> Result<Vec<i64>> {
    let ValueType::Tensor { ty, shape, .. } = dtype else {
        bail!("{name:?} is not a tensor");
    };
    if *ty != TensorElementType::Float32 {
        bail!("{name:?} is {ty:?}; expected float32");
    }
    if shape.len() != 4 {
        bail!(
            "{name:?} has rank {} ({shape:?}); expected 4: [N, 3, H, W]",
            shape.len()
        );
    }
    if shape[1] != 3 {
        bail!(
            "{name:?} has {} channels ({shape:?}); expected 3 (RGB) in NCHW layout",
            shape[1]
        );
    }
    Ok(shape.to_vec())
}

#[cfg(test)]
mod tests {
    use super::InputSize;

    #[test]
    fn fixed_models_run_at_their_size() {
        let size = InputSize::Fixed {
            height: 64,
            width: 48,
        };
        assert_eq!(size.run_size(480, 480), (64, 48));
    }

    #[test]
    fn dynamic_models_keep_multiples_of_the_patch_and_round_the_rest() {
        let size = InputSize::Dynamic { patch: 8 };
        assert_eq!(size.run_size(480, 360), (480, 360));
        assert_eq!(size.run_size(100, 3), (104, 8));
        assert_eq!(InputSize::Dynamic { patch: 1 }.run_size(37, 5), (37, 5));
    }
}

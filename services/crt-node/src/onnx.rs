//! What every ONNX graph the node runs has in common: reading and hashing the file, building an
//! ONNX Runtime session on the chosen provider (falling back to the CPU), and checking an image
//! input `float32 [N, 3, H, W]` with a dynamic batch.

use std::path::Path;

use anyhow::{bail, Context, Result};
use ort::session::builder::{GraphOptimizationLevel, SessionBuilder};
use ort::session::Session;
use ort::value::{Outlet, TensorElementType, ValueType};
use sha2::{Digest, Sha256};

/// Which execution provider runs the model.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Provider {
    Cpu,
    Cuda,
    Tensorrt,
}

/// How sessions are built.
#[derive(Debug, Clone)]
pub struct LoadOptions {
    pub threads: usize,
    pub provider: Provider,
}

/// What an image input accepts.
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

/// A session with what the node needs to know about its file.
pub struct Loaded {
    pub session: Session,
    /// Hex SHA-256 of the file.
    pub sha256: String,
    /// The provider that actually runs it (after any fallback).
    pub provider: Provider,
    /// `crt.model_id` from the metadata, else the file stem.
    pub id: String,
}

/// Reads, hashes and loads `path`. `what` names the graph in errors ("model", "detector").
pub fn load(
    environment: &ort::environment::Environment,
    path: &Path,
    options: &LoadOptions,
    what: &str,
) -> Result<Loaded> {
    let bytes =
        std::fs::read(path).with_context(|| format!("cannot read {what} {}", path.display()))?;
    let sha256: String = Sha256::digest(&bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect();
    let (session, provider) = build_session(environment, &bytes, options)
        .with_context(|| format!("{} is not a loadable ONNX model", path.display()))?;
    // Said once at start, so a log shows how every measured number was run.
    tracing::info!(
        what,
        optimization = "all (level 3)",
        intra_op_threads = options.threads,
        intra_op_spinning = false,
        ?provider,
        "ONNX Runtime session"
    );
    let id = metadata(&session, "crt.model_id").unwrap_or_else(|| {
        path.file_stem()
            .map(|s| s.to_string_lossy().into_owned())
            .unwrap_or_default()
    });
    Ok(Loaded {
        session,
        sha256,
        provider,
        id,
    })
}

/// A custom metadata value of the graph.
pub fn metadata(session: &Session, key: &str) -> Option<String> {
    session.metadata().ok().and_then(|m| m.custom(key))
}

/// Checks that `session` has exactly one input, an image tensor with a dynamic batch; returns
/// its name and accepted size (the patch of a dynamic one from `crt.hw_multiple_of`).
pub fn image_input(session: &Session) -> Result<(String, InputSize)> {
    let [input] = session.inputs() else {
        bail!(
            "expected exactly one input, found {}",
            session.inputs().len()
        );
    };
    let dims = image_tensor_dims(input)?;
    if dims[0] > 0 {
        bail!(
            "input {:?} has a fixed batch of {}; the batch must be dynamic",
            input.name(),
            dims[0]
        );
    }
    let size = match (dims[2] > 0, dims[3] > 0) {
        (true, true) => InputSize::Fixed {
            height: dims[2] as usize,
            width: dims[3] as usize,
        },
        (false, false) => InputSize::Dynamic {
            patch: metadata(session, "crt.hw_multiple_of")
                .and_then(|p| p.parse().ok())
                .filter(|&p| p > 0)
                .unwrap_or(1),
        },
        _ => bail!(
            "input {:?} fixes one spatial side but not the other: {dims:?}",
            input.name()
        ),
    };
    Ok((input.name().to_owned(), size))
}

/// The dims of a `float32 [N, C, H, W]` tensor with C = 3 (-1 where dynamic), or why not.
pub fn image_tensor_dims(outlet: &Outlet) -> Result<Vec<i64>> {
    let dims = float_tensor_dims(outlet)?;
    let name = outlet.name();
    if dims.len() != 4 {
        bail!(
            "{name:?} has rank {} ({dims:?}); expected 4: [N, 3, H, W]",
            dims.len()
        );
    }
    if dims[1] != 3 {
        bail!(
            "{name:?} has {} channels ({dims:?}); expected 3 (RGB) in NCHW layout",
            dims[1]
        );
    }
    Ok(dims)
}

/// The dims of a float32 tensor (-1 where dynamic), or why it is not one.
pub fn float_tensor_dims(outlet: &Outlet) -> Result<Vec<i64>> {
    let name = outlet.name();
    let ValueType::Tensor { ty, shape, .. } = outlet.dtype() else {
        bail!("{name:?} is not a tensor");
    };
    if *ty != TensorElementType::Float32 {
        bail!("{name:?} is {ty:?}; expected float32");
    }
    Ok(shape.to_vec())
}

fn build_session(
    environment: &ort::environment::Environment,
    bytes: &[u8],
    options: &LoadOptions,
) -> Result<(Session, Provider)> {
    let builder = || -> Result<SessionBuilder> {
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
    mut builder: SessionBuilder,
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

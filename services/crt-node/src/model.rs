//! The restoration model: an ONNX file checked at start-up, run through ONNX Runtime.
//!
//! The contract (what `crt-export` writes): one input `float32 [N, 3, H, W]`, RGB in [0, 1], with
//! a dynamic N (the cameras of a frame go in one batch); an output `restored` of the same shape
//! (or the only output, whatever its name). H and W are either fixed (the model restores only that
//! size; frames are resized in and out) or dynamic (frames go in at their own size when it is a
//! multiple of the patch, metadata `crt.hw_multiple_of`). A model may also output `mask`
//! `[N, 1, H, W]` in [0, 1], where it thinks the image is corrupted: the `blend` gate uses it.
//! Anything else is refused before the node subscribes.

use std::path::Path;

use anyhow::{bail, Context, Result};
use ort::session::Session;
use ort::value::TensorRef;

use crate::onnx::{self, float_tensor_dims, image_tensor_dims};
pub use crate::onnx::{InputSize, LoadOptions, Provider};

/// A loaded, validated model.
pub struct RestorationModel {
    session: Session,
    input_name: String,
    output_name: String,
    mask_name: Option<String>,
    pub input_size: InputSize,
    pub id: String,
    /// Hex SHA-256 of the model file.
    pub sha256: String,
    pub provider: Provider,
}

impl RestorationModel {
    pub fn load(
        environment: &ort::environment::Environment,
        path: &Path,
        options: &LoadOptions,
    ) -> Result<Self> {
        let loaded = onnx::load(environment, path, options, "model")?;
        let (input_name, input_size, output_name, mask_name) = check_io(&loaded.session)
            .with_context(|| format!("{} does not fit the restoration contract", path.display()))?;
        tracing::info!(model = %path.display(), id = %loaded.id, ?input_size, provider = ?loaded.provider,
                       mask = mask_name.is_some(), "model loaded");
        Ok(Self {
            session: loaded.session,
            input_name,
            output_name,
            mask_name,
            input_size,
            id: loaded.id,
            sha256: loaded.sha256,
            provider: loaded.provider,
        })
    }

    /// Whether the model predicts a corruption mask beside the restored image.
    pub fn has_mask(&self) -> bool {
        self.mask_name.is_some()
    }

    /// Runs a batch of `n` CHW images of `height` × `width` and hands the restored batch, and
    /// the mask (`n × H × W`) when the model has one, to `consume`, which reads them where ONNX
    /// Runtime left them (a 360² two-camera batch is 3 MB of floats: copying it out costs as much
    /// as converting it back to pixels).
    pub fn run_with<R>(
        &mut self,
        input: &[f32],
        (n, height, width): (usize, usize, usize),
        consume: impl FnOnce(&[f32], Option<&[f32]>) -> R,
    ) -> Result<R> {
        let shape = [n, 3, height, width];
        let tensor = TensorRef::from_array_view((shape, input))?;
        let outputs = self
            .session
            .run(ort::inputs![self.input_name.as_str() => tensor])?;
        let (out_shape, restored) =
            outputs[self.output_name.as_str()].try_extract_tensor::<f32>()?;
        let expected: Vec<i64> = shape.iter().map(|&d| d as i64).collect();
        if **out_shape != expected[..] {
            bail!("model returned shape {out_shape:?}, expected {expected:?}");
        }
        let mask = match &self.mask_name {
            Some(name) => {
                let (mask_shape, values) = outputs[name.as_str()].try_extract_tensor::<f32>()?;
                let expected = [n as i64, 1, height as i64, width as i64];
                if **mask_shape != expected[..] {
                    bail!("model returned a mask of shape {mask_shape:?}, expected {expected:?}");
                }
                Some(values)
            }
            None => None,
        };
        Ok(consume(restored, mask))
    }
}

/// Checks inputs and outputs: (input name, size, output name, mask output name).
fn check_io(session: &Session) -> Result<(String, InputSize, String, Option<String>)> {
    let (input_name, input_size) = onnx::image_input(session)?;
    let outputs = session.outputs();
    let restored = match outputs {
        [only] => only,
        _ => outputs
            .iter()
            .find(|o| o.name() == "restored")
            .with_context(|| {
                let names: Vec<&str> = outputs.iter().map(|o| o.name()).collect();
                format!(
                    "{} outputs {names:?} and none is called \"restored\"",
                    outputs.len()
                )
            })?,
    };
    let dims = image_tensor_dims(restored)?;
    if let InputSize::Fixed { height, width } = input_size {
        let (out_h, out_w) = (dims[2], dims[3]);
        if out_h > 0 && (out_h as usize, out_w as usize) != (height, width) {
            bail!(
                "output {:?} is {out_h}x{out_w}, input is {height}x{width}",
                restored.name()
            );
        }
    }
    let mask = match outputs.iter().find(|o| o.name() == "mask") {
        Some(mask) => {
            let dims = float_tensor_dims(mask)?;
            if dims.len() != 4 || dims[1] != 1 {
                bail!("mask output has dims {dims:?}; expected [N, 1, H, W]");
            }
            Some(mask.name().to_owned())
        }
        None => None,
    };
    let extra = outputs.len() - 1 - usize::from(mask.is_some());
    if extra > 0 {
        let names: Vec<&str> = outputs.iter().map(|o| o.name()).collect();
        bail!("unexpected outputs {names:?}: expected \"restored\" and optionally \"mask\"");
    }
    Ok((input_name, input_size, restored.name().to_owned(), mask))
}

//! JPEG compression: blocking and ringing from a lossy camera link.
//!
//! The frame goes through a real JPEG encode and decode (the `image` crate's codecs) at the
//! severity's quality, so the artifacts are the ones a compressing camera produces. It needs no
//! draws: the codec is deterministic.

use image::codecs::jpeg::JpegEncoder;
use image::{ExtendedColorType, ImageFormat};

use crate::corruptions::{table, ApplyError, Severity};
use crate::frame::Rgb8;
use crate::rng::Draws;

/// The codec is deterministic: nothing to draw.
pub const DRAWS: Draws = Draws::Never;

/// JPEG quality (1-100, lower is worse), per severity.
pub const SEVERITY: [u8; 5] = [70, 45, 25, 15, 8];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity) -> Result<(), ApplyError> {
    let err = |e: image::ImageError| ApplyError::Jpeg(e.to_string());
    let (width, height) = (image.width() as u32, image.height() as u32);
    let mut encoded = Vec::new();
    JpegEncoder::new_with_quality(&mut encoded, severity.pick(&SEVERITY))
        .encode(image.data(), width, height, ExtendedColorType::Rgb8)
        .map_err(err)?;
    let decoded = image::load_from_memory_with_format(&encoded, ImageFormat::Jpeg)
        .map_err(err)?
        .into_rgb8();
    if decoded.dimensions() != (width, height) {
        return Err(ApplyError::Jpeg(format!(
            "decoder returned {:?} for a {width}x{height} image",
            decoded.dimensions()
        )));
    }
    image.data_mut().copy_from_slice(decoded.as_raw());
    Ok(())
}

pub fn describe() -> String {
    format!(
        "JPEG encode + decode, the same every frame; quality {}",
        table(&SEVERITY)
    )
}

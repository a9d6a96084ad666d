//! Decoding with limits.
//!
//! Everything that arrives on the bus is untrusted. [`WireMessage::decode_checked`] refuses a
//! payload over the size limit before protobuf decoding touches it (so the decoder can never
//! allocate more than the limit), then checks what the header claims against what the bytes
//! hold. A refusal is a [`Rejection`]: the subscriber counts it, logs it and carries on.

use prost::Message;

use crate::wire::{Action, Encoding, Frame, Image};

/// Bounds on what a node accepts. The defaults fit two 4K cameras with room to spare.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Limits {
    /// Largest encoded message, checked before decoding.
    pub max_payload_bytes: usize,
    /// Largest image side, in pixels.
    pub max_side: u32,
    /// Most images in one frame.
    pub max_images: usize,
    /// Longest state or action vector.
    pub max_vector_len: usize,
}

impl Default for Limits {
    fn default() -> Self {
        Self {
            max_payload_bytes: 64 << 20,
            max_side: 4096,
            max_images: 8,
            max_vector_len: 1024,
        }
    }
}

/// Why a payload was refused.
#[derive(Debug, thiserror::Error, PartialEq)]
pub enum Rejection {
    #[error("payload of {len} bytes exceeds the {max}-byte limit")]
    PayloadTooLarge { len: usize, max: usize },
    #[error("not a valid protobuf message: {0}")]
    Malformed(String),
    #[error("frame carries no image")]
    NoImages,
    #[error("frame carries {count} images, limit is {max}")]
    TooManyImages { count: usize, max: usize },
    #[error("image {camera:?}: unsupported encoding {encoding}")]
    UnsupportedEncoding { camera: String, encoding: i32 },
    #[error("image {camera:?}: {width}x{height} is outside 1..={max} per side")]
    BadDimensions {
        camera: String,
        width: u32,
        height: u32,
        max: u32,
    },
    #[error("image {camera:?}: {width}x{height} RGB8 needs {expected} bytes, got {actual}")]
    SizeMismatch {
        camera: String,
        width: u32,
        height: u32,
        expected: u64,
        actual: usize,
    },
    #[error("{field} has {len} entries, limit is {max}")]
    VectorTooLong {
        field: &'static str,
        len: usize,
        max: usize,
    },
}

impl Rejection {
    /// A short stable name, used as the counter label.
    pub fn kind(&self) -> &'static str {
        match self {
            Self::PayloadTooLarge { .. } => "payload_too_large",
            Self::Malformed(_) => "malformed",
            Self::NoImages => "no_images",
            Self::TooManyImages { .. } => "too_many_images",
            Self::UnsupportedEncoding { .. } => "unsupported_encoding",
            Self::BadDimensions { .. } => "bad_dimensions",
            Self::SizeMismatch { .. } => "size_mismatch",
            Self::VectorTooLong { .. } => "vector_too_long",
        }
    }
}

/// A message type that can be decoded from the bus and checked against [`Limits`].
pub trait WireMessage: Message + Default + Send + 'static {
    /// Checks a decoded message for what protobuf itself cannot: geometry, counts, lengths.
    fn validate(&self, limits: &Limits) -> Result<(), Rejection>;

    /// Size check, decode, validate: the only way bus payloads become messages. Image bytes are
    /// copied out of `payload`.
    fn decode_checked(payload: &[u8], limits: &Limits) -> Result<Self, Rejection> {
        decode_buf(payload, limits)
    }

    /// [`WireMessage::decode_checked`] reading in place: image bytes are views into `payload`
    /// (how [`crate::LatestSubscriber`] reads a frame out of shared memory).
    fn decode_checked_in_place(payload: bytes::Bytes, limits: &Limits) -> Result<Self, Rejection> {
        decode_buf(payload, limits)
    }
}

impl WireMessage for Frame {
    fn validate(&self, limits: &Limits) -> Result<(), Rejection> {
        // An empty payload decodes to a default Frame; requiring an image catches it.
        if self.images.is_empty() {
            return Err(Rejection::NoImages);
        }
        if self.images.len() > limits.max_images {
            return Err(Rejection::TooManyImages {
                count: self.images.len(),
                max: limits.max_images,
            });
        }
        check_vector("state", self.state.len(), limits)?;
        self.images
            .iter()
            .try_for_each(|image| validate_image(image, limits))
    }
}

impl WireMessage for Action {
    fn validate(&self, limits: &Limits) -> Result<(), Rejection> {
        check_vector("action", self.action.len(), limits)
    }
}

fn decode_buf<M: WireMessage, B: bytes::Buf>(payload: B, limits: &Limits) -> Result<M, Rejection> {
    if payload.remaining() > limits.max_payload_bytes {
        return Err(Rejection::PayloadTooLarge {
            len: payload.remaining(),
            max: limits.max_payload_bytes,
        });
    }
    let message = M::decode(payload).map_err(|err| Rejection::Malformed(err.to_string()))?;
    message.validate(limits)?;
    Ok(message)
}

/// Checks one image's header against its bytes.
pub fn validate_image(image: &Image, limits: &Limits) -> Result<(), Rejection> {
    if image.encoding != Encoding::Rgb8 as i32 {
        return Err(Rejection::UnsupportedEncoding {
            camera: image.camera.clone(),
            encoding: image.encoding,
        });
    }
    let side_ok = |side: u32| (1..=limits.max_side).contains(&side);
    if !side_ok(image.width) || !side_ok(image.height) {
        return Err(Rejection::BadDimensions {
            camera: image.camera.clone(),
            width: image.width,
            height: image.height,
            max: limits.max_side,
        });
    }
    // u64 arithmetic: 4096 * 4096 * 3 fits easily, and so would any u32 pair.
    let expected = u64::from(image.width) * u64::from(image.height) * 3;
    if expected != image.data.len() as u64 {
        return Err(Rejection::SizeMismatch {
            camera: image.camera.clone(),
            width: image.width,
            height: image.height,
            expected,
            actual: image.data.len(),
        });
    }
    Ok(())
}

fn check_vector(field: &'static str, len: usize, limits: &Limits) -> Result<(), Rejection> {
    if len > limits.max_vector_len {
        return Err(Rejection::VectorTooLong {
            field,
            len,
            max: limits.max_vector_len,
        });
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn image(width: u32, height: u32, len: usize) -> Image {
        Image {
            camera: "corner2".into(),
            width,
            height,
            encoding: Encoding::Rgb8 as i32,
            data: vec![7; len].into(),
        }
    }

    fn frame_with(image: Image) -> Frame {
        Frame {
            images: vec![image],
            ..Frame::default()
        }
    }

    fn decode(frame: &Frame) -> Result<Frame, Rejection> {
        Frame::decode_checked(&frame.encode_to_vec(), &Limits::default())
    }

    #[test]
    fn a_well_formed_frame_round_trips() {
        let frame = frame_with(image(4, 2, 24));
        assert_eq!(decode(&frame).unwrap(), frame);
    }

    #[test]
    fn an_empty_payload_is_not_a_frame() {
        assert_eq!(
            Frame::decode_checked(&[], &Limits::default()),
            Err(Rejection::NoImages)
        );
    }

    #[test]
    fn garbage_is_malformed() {
        let err = Frame::decode_checked(b"\xff\xff\xff\xff not protobuf", &Limits::default());
        assert_eq!(err.unwrap_err().kind(), "malformed");
    }

    #[test]
    fn a_truncated_frame_is_malformed() {
        let bytes = frame_with(image(8, 8, 192)).encode_to_vec();
        let err = Frame::decode_checked(&bytes[..bytes.len() / 2], &Limits::default());
        assert_eq!(err.unwrap_err().kind(), "malformed");
    }

    #[test]
    fn a_header_claiming_huge_dimensions_is_refused() {
        let err = decode(&frame_with(image(100_000, 100_000, 12))).unwrap_err();
        assert_eq!(err.kind(), "bad_dimensions");
    }

    #[test]
    fn bytes_must_match_the_declared_geometry() {
        let err = decode(&frame_with(image(4, 2, 23))).unwrap_err();
        assert_eq!(
            err,
            Rejection::SizeMismatch {
                camera: "corner2".into(),
                width: 4,
                height: 2,
                expected: 24,
                actual: 23
            }
        );
    }

    #[test]
    fn zero_sized_images_are_refused() {
        assert_eq!(
            decode(&frame_with(image(0, 5, 0))).unwrap_err().kind(),
            "bad_dimensions"
        );
    }

    #[test]
    fn only_rgb8_is_accepted() {
        let mut odd = image(1, 1, 3);
        odd.encoding = Encoding::Unspecified as i32;
        assert_eq!(
            decode(&frame_with(odd)).unwrap_err().kind(),
            "unsupported_encoding"
        );
    }

    #[test]
    fn the_payload_limit_is_checked_before_decoding() {
        let limits = Limits {
            max_payload_bytes: 100,
            ..Limits::default()
        };
        // 200 bytes of garbage: a size refusal, not a decode error, proves the order.
        let err = Frame::decode_checked(&[0xff; 200], &limits).unwrap_err();
        assert_eq!(err, Rejection::PayloadTooLarge { len: 200, max: 100 });
    }

    #[test]
    fn too_many_images_are_refused() {
        let frame = Frame {
            images: vec![image(1, 1, 3); 9],
            ..Frame::default()
        };
        assert_eq!(decode(&frame).unwrap_err().kind(), "too_many_images");
    }

    #[test]
    fn oversized_vectors_are_refused() {
        let action = Action {
            action: vec![0.0; 2000],
            ..Action::default()
        };
        let err = Action::decode_checked(&action.encode_to_vec(), &Limits::default()).unwrap_err();
        assert_eq!(err.kind(), "vector_too_long");
    }
}

//! The buffer every corruption works on: a borrowed, checked RGB8 image.
//!
//! The engine never trusts a width and height it was handed: [`Rgb8::new`] checks them against
//! the byte length once, so the corruptions can index rows and pixels without re-checking and
//! without risking an out-of-bounds panic on input from the wire.

/// The largest side accepted, far above any camera here; it keeps `width * height * 3` (and
/// the blur's prefix sums) well inside `usize` and `u32` arithmetic.
pub const MAX_SIDE: usize = 16_384;

/// Why a buffer cannot be corrupted.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum GeometryError {
    #[error("image is {width}x{height}; each side must be 1..={MAX_SIDE}")]
    BadDimensions { width: usize, height: usize },
    #[error("a {width}x{height} RGB8 image needs {expected} bytes, got {actual}")]
    SizeMismatch {
        width: usize,
        height: usize,
        expected: usize,
        actual: usize,
    },
}

/// A mutable RGB8 image: row-major, 3 bytes per pixel, no padding.
#[derive(Debug)]
pub struct Rgb8<'a> {
    width: usize,
    height: usize,
    data: &'a mut [u8],
}

impl<'a> Rgb8<'a> {
    pub fn new(width: usize, height: usize, data: &'a mut [u8]) -> Result<Self, GeometryError> {
        let side_ok = |side: usize| (1..=MAX_SIDE).contains(&side);
        if !side_ok(width) || !side_ok(height) {
            return Err(GeometryError::BadDimensions { width, height });
        }
        let expected = width * height * 3;
        if data.len() != expected {
            return Err(GeometryError::SizeMismatch {
                width,
                height,
                expected,
                actual: data.len(),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    pub fn width(&self) -> usize {
        self.width
    }

    pub fn height(&self) -> usize {
        self.height
    }

    /// The shorter side: sizes of artifacts scale with it, so a corruption looks the same at
    /// 224² and 480².
    pub fn min_side(&self) -> usize {
        self.width.min(self.height)
    }

    pub fn data(&self) -> &[u8] {
        self.data
    }

    pub fn data_mut(&mut self) -> &mut [u8] {
        self.data
    }

    /// Bytes per row.
    pub fn stride(&self) -> usize {
        self.width * 3
    }

    pub fn row_mut(&mut self, y: usize) -> &mut [u8] {
        let stride = self.stride();
        &mut self.data[y * stride..(y + 1) * stride]
    }

    /// Byte offset of pixel (x, y).
    pub fn offset(&self, x: usize, y: usize) -> usize {
        (y * self.width + x) * 3
    }

    pub fn set_pixel(&mut self, x: usize, y: usize, rgb: [u8; 3]) {
        let at = self.offset(x, y);
        self.data[at..at + 3].copy_from_slice(&rgb);
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn geometry_must_match_the_bytes() {
        let mut data = vec![0; 11];
        assert_eq!(
            Rgb8::new(2, 2, &mut data).unwrap_err(),
            GeometryError::SizeMismatch {
                width: 2,
                height: 2,
                expected: 12,
                actual: 11
            }
        );
    }

    #[test]
    fn zero_and_absurd_sides_are_refused() {
        let mut empty = Vec::new();
        assert!(matches!(
            Rgb8::new(0, 4, &mut empty),
            Err(GeometryError::BadDimensions { .. })
        ));
        let mut small = vec![0; 12];
        assert!(matches!(
            Rgb8::new(1 << 40, 1 << 40, &mut small),
            Err(GeometryError::BadDimensions { .. })
        ));
    }
}

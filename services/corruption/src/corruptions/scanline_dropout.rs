//! Partial scan-line dropouts: a line's transmission breaks off mid-row.
//!
//! Each step, a share of the rows loses a segment: from a random start, a run of random length
//! goes black. Unlike [`super::horizontal_lines`] the rest of the row survives, which is what
//! packet loss in a line-based video link looks like.

use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// Packet loss on the link breaks other lines in every frame.
pub const DRAWS: Draws = Draws::PerStep;

/// Share of rows hit, per severity (exactly `round(share * H)` rows).
pub const SEVERITY: [f64; 5] = [0.02, 0.05, 0.1, 0.2, 0.3];
/// A segment's length, as a fraction of W, is uniform in this range (cut at the right edge).
pub const SEGMENT: (f64, f64) = (0.1, 0.6);

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream, scratch: &mut Scratch) {
    let (width, height) = (image.width(), image.height());
    let count = ((severity.pick(&SEVERITY) * height as f64).round() as usize).min(height);
    // The segment draws get their own stream, so the row choice does not depend on them.
    let mut segments = Stream::from_words(&[stream.next_u64()]);
    let rows = stream.choose_exact(height, count, &mut scratch.indices);
    for &y in rows.iter() {
        let start = segments.below(width);
        let length = (segments.range(SEGMENT.0, SEGMENT.1) * width as f64).ceil() as usize;
        let end = (start + length.max(1)).min(width);
        image.row_mut(y)[start * 3..end * 3].fill(0);
    }
}

pub fn describe() -> String {
    format!(
        "a black segment (length {}-{} of W, random start) in a share of rows, fresh every \
         step; share {}",
        SEGMENT.0,
        SEGMENT.1,
        table(&SEVERITY)
    )
}

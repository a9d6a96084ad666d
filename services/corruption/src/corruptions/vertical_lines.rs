//! Vertical lines: column dropouts, as from a failing column amplifier or readout bus.
//!
//! Exactly `round(fraction * W)` distinct columns are blacked out, drawn fresh each step (the
//! vertical twin of [`super::horizontal_lines`]).

use crate::corruptions::{table, Scratch, Severity};
use crate::frame::Rgb8;
use crate::rng::{Draws, Stream};

/// A flaky column readout drops other columns on every readout.
pub const DRAWS: Draws = Draws::PerStep;

/// Share of columns blacked out, per severity.
pub const SEVERITY: [f64; 5] = [0.05, 0.1, 0.2, 0.3, 0.5];

pub fn apply(image: &mut Rgb8<'_>, severity: Severity, mut stream: Stream, scratch: &mut Scratch) {
    let width = image.width();
    let count = ((severity.pick(&SEVERITY) * width as f64).round() as usize).min(width);
    let columns = stream.choose_exact(width, count, &mut scratch.indices);
    for y in 0..image.height() {
        let row = image.row_mut(y);
        for &x in columns.iter() {
            row[x * 3..x * 3 + 3].fill(0);
        }
    }
}

pub fn describe() -> String {
    format!(
        "black columns at random positions, exactly round(share * W) of them, fresh every step; \
         share {}",
        table(&SEVERITY)
    )
}

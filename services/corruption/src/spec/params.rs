//! Parameters in the grammar: the text after `:` or `@` turned into a value and checked
//! against the range the corruption declares, and how each parameter is written.
//!
//! The corruption modules hold the numbers (defaults, ranges, `MAX_COUNT`); this module holds
//! what the user types: the placeholder names (`SIDE`, `STD`, ...), the parsing and the
//! messages. Adding a paper parameter means a range constant in its module and an arm here.

use super::SpecError;
use crate::corruptions::{
    centered_square, gaussian_noise, horizontal_lines, water_drops, Extended, Interval, Paper,
    Severity,
};

/// The placeholder the grammar writes for a paper corruption's parameter.
fn placeholder(paper: &Paper) -> &'static str {
    match paper {
        Paper::CenteredSquare { .. } => "SIDE",
        Paper::GaussianNoise { .. } => "STD",
        Paper::HorizontalLines { .. } => "FRACTION",
        Paper::WaterDrops { .. } => "COUNT",
    }
}

/// How to write a paper corruption, e.g. `gaussian-noise[:STD]`.
pub fn usage(paper: &Paper) -> String {
    format!("{}[:{}]", paper.name(), placeholder(paper))
}

/// Every paper corruption's usage, comma separated (for "unknown corruption" messages).
pub(super) fn every_paper_usage() -> String {
    Paper::ALL.iter().map(usage).collect::<Vec<_>>().join(", ")
}

/// The extended set as one usage, `{dead-pixels, …}@1..5`.
pub(super) fn every_extended_usage() -> String {
    let names: Vec<&str> = Extended::ALL.iter().map(|e| e.name()).collect();
    format!("{{{}}}@1..5", names.join(", "))
}

/// `paper` with its parameter parsed from `text` and range-checked (`None`: keep the default).
pub(super) fn with_param(paper: Paper, text: Option<&str>) -> Result<Paper, SpecError> {
    let Some(text) = text else {
        return Ok(paper);
    };
    let bad = |expected: String| SpecError::BadParameter {
        name: paper.name().into(),
        value: text.into(),
        expected,
    };
    let number = |range: Interval, meaning: &str| {
        let expected = || format!("{} must be in {range}, {meaning}", placeholder(&paper));
        let value: f64 = text.trim().parse().map_err(|_| bad(expected()))?;
        if within(value, range) {
            Ok(value)
        } else {
            Err(bad(expected()))
        }
    };
    Ok(match paper {
        Paper::CenteredSquare { .. } => Paper::CenteredSquare {
            side: number(centered_square::SIDE_RANGE, "a fraction of min(H, W)")?,
        },
        Paper::GaussianNoise { .. } => Paper::GaussianNoise {
            std: number(gaussian_noise::STD_RANGE, "on the [0, 1] intensity scale")?,
        },
        Paper::HorizontalLines { .. } => Paper::HorizontalLines {
            fraction: number(horizontal_lines::FRACTION_RANGE, "the share of rows")?,
        },
        Paper::WaterDrops { .. } => {
            let (low, high) = (water_drops::MIN_COUNT, water_drops::MAX_COUNT);
            let expected = || format!("COUNT must be a whole number in {low}..={high}");
            let count: u32 = text.trim().parse().map_err(|_| bad(expected()))?;
            if !(low..=high).contains(&count) {
                return Err(bad(expected()));
            }
            Paper::WaterDrops { count }
        }
    })
}

/// Whether `value` is a finite number inside `range`.
fn within(value: f64, range: Interval) -> bool {
    let above_low = if range.low_included {
        value >= range.low
    } else {
        value > range.low
    };
    value.is_finite() && above_low && value <= range.high
}

/// The severity `text` of the extended corruption `name`: a whole number in 1..=5.
pub(super) fn severity(name: &str, text: &str) -> Result<Severity, SpecError> {
    text.trim()
        .parse()
        .ok()
        .and_then(Severity::new)
        .ok_or_else(|| SpecError::BadSeverity {
            name: name.into(),
            value: text.into(),
        })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_messages_state_the_ranges_the_corruptions_declare() {
        let err = with_param(Paper::ALL[0], Some("2"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("SIDE must be in (0, 1]"), "{err}");
        let err = with_param(Paper::ALL[2], Some("-1"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("FRACTION must be in [0, 1]"), "{err}");
        let err = with_param(Paper::ALL[3], Some("0"))
            .unwrap_err()
            .to_string();
        assert!(err.contains("1..=64"), "{err}");
    }

    #[test]
    fn range_ends_are_included_or_not_as_declared() {
        let fraction = horizontal_lines::FRACTION_RANGE;
        assert!(within(0.0, fraction) && within(1.0, fraction));
        let std = gaussian_noise::STD_RANGE;
        assert!(!within(0.0, std) && within(1.0, std) && !within(f64::NAN, std));
    }

    #[test]
    fn usage_names_the_placeholder() {
        let all: Vec<String> = Paper::ALL.iter().map(usage).collect();
        assert_eq!(
            all,
            [
                "centered-square[:SIDE]",
                "gaussian-noise[:STD]",
                "horizontal-lines[:FRACTION]",
                "water-drops[:COUNT]"
            ]
        );
    }
}

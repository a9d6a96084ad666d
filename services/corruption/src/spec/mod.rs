//! The corruption spec grammar, the same on every command line and config key:
//!
//! ```text
//! spec     := "none" | "" | item ("," item)*
//! item     := PAPER_NAME [":" PARAM]        the paper's five, at its parameters by default
//!           | EXTENDED_NAME "@" SEVERITY    the extended set, SEVERITY in 1..=5
//! ```
//!
//! Examples: `gaussian-noise:0.2`, `horizontal-lines:0.5`, `water-drops`,
//! `gaussian-noise:0.1,water-drops`, `motion-blur@3,jpeg@2`.
//!
//! A parsed [`Spec`] prints in canonical form, every parameter spelled out
//! (`water-drops` → `water-drops:8`), so the spec recorded in a frame still names the same
//! corruption if a default changes later.
//!
//! This module owns the text: splitting items, parsing and range-checking parameters
//! ([`params`]), the errors ([`SpecError`]), the usage lines, and printing. The corruptions
//! ([`crate::corruptions`]) only define the types, their defaults and ranges; they never
//! depend on the grammar.

use std::fmt;
use std::str::FromStr;

use crate::corruptions::{Corruption, Extended, Paper};

mod error;
mod params;

pub use error::SpecError;
pub use params::usage;

/// The grammar in one line, for `--list` and help texts.
pub const GRAMMAR: &str = "NAME[:PARAM] (the paper's five), NAME@SEVERITY (extended set, 1-5), \
                           none, or a comma list applied left to right.";

/// An ordered list of corruptions, applied left to right. Empty means "leave images untouched".
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Spec {
    items: Vec<Corruption>,
}

impl Spec {
    /// The spec that changes nothing.
    pub fn none() -> Self {
        Self::default()
    }

    pub fn new(items: Vec<Corruption>) -> Self {
        Self { items }
    }

    pub fn items(&self) -> &[Corruption] {
        &self.items
    }

    pub fn is_none(&self) -> bool {
        self.items.is_empty()
    }
}

impl FromStr for Spec {
    type Err = SpecError;

    fn from_str(text: &str) -> Result<Self, SpecError> {
        let text = text.trim();
        if text.is_empty() || text == "none" {
            return Ok(Self::none());
        }
        let mut items = Vec::new();
        for item in text.split(',') {
            let item = item.trim();
            if item.is_empty() {
                return Err(SpecError::EmptyItem { spec: text.into() });
            }
            if item == "none" {
                return Err(SpecError::NoneInList);
            }
            items.push(parse_item(item)?);
        }
        Ok(Self { items })
    }
}

fn parse_item(item: &str) -> Result<Corruption, SpecError> {
    let (name, param, severity) = match (item.split_once(':'), item.split_once('@')) {
        (Some((name, param)), None) => (name, Some(param), None),
        (None, Some((name, severity))) => (name, None, Some(severity)),
        (None, None) => (item, None, None),
        // Both separators: let the name decide which message helps most.
        (Some(_), Some(_)) => {
            let name = item.split([':', '@']).next().unwrap_or(item);
            (name, Some(""), Some(""))
        }
    };
    if let Some(paper) = Paper::from_name(name) {
        if severity.is_some() {
            return Err(SpecError::WantsParameter {
                name: name.into(),
                usage: usage(&paper),
            });
        }
        return params::with_param(paper, param).map(Corruption::Paper);
    }
    if let Some(extended) = Extended::from_name(name) {
        if param.is_some() {
            return Err(SpecError::WantsSeverity { name: name.into() });
        }
        let Some(severity) = severity else {
            return Err(SpecError::WantsSeverity { name: name.into() });
        };
        return params::severity(name, severity).map(|level| Corruption::Extended(extended, level));
    }
    Err(SpecError::UnknownName { name: name.into() })
}

impl fmt::Display for Spec {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self.items.is_empty() {
            return f.write_str("none");
        }
        for (i, item) in self.items.iter().enumerate() {
            if i > 0 {
                f.write_str(",")?;
            }
            write!(f, "{item}")?;
        }
        Ok(())
    }
}

/// One item in canonical form: `NAME:PARAM` with the parameter spelled out, or `NAME@LEVEL`.
impl fmt::Display for Corruption {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Paper(paper) => match paper {
                Paper::CenteredSquare { side } => write!(f, "{}:{side}", paper.name()),
                Paper::GaussianNoise { std } => write!(f, "{}:{std}", paper.name()),
                Paper::HorizontalLines { fraction } => write!(f, "{}:{fraction}", paper.name()),
                Paper::WaterDrops { count } => write!(f, "{}:{count}", paper.name()),
            },
            Self::Extended(extended, severity) => {
                write!(f, "{}@{}", extended.name(), severity.level())
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corruptions::Paper as P;

    fn parse(text: &str) -> Result<Spec, SpecError> {
        text.parse()
    }

    #[test]
    fn the_papers_five_parse_with_their_parameters() {
        let spec = parse("centered-square,gaussian-noise:0.2,horizontal-lines:0.2,horizontal-lines:0.5,water-drops").unwrap();
        assert_eq!(
            spec.items(),
            &[
                Corruption::Paper(P::CenteredSquare { side: 0.3 }),
                Corruption::Paper(P::GaussianNoise { std: 0.2 }),
                Corruption::Paper(P::HorizontalLines { fraction: 0.2 }),
                Corruption::Paper(P::HorizontalLines { fraction: 0.5 }),
                Corruption::Paper(P::WaterDrops { count: 8 }),
            ]
        );
    }

    #[test]
    fn defaults_are_spelled_out_in_the_canonical_form() {
        let spec =
            parse(" centered-square , gaussian-noise,horizontal-lines:0.50,water-drops ").unwrap();
        assert_eq!(
            spec.to_string(),
            "centered-square:0.3,gaussian-noise:0.2,horizontal-lines:0.5,water-drops:8"
        );
        assert_eq!(parse(&spec.to_string()).unwrap(), spec);
    }

    #[test]
    fn every_extended_corruption_takes_severities_one_to_five() {
        for extended in Extended::ALL {
            for level in 1..=5 {
                let text = format!("{}@{level}", extended.name());
                let spec = parse(&text).unwrap();
                assert_eq!(spec.to_string(), text);
            }
            for bad in ["0", "6", "x", ""] {
                let err = parse(&format!("{}@{bad}", extended.name())).unwrap_err();
                assert!(matches!(err, SpecError::BadSeverity { .. }), "{err}");
            }
        }
    }

    #[test]
    fn none_and_empty_mean_untouched() {
        assert!(parse("none").unwrap().is_none());
        assert!(parse("").unwrap().is_none());
        assert_eq!(Spec::none().to_string(), "none");
        assert_eq!(parse("none,jpeg@2").unwrap_err(), SpecError::NoneInList);
    }

    #[test]
    fn lists_compose_in_order() {
        let spec = parse("gaussian-noise:0.1,water-drops,jpeg@4").unwrap();
        assert_eq!(spec.items().len(), 3);
        assert_eq!(spec.to_string(), "gaussian-noise:0.1,water-drops:8,jpeg@4");
    }

    #[test]
    fn an_unknown_name_lists_every_valid_one() {
        let message = parse("gaussian-blur").unwrap_err().to_string();
        assert!(message.contains("\"gaussian-blur\""), "{message}");
        for paper in Paper::ALL {
            assert!(message.contains(paper.name()), "{message}");
        }
        for extended in Extended::ALL {
            assert!(message.contains(extended.name()), "{message}");
        }
    }

    #[test]
    fn out_of_range_parameters_say_what_is_valid() {
        for bad in [
            "gaussian-noise:0",
            "gaussian-noise:-0.1",
            "gaussian-noise:1.5",
            "gaussian-noise:NaN",
            "gaussian-noise:inf",
            "horizontal-lines:1.01",
            "centered-square:0",
            "water-drops:0",
            "water-drops:65",
            "water-drops:2.5",
            "horizontal-lines:",
        ] {
            let err = parse(bad).unwrap_err();
            assert!(
                matches!(err, SpecError::BadParameter { .. }),
                "{bad}: {err}"
            );
            assert!(err.to_string().contains("must be"), "{bad}: {err}");
        }
    }

    #[test]
    fn the_separator_must_match_the_family() {
        assert!(matches!(
            parse("gaussian-noise@2").unwrap_err(),
            SpecError::WantsParameter { .. }
        ));
        assert!(matches!(
            parse("jpeg:50").unwrap_err(),
            SpecError::WantsSeverity { .. }
        ));
        assert!(matches!(
            parse("jpeg").unwrap_err(),
            SpecError::WantsSeverity { .. }
        ));
        assert!(matches!(
            parse("gaussian-noise,,jpeg@1").unwrap_err(),
            SpecError::EmptyItem { .. }
        ));
    }
}

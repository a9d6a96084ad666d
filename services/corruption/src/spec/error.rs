//! Why a spec string was refused. Every message names what would have been accepted, so the
//! user can fix the spec without reading the source.

use super::params::{every_extended_usage, every_paper_usage};

/// Why a spec string was refused; the message lists what would have been accepted.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum SpecError {
    #[error(
        "unknown corruption {name:?}; valid: none, {}, or {} (see crt-corrupt --list)",
        every_paper_usage(),
        every_extended_usage()
    )]
    UnknownName { name: String },
    #[error("{name} takes a severity, not a parameter: write {name}@1 .. {name}@5")]
    WantsSeverity { name: String },
    #[error("{name} takes a parameter, not a severity: write {usage}")]
    WantsParameter { name: String, usage: String },
    #[error("{name}: severity {value:?} is not one of 1, 2, 3, 4, 5")]
    BadSeverity { name: String, value: String },
    #[error("{name}: parameter {value:?} is not valid; {expected}")]
    BadParameter {
        name: String,
        value: String,
        expected: String,
    },
    #[error("empty item in {spec:?}: remove the stray comma")]
    EmptyItem { spec: String },
    #[error("\"none\" cannot be combined with other corruptions")]
    NoneInList,
}

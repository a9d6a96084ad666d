//! `--list` and `--list-specs`: the catalog, generated from the library's own constants.

use crt_corruption::{spec, Extended, Paper};

/// Every corruption with its grammar, what it does and its defaults.
pub fn table() -> String {
    let mut out = format!(
        "Spec grammar: {}\n\nThe paper's corruptions:\n",
        spec::GRAMMAR
    );
    for paper in Paper::ALL {
        out.push_str(&format!(
            "  {:<28} {}\n",
            spec::usage(&paper),
            paper.describe()
        ));
    }
    out.push_str("\nExtended set (NAME@1 .. NAME@5):\n");
    for extended in Extended::ALL {
        out.push_str(&format!(
            "  {:<28} {}\n",
            format!("{}@SEVERITY", extended.name()),
            extended.describe()
        ));
    }
    out
}

/// One canonical spec per setting worth showing: the paper's five at the paper's parameters,
/// every extended corruption at every severity.
pub fn every_spec() -> Vec<String> {
    let mut specs: Vec<String> = vec![
        "centered-square".into(),
        "gaussian-noise:0.2".into(),
        "horizontal-lines:0.2".into(),
        "horizontal-lines:0.5".into(),
        "water-drops".into(),
    ];
    for extended in Extended::ALL {
        for level in 1..=5 {
            specs.push(format!("{}@{level}", extended.name()));
        }
    }
    specs
        .into_iter()
        .map(|text| match text.parse::<crt_corruption::Spec>() {
            Ok(spec) => spec.to_string(),
            Err(_) => text,
        })
        .collect()
}

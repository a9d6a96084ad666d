//! corrupt-node: being written (issue 3); this stub keeps the workspace, which already lists
//! the crate, building.
fn main() {}

//! What the crt-corrupt binary's tests share: a scratch folder, running the binary, paths as text.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

/// An empty folder of this test process's own under the system temp dir.
pub fn scratch_dir(name: &str) -> PathBuf {
    let dir = std::env::temp_dir().join(format!("crt-corrupt-{name}-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

/// Runs the crt-corrupt binary this crate built.
pub fn crt_corrupt(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_crt-corrupt"))
        .args(args)
        .output()
        .unwrap()
}

pub fn path(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// Fails with the binary's own stderr when it did not succeed.
pub fn assert_success(run: &Output) {
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
}

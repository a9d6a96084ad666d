//! Finding and loading the ONNX Runtime shared library.
//!
//! The `ort` crate is built with `load-dynamic`: nothing is linked or downloaded at build time,
//! and the library is opened here at start-up. The project's setup installs it reproducibly from
//! the PyPI wheel `onnxruntime==1.32.0` (its `capi/` folder ships `libonnxruntime.so.1.32.0`), the
//! version this `ort` (2.0.0-rc.15, API 31) is pinned against. To run on a GPU build of ONNX
//! Runtime instead, point `--ort-lib` or `ORT_DYLIB_PATH` at its `libonnxruntime.so`.

use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use anyhow::{bail, Context, Result};

/// The library file name inside an onnxruntime wheel's `capi/` folder.
const WHEEL_LIBRARY: &str = "libonnxruntime.so.1.32.0";

/// Where the library is: an explicit path, `ORT_DYLIB_PATH`, or the onnxruntime wheel of the
/// active or nearest virtual environment (`$VIRTUAL_ENV`, then `.venv` in the current
/// directory or any parent of it or of the executable).
pub fn locate(explicit: Option<&Path>) -> Result<PathBuf> {
    if let Some(path) = explicit {
        return existing(path.to_path_buf(), "--ort-lib");
    }
    if let Some(path) = std::env::var_os("ORT_DYLIB_PATH") {
        return existing(PathBuf::from(path), "ORT_DYLIB_PATH");
    }
    let mut venvs: Vec<PathBuf> = std::env::var_os("VIRTUAL_ENV")
        .map(PathBuf::from)
        .into_iter()
        .collect();
    let roots = [std::env::current_dir().ok(), std::env::current_exe().ok()];
    for root in roots.into_iter().flatten() {
        venvs.extend(root.ancestors().map(|dir| dir.join(".venv")));
    }
    for venv in &venvs {
        if let Some(found) = wheel_library(venv) {
            return Ok(found);
        }
    }
    bail!(
        "cannot find ONNX Runtime ({WHEEL_LIBRARY}): run `make setup` (it installs onnxruntime==1.32.0 \
         into .venv), or point --ort-lib / ORT_DYLIB_PATH at a libonnxruntime.so"
    )
}

/// The process's ONNX Runtime environment, loading the library on first use.
///
/// ONNX Runtime allows one environment per process, so it lives in a static; later calls return
/// it whatever `library` they name.
pub fn environment(library: &Path) -> Result<&'static ort::environment::Environment> {
    static ENVIRONMENT: OnceLock<ort::environment::Environment> = OnceLock::new();
    if let Some(environment) = ENVIRONMENT.get() {
        return Ok(environment);
    }
    let environment = ort::init_from(library)
        .with_context(|| format!("cannot load ONNX Runtime from {}", library.display()))?
        .with_name("crt-node")
        .build()
        .map_err(|err| anyhow::anyhow!("cannot create the ONNX Runtime environment: {err}"))?;
    tracing::info!(library = %library.display(), "ONNX Runtime loaded");
    Ok(ENVIRONMENT.get_or_init(|| environment))
}

fn existing(path: PathBuf, source: &str) -> Result<PathBuf> {
    if path.is_file() {
        Ok(path)
    } else {
        bail!("{source} names {}, which is not a file", path.display())
    }
}

fn wheel_library(venv: &Path) -> Option<PathBuf> {
    let lib = std::fs::read_dir(venv.join("lib")).ok()?;
    lib.flatten()
        .map(|python| {
            python
                .path()
                .join("site-packages/onnxruntime/capi")
                .join(WHEEL_LIBRARY)
        })
        .find(|candidate| candidate.is_file())
}

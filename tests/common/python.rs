//! The venv python of the black-box tests, shared by the root crate's tests (tests/common) and
//! the simulator's (sim/tests, by `#[path]`): one lookup, and no silent skip.

use std::path::{Path, PathBuf};
use std::process::Command;

/// The venv python: $DEPTHPILOT_PYTHON, else `<root>/.venv/bin/python`, else created by
/// tests/python/setup_venv.sh. Panics if none can be had: these tests must run, not skip.
pub fn venv_python(root: &Path) -> PathBuf {
    if let Some(p) = std::env::var_os("DEPTHPILOT_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = root.join(".venv/bin/python");
    if venv.exists() {
        return venv;
    }
    let setup = root.join("tests/python/setup_venv.sh");
    let out = Command::new("bash")
        .arg(&setup)
        .output()
        .unwrap_or_else(|e| panic!("cannot run {}: {e}", setup.display()));
    assert!(
        out.status.success(),
        "{} failed: {}",
        setup.display(),
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

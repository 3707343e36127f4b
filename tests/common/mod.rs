//! Helpers for the black-box tests of the root crate: the venv python and a running daemon.
#![allow(dead_code)]

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};

/// The workspace root.
pub fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).to_path_buf()
}

/// The venv python: $DEPTHPILOT_PYTHON, else .venv/bin/python, else created by
/// tests/python/setup_venv.sh. Panics if none can be had: these tests must run.
pub fn python() -> PathBuf {
    if let Some(p) = std::env::var_os("DEPTHPILOT_PYTHON") {
        return PathBuf::from(p);
    }
    let venv = workspace().join(".venv/bin/python");
    if venv.exists() {
        return venv;
    }
    let out = Command::new("bash")
        .arg(workspace().join("tests/python/setup_venv.sh"))
        .output()
        .expect("run tests/python/setup_venv.sh");
    assert!(
        out.status.success(),
        "setup_venv.sh failed: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    PathBuf::from(String::from_utf8_lossy(&out.stdout).trim())
}

/// A `depthpilot run` process; SIGTERMed on drop.
pub struct DaemonProcess {
    pub child: Child,
    /// The GCS link as bound (port 0 resolved), e.g. `tcpin:127.0.0.1:40123`.
    pub gcs: String,
}

impl DaemonProcess {
    /// Starts `depthpilot run --gcs <gcs> <args>` and waits for it to print its GCS link.
    pub fn start(gcs: &str, args: &[&str]) -> DaemonProcess {
        let mut child = Command::new(env!("CARGO_BIN_EXE_depthpilot"))
            .arg("run")
            .args(["--gcs", gcs, "--quiet"])
            .args(args)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn depthpilot");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let gcs = loop {
            let line = lines
                .next()
                .expect("depthpilot exited before opening its GCS link")
                .expect("read stdout");
            if let Some(rest) = line.strip_prefix("GCS link ") {
                break rest
                    .split_whitespace()
                    .next()
                    .unwrap_or_default()
                    .to_string();
            }
        };
        // Keep draining stdout so the daemon never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines.by_ref() {});
        DaemonProcess { child, gcs }
    }

    /// The pymavlink URL of the GCS link (`tcp:` for `tcpin:`, `udpout:` for `udpin:`).
    pub fn url(&self) -> String {
        let (scheme, rest) = self.gcs.split_once(':').expect("scheme");
        match scheme {
            "tcpin" => format!("tcp:{rest}"),
            "udpin" => format!("udpout:{rest}"),
            other => panic!("no client URL for {other}"),
        }
    }

    /// Sends SIGTERM and waits; returns the exit code.
    pub fn terminate(&mut self) -> Option<i32> {
        let _ = Command::new("kill")
            .args(["-TERM", &self.child.id().to_string()])
            .status();
        self.child.wait().ok().and_then(|s| s.code())
    }
}

impl Drop for DaemonProcess {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// Runs a script from tests/python with the venv python; returns (success, output).
pub fn run_python(script: &str, args: &[&str]) -> (bool, String) {
    let out = Command::new(python())
        .arg(workspace().join("tests/python").join(script))
        .args(args)
        .current_dir(workspace().join("tests/python"))
        .output()
        .expect("run python");
    let text = format!(
        "{}{}",
        String::from_utf8_lossy(&out.stdout),
        String::from_utf8_lossy(&out.stderr)
    );
    (out.status.success(), text)
}

//! On a vehicle whose heartbeat says ArduSub, `depthpilot run` with the bundled model (UVIC-I,
//! 135 kg) tells the operator once to run autotune or load the shipped BlueROV2 config. The
//! bundled simulator presents ArduSub's heartbeat; `tests/ardusub_sitl.rs` checks the real one.

mod common;

use common::{run_python, workspace, DaemonProcess, SimProcess};

/// `daemon_model_hint.py --expect <expect>` passes against a daemon started with `args`, and
/// the daemon logged the hint as often as it sent it.
fn told(args: &[&str], expect: &str) {
    let mut daemon = DaemonProcess::start("tcpin:127.0.0.1:0", args);
    let (ok, output) = run_python(
        "daemon_model_hint.py",
        &["--url", &daemon.url(), "--expect", expect],
    );
    println!("{output}");
    assert!(ok, "{args:?}: daemon_model_hint.py failed:\n{output}");
    let logged = daemon.lines_with("depthpilot autotune").len();
    assert_eq!(logged, usize::from(expect == "hint"), "{args:?}: logged");
    assert_eq!(daemon.terminate(), Some(0));
}

#[test]
fn the_bundled_model_on_an_ardusub_vehicle_hints_at_autotune_once() {
    let sim = SimProcess::start(&[]);
    let vehicle = format!("tcpout:{}", sim.address);
    told(&["--vehicle", &vehicle, "--no-state"], "hint");
    // A model of its own (the shipped BlueROV2 config): nothing to say.
    let config = workspace().join("config/bluerov2-ardusub.toml");
    let config = config.to_str().unwrap();
    told(
        &["--vehicle", &vehicle, "--no-state", "--config", config],
        "none",
    );
    // One model parameter set is a model of the user's own too.
    told(
        &["--vehicle", &vehicle, "--no-state", "--param", "MDL_MZ=20"],
        "none",
    );
    // The embedded simulator flies the defaults' vehicle.
    told(&["--vehicle", "sim:", "--no-state"], "none");
}

/// `KEY = value` pairs of TOML lines, comments dropped.
fn settings(text: &str) -> Vec<(String, String)> {
    text.lines()
        .filter_map(|l| l.split('#').next())
        .filter_map(|l| l.split_once('='))
        .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
        .collect()
}

#[test]
fn readme_shows_the_shipped_bluerov2_config() {
    let readme = std::fs::read_to_string(workspace().join("README.md")).unwrap();
    let start = readme
        .find("```toml\n# config/bluerov2-ardusub.toml")
        .expect("README's config example names the shipped file");
    let block = &readme[start + 7..];
    let block = &block[..block.find("```").unwrap()];
    let shipped =
        std::fs::read_to_string(workspace().join("config/bluerov2-ardusub.toml")).unwrap();
    // README adds the user's own depth limit.
    let shown: Vec<_> = settings(block)
        .into_iter()
        .filter(|(k, _)| k != "DP_MAX_DEPTH")
        .collect();
    assert_eq!(shown, settings(&shipped));
}

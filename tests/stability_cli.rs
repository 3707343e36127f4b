//! `depthpilot stability` as a user runs it: JSON on stdout, an SVG file, exit codes.

mod common;

use common::{depthpilot, json_report, scratch_file};

#[test]
fn stability_prints_json_and_draws_svg() {
    let svg = scratch_file("stability.svg");
    let out = depthpilot(&[
        "stability",
        "--json",
        "--steps",
        "4",
        "--svg",
        svg.to_str().unwrap(),
    ]);
    let json = json_report(&out);
    let points = json["points"].as_array().unwrap();
    assert_eq!(points.len(), 5);
    for (i, p) in points.iter().enumerate() {
        assert!((p["alpha"].as_f64().unwrap() - i as f64 / 4.0).abs() < 1e-12);
        let max_abs = p["closed_loop_max_abs"].as_f64().unwrap();
        assert!(max_abs > 0.5 && max_abs < 1.0, "{max_abs}");
        assert_eq!(p["stable"], serde_json::Value::Bool(true));
    }
    let text = std::fs::read_to_string(&svg).unwrap();
    let _ = std::fs::remove_file(&svg);
    assert!(text.starts_with("<svg"));
    // 5 alphas x (3 full-loop + 2 paper eigenvalues) markers.
    assert!(text.matches("<circle").count() >= 25);
}

#[test]
fn stability_table_and_bad_arguments() {
    let out = depthpilot(&["stability"]);
    assert!(out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert_eq!(stdout.lines().count(), 22, "{stdout}");
    assert!(stdout.lines().nth(1).unwrap().starts_with("0.000"));

    let out = depthpilot(&["stability", "--tc=-1"]);
    assert_eq!(out.status.code(), Some(2));
    assert!(String::from_utf8_lossy(&out.stderr).contains("control period"));
    let out = depthpilot(&["stability", "--m", "90"]);
    assert_eq!(out.status.code(), Some(2));
}

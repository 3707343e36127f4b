//! README is what a newcomer types: every `depthpilot ...` (or `cargo run --release -- ...`)
//! command it shows is one the binary accepts, and its TOML config example loads. A command is
//! checked by appending `--help`, so clap parses every argument before it and nothing runs.

mod common;

use common::{depthpilot, workspace};
use depthpilot::params::file::{parse_config, startup_store};

/// README's placeholders, as a user fills them in.
const PLACEHOLDERS: [(&str, &str); 2] =
    [("ADDR", "tcp:127.0.0.1:5760"), ("QGC_HOST", "192.168.2.1")];

fn readme() -> String {
    std::fs::read_to_string(workspace().join("README.md")).expect("README.md")
}

/// (fenced blocks as (info string, body), the text outside them).
fn split_fences(text: &str) -> (Vec<(String, String)>, String) {
    let (mut blocks, mut prose) = (Vec::new(), String::new());
    let mut open: Option<(String, String)> = None;
    for line in text.lines() {
        match (line.trim_start().strip_prefix("```"), open.take()) {
            (Some(info), None) => open = Some((info.trim().to_string(), String::new())),
            (Some(_), Some(block)) => blocks.push(block),
            (None, Some((info, mut body))) => {
                body.push_str(line);
                body.push('\n');
                open = Some((info, body));
            }
            (None, None) => {
                prose.push_str(line);
                prose.push('\n');
            }
        }
    }
    (blocks, prose)
}

/// The depthpilot argument lists of a command line, if it is one: `depthpilot ARGS` or
/// `cargo run --release [-- ARGS]`; a trailing `...` and `[ ]` around optional parts dropped.
fn depthpilot_args(line: &str) -> Option<Vec<String>> {
    let line = line.split(" #").next().unwrap_or_default();
    let mut words: Vec<String> = line
        .split_whitespace()
        .map(|w| w.trim_matches(|c| c == '[' || c == ']').to_string())
        .filter(|w| w != "...")
        .collect();
    let skip = match words.first().map(String::as_str) {
        Some("depthpilot") => 1,
        Some("cargo") if words.get(1).map(String::as_str) == Some("run") => words
            .iter()
            .position(|w| w == "--")
            .map_or(words.len(), |i| i + 1),
        _ => return None,
    };
    words.drain(..skip);
    for w in &mut words {
        for (name, value) in PLACEHOLDERS {
            *w = w.replace(name, value);
        }
    }
    Some(words)
}

/// Every command line README shows: lines of its shell blocks and its code spans.
fn commands(text: &str) -> Vec<(String, Vec<String>)> {
    let (blocks, prose) = split_fences(text);
    let block_lines = blocks
        .iter()
        .filter(|(info, _)| info == "sh")
        .flat_map(|(_, body)| body.lines().map(str::to_string).collect::<Vec<_>>());
    let spans = prose
        .split('`')
        .skip(1)
        .step_by(2)
        .map(|s| s.split_whitespace().collect::<Vec<_>>().join(" "));
    block_lines
        .chain(spans)
        .filter_map(|line| depthpilot_args(&line).map(|args| (line, args)))
        .collect()
}

#[test]
fn every_command_readme_shows_is_accepted() {
    let found = commands(&readme());
    assert!(found.len() >= 10, "README's commands: {found:?}");
    for (line, mut args) in found {
        args.push("--help".into());
        let args: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = depthpilot(&args);
        assert!(
            out.status.success(),
            "README shows `{line}`, which depthpilot refuses:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
}

#[test]
fn a_command_the_binary_refuses_is_caught() {
    // The check itself: run's flags without `run` are refused, and so would README be.
    let text = "Another machine: `cargo run --release -- --gcs udpout:QGC_HOST:14550`.";
    let (line, mut args) = commands(text).pop().expect("one command");
    args.push("--help".into());
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    assert!(!depthpilot(&args).status.success(), "`{line}` parses");
}

#[test]
fn the_config_example_loads() {
    let (blocks, _) = split_fences(&readme());
    let tomls: Vec<&String> = blocks
        .iter()
        .filter(|(info, _)| info == "toml")
        .map(|(_, body)| body)
        .collect();
    assert_eq!(tomls.len(), 1, "README has one TOML example");
    let config = parse_config(tomls[0], "README.md", &[]).expect("README's config parses");
    assert!(config.params.len() >= 10, "{:?}", config.params);
    startup_store(&config.params, None, &[]).expect("README's config is accepted");
}

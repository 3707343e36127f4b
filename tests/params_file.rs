//! Persistence (atomic state file), the config file and `--param` parsing.

use std::path::PathBuf;

use depthpilot::params::file::{
    load_state, parse_config, parse_param_arg, save_state, startup_store, state_text, write_atomic,
    ConfigError,
};
use depthpilot::params::{ParamError, ParamId, ParamStore, Source};

/// A fresh directory per test under the target dir (deterministic, no temp-dir crate needed).
fn scratch(name: &str) -> PathBuf {
    let dir = PathBuf::from(env!("CARGO_TARGET_TMPDIR")).join(format!("params_file_{name}"));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    dir
}

fn gcs_set(store: &mut ParamStore, id: ParamId, v: f64) {
    store.set_id(id, v, Source::Gcs).unwrap();
}

#[test]
fn persistence_round_trip_keeps_exact_values() {
    let dir = scratch("round_trip");
    let path = dir.join("params.toml");
    let mut a = ParamStore::new();
    gcs_set(&mut a, ParamId::MPC_P, 120.0);
    gcs_set(&mut a, ParamId::MPC_TC, 0.1);
    gcs_set(&mut a, ParamId::MPC_E1, 0.0123);
    gcs_set(&mut a, ParamId::FS_GCS_ENABLE, 4.0);
    // An API/config write is not persisted.
    let stored_rev = a.stored_revision();
    a.set("MPC_ALPHA", 0.25).unwrap();
    assert_eq!(a.stored_revision(), stored_rev);
    // A ground-station write of the current value is persisted although the value is unchanged.
    let rev = a.revision();
    let alpha_mode = a.value(ParamId::MPC_ALPHA_MODE);
    gcs_set(&mut a, ParamId::MPC_ALPHA_MODE, alpha_mode);
    assert_eq!(a.revision(), rev);
    assert_eq!(a.stored_revision(), stored_rev + 1);
    save_state(&a, &path).unwrap();

    let mut b = ParamStore::new();
    let warnings = load_state(&mut b, &path);
    assert!(warnings.is_empty(), "{warnings:?}");
    for id in [
        ParamId::MPC_P,
        ParamId::MPC_TC,
        ParamId::MPC_E1,
        ParamId::FS_GCS_ENABLE,
    ] {
        assert_eq!(
            b.value(id).to_bits(),
            a.value(id).to_bits(),
            "{}",
            id.name()
        );
        assert_eq!(b.source(id), Source::State);
    }
    assert_eq!(
        b.get("MPC_ALPHA"),
        ParamStore::new().get("MPC_ALPHA"),
        "not persisted"
    );
    assert_eq!(b.source(ParamId::MPC_ALPHA_MODE), Source::State);
    // Saving again gives the same bytes (stable order and formatting).
    assert_eq!(state_text(&b), state_text(&a));
    // No temporary file is left behind.
    let names: Vec<_> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().file_name())
        .collect();
    assert_eq!(names.len(), 1, "{names:?}");
}

#[test]
fn a_missing_state_file_is_a_silent_fresh_start() {
    let dir = scratch("missing");
    let mut s = ParamStore::new();
    assert!(load_state(&mut s, &dir.join("none.toml")).is_empty());
    assert_eq!(s.snapshot(), ParamStore::new().snapshot());
}

#[test]
fn torn_or_garbage_state_files_fall_back_to_defaults_with_a_warning() {
    let dir = scratch("torn");
    let path = dir.join("params.toml");
    let mut a = ParamStore::new();
    gcs_set(&mut a, ParamId::MPC_P, 120.0);
    gcs_set(&mut a, ParamId::DP_MAX_DEPTH, 42.0);
    let good = state_text(&a);

    let mut variants: Vec<Vec<u8>> = Vec::new();
    // Every truncation point: a torn write.
    for cut in 0..good.len() - 1 {
        variants.push(good.as_bytes()[..cut].to_vec());
    }
    // A changed digit with a still-valid layout: the checksum catches it.
    variants.push(good.replace("120", "121").into_bytes());
    variants.push(vec![0xff, 0xfe, 0x00, 0x41, 0x3d]);
    variants.push(b"MPC_P = [1, 2".to_vec());
    for bytes in variants {
        std::fs::write(&path, &bytes).unwrap();
        let mut s = ParamStore::new();
        let warnings = load_state(&mut s, &path);
        let text = String::from_utf8_lossy(&bytes);
        assert!(!warnings.is_empty(), "no warning for {text:?}");
        assert_eq!(s.snapshot(), ParamStore::new().snapshot(), "{text:?}");
    }
}

#[test]
fn bad_entries_in_a_valid_state_file_are_skipped_one_by_one() {
    let dir = scratch("bad_entries");
    let path = dir.join("params.toml");
    // Build a file with a correct checksum around hand-made content.
    let mut store = ParamStore::new();
    gcs_set(&mut store, ParamId::MPC_P, 100.0);
    let text = state_text(&store);
    let body_end = text.rfind("# checksum").unwrap();
    let body = format!(
        "{}NOT_A_PARAM = 3\nMPC_U_MAX = 9999.0\nMPC_ALPHA = \"x\"\n",
        &text[..body_end]
    );
    // Recompute the checksum the way the writer does (FNV-1a 64 of the body).
    let mut h: u64 = 0xcbf2_9ce4_8422_2325;
    for b in body.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0100_0000_01b3);
    }
    std::fs::write(&path, format!("{body}# checksum fnv1a64 {h:016x}\n")).unwrap();
    let mut s = ParamStore::new();
    let warnings = load_state(&mut s, &path);
    assert_eq!(warnings.len(), 3, "{warnings:?}");
    assert!(warnings.iter().any(|w| w.contains("NOT_A_PARAM")));
    assert!(warnings.iter().any(|w| w.contains("MPC_U_MAX")));
    assert!(warnings.iter().any(|w| w.contains("MPC_ALPHA")));
    assert_eq!(s.get("MPC_P"), Some(100.0));
    assert_eq!(s.get("MPC_U_MAX"), Some(32.0));
}

#[test]
fn atomic_write_replaces_and_creates_directories() {
    let dir = scratch("atomic");
    let path = dir.join("sub/dir/state.toml");
    write_atomic(&path, b"old").unwrap();
    write_atomic(&path, b"new").unwrap();
    assert_eq!(std::fs::read(&path).unwrap(), b"new");
    assert!(
        write_atomic(&dir, b"x").is_err(),
        "a directory cannot be replaced by a file"
    );
}

#[test]
fn config_accepts_flat_keys_and_a_params_table() {
    let text = r#"
vehicle = "udpin:0.0.0.0:14551"
MPC_P = 60
MPC_TC = 0.2
MPC_ENVELOPE = false

[params]
REF_LOOKAHEAD_N = 30
MPC_E2 = 1
"#;
    let cfg = parse_config(text, "test.toml", &["vehicle"]).unwrap();
    assert_eq!(
        cfg.rest.get("vehicle").and_then(|v| v.as_str()),
        Some("udpin:0.0.0.0:14551")
    );
    let (store, warnings) = startup_store(&cfg.params, None, &[]).unwrap();
    assert!(warnings.is_empty());
    let p = store.snapshot();
    assert_eq!(p.mpc_p, 60);
    assert_eq!(p.mpc_tc, f64::from(0.2f32));
    assert!(!p.mpc_envelope);
    assert_eq!(p.ref_lookahead_n, 30);
    assert_eq!(p.mpc_e2, 1.0);
    assert_eq!(store.source(ParamId::MPC_P), Source::Config);
}

#[test]
fn config_errors_are_specific_one_liners() {
    type Check = fn(&ConfigError) -> bool;
    let cases: [(&str, Check, &str); 5] = [
        (
            "MPC_Q = 3",
            |e| matches!(e, ConfigError::UnknownKey { .. }),
            "MPC_Q",
        ),
        (
            "mpc_p = 3",
            |e| {
                matches!(
                    e,
                    ConfigError::UnknownKey {
                        suggestion: Some("MPC_P"),
                        ..
                    }
                )
            },
            "did you mean MPC_P",
        ),
        (
            "[params]\nFOO = 1",
            |e| matches!(e, ConfigError::UnknownKey { .. }),
            "params.FOO",
        ),
        (
            "MPC_P = \"80\"",
            |e| matches!(e, ConfigError::NotANumber { .. }),
            "MPC_P",
        ),
        (
            "MPC_P = 1\n[params]\nMPC_P = 2",
            |e| matches!(e, ConfigError::Duplicate("MPC_P")),
            "twice",
        ),
    ];
    for (text, check, needle) in cases {
        let err = parse_config(text, "c.toml", &[]).unwrap_err();
        let msg = err.to_string();
        assert!(check(&err), "{text:?}: {err:?}");
        assert!(msg.contains(needle) && !msg.contains('\n'), "{msg}");
    }
    let err = parse_config("MPC_P = = 3", "c.toml", &[]).unwrap_err();
    assert!(matches!(err, ConfigError::Syntax { .. }) && !err.to_string().contains('\n'));

    // Range is checked when applied.
    let cfg = parse_config("MPC_P = 1000", "c.toml", &[]).unwrap();
    let err = startup_store(&cfg.params, None, &[]).unwrap_err();
    assert!(matches!(
        err,
        ConfigError::Refused {
            origin: "config",
            source: ParamError::OutOfRange { .. }
        }
    ));
}

#[test]
fn param_arguments_parse_with_typed_errors() {
    assert_eq!(parse_param_arg("MPC_P=60").unwrap(), (ParamId::MPC_P, 60.0));
    assert_eq!(
        parse_param_arg("MPC_TC = 0.2").unwrap(),
        (ParamId::MPC_TC, 0.2)
    );
    assert!(matches!(
        parse_param_arg("MPC_P"),
        Err(ConfigError::MissingEquals(_))
    ));
    assert!(matches!(
        parse_param_arg("mpc_p=3"),
        Err(ConfigError::UnknownParam {
            suggestion: Some("MPC_P"),
            ..
        })
    ));
    assert!(matches!(
        parse_param_arg("MPC_P=eighty"),
        Err(ConfigError::BadNumber { .. })
    ));
    // NaN parses as a number and is refused by the table when applied.
    let nan = parse_param_arg("MPC_TC=NaN").unwrap();
    let err = startup_store(&[], None, &[nan]).unwrap_err();
    assert!(matches!(
        err,
        ConfigError::Refused {
            origin: "--param",
            source: ParamError::NotFinite { .. }
        }
    ));
    let err = startup_store(&[], None, &[(ParamId::MPC_M, 90.0)]).unwrap_err();
    assert!(err.to_string().starts_with("--param: MPC_M"), "{err}");
}

#[test]
fn precedence_is_defaults_config_state_then_command_line() {
    let dir = scratch("precedence");
    let path = dir.join("params.toml");
    let mut earlier = ParamStore::new();
    gcs_set(&mut earlier, ParamId::MPC_P, 100.0);
    gcs_set(&mut earlier, ParamId::MPC_M, 10.0);
    save_state(&earlier, &path).unwrap();

    let config = [
        (ParamId::MPC_P, 60.0),
        (ParamId::MPC_ALPHA, 0.5),
        (ParamId::MPC_M, 6.0),
    ];
    let cli = [(ParamId::MPC_M, 12.0)];
    let (store, warnings) = startup_store(&config, Some(&path), &cli).unwrap();
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(store.get("MPC_P"), Some(100.0)); // state beats config
    assert_eq!(store.source(ParamId::MPC_P), Source::State);
    assert_eq!(store.get("MPC_ALPHA"), Some(0.5)); // config beats default
    assert_eq!(store.get("MPC_M"), Some(12.0)); // --param beats state
    assert_eq!(store.source(ParamId::MPC_M), Source::CommandLine);
    // --param is not persisted: the stored MPC_M stays the ground station's 10.
    let stored: Vec<_> = store.stored_entries().collect();
    assert!(stored.contains(&(ParamId::MPC_M, 10.0)), "{stored:?}");
}

#[test]
fn state_entries_that_break_a_rule_together_with_config_are_resolved_in_order() {
    // The state file raises both E1 and E2; applied one by one E1 would first clash with the
    // default E2, so the loader must retry them together.
    let dir = scratch("rules");
    let path = dir.join("params.toml");
    let mut earlier = ParamStore::new();
    earlier
        .apply_batch(
            &[(ParamId::MPC_E1, 0.8), (ParamId::MPC_E2, 2.0)],
            Source::Gcs,
        )
        .unwrap();
    save_state(&earlier, &path).unwrap();
    let mut s = ParamStore::new();
    let warnings = load_state(&mut s, &path);
    assert!(warnings.is_empty(), "{warnings:?}");
    assert_eq!(s.get("MPC_E1"), Some(f64::from(0.8f32)));
    assert_eq!(s.get("MPC_E2"), Some(2.0));
}

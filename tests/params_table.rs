//! The parameter table, the store's validation and the generated table in docs/parameters.md.

use proptest::prelude::*;

use depthpilot::params::{
    self, find, markdown_table, validate, ParamError, ParamId, ParamKind, ParamStore, Source,
    PARAM_COUNT, TABLE,
};

#[test]
fn contract_names_exist_with_their_defaults() {
    let store = ParamStore::new();
    let expect = [
        ("MPC_P", 80.0),
        // Chosen by `experiment fair` (README, "Fair evaluation"), not the paper's 6 Hz / m 8 /
        // alpha 1.
        ("MPC_M", 20.0),
        ("MPC_TC", f64::from(0.02f32)),
        ("MPC_ALPHA_MODE", 0.0),
        ("MPC_ALPHA", f64::from(0.05f32)),
        ("MPC_E1", f64::from(0.05f32)),
        ("MPC_E2", 0.5),
        ("REF_LOOKAHEAD_N", 0.0),
        ("REF_PREVIEW", 1.0),
        ("REF_VSPEED", 0.0),
        ("MDL_MZ", f64::from(135.0727f32)),
        ("MDL_F", f64::from(214.9528f32)),
        ("MDL_FQ", f64::from(41.8985f32)),
        ("THR_GAIN", 0.5),
        ("SYSID_THISMAV", 1.0),
        ("SYSID_MYGCS", 255.0),
    ];
    for (name, v) in expect {
        assert_eq!(store.get(name), Some(v), "{name}");
    }
    for name in [
        "MPC_U_MAX",
        "MPC_DU_MAX",
        "DP_MAX_DEPTH",
        "FS_GCS_ENABLE",
        "FS_GCS_TIMEOUT",
        "FS_DEPTH_TIMEOUT",
        "EST_MODE",
        "REF_N_ADAPT",
        "DEPTH_SOURCE",
        "THR_FMAX",
        "THR_DEADBAND",
        "PILOT_SPEED",
        "MPC_ENVELOPE",
    ] {
        assert!(find(name).is_some(), "{name} missing");
    }
}

#[test]
fn every_declaration_is_well_formed() {
    assert_eq!(TABLE.len(), PARAM_COUNT);
    for (i, d) in TABLE.iter().enumerate() {
        assert!(
            !d.name.is_empty() && d.name.len() <= 16,
            "{} too long",
            d.name
        );
        assert!(
            d.name
                .bytes()
                .all(|b| b.is_ascii_uppercase() || b.is_ascii_digit() || b == b'_'),
            "{}",
            d.name
        );
        assert!(d.min <= d.max, "{}", d.name);
        // The default itself must pass validation unchanged (after f32 rounding).
        let id = ParamId::from_index(i).unwrap();
        assert_eq!(id.index(), i);
        assert_eq!(id.name(), d.name);
        let stored = validate(id, d.default).unwrap_or_else(|e| panic!("{e}"));
        if d.kind == ParamKind::Int32 {
            assert_eq!(stored, d.default);
            assert_eq!(d.min.fract(), 0.0);
            assert_eq!(d.max.fract(), 0.0);
        }
        assert!(!d.description.is_empty() && !d.description.contains('\n'));
        assert_eq!(find(d.name), Some(id), "duplicate name {}", d.name);
    }
}

#[test]
fn refusals_keep_the_old_value_and_name_the_reason() {
    let mut s = ParamStore::new();
    let before = s.clone().snapshot();
    let rev = s.revision();
    type Check = fn(&ParamError) -> bool;
    let cases: [(&str, f64, Check); 7] = [
        ("MPC_P", f64::NAN, |e| {
            matches!(e, ParamError::NotFinite { .. })
        }),
        ("MPC_TC", f64::INFINITY, |e| {
            matches!(e, ParamError::NotFinite { .. })
        }),
        ("MPC_P", 80.5, |e| {
            matches!(e, ParamError::NotInteger { .. })
        }),
        (
            "MPC_P",
            401.0,
            |e| matches!(e, ParamError::OutOfRange { max, .. } if *max == 400.0),
        ),
        ("MPC_U_MAX", -1.0, |e| {
            matches!(e, ParamError::OutOfRange { .. })
        }),
        ("MPC_M", 81.0, |e| {
            matches!(e, ParamError::OutOfRange { .. })
        }),
        ("NOPE", 1.0, |e| matches!(e, ParamError::Unknown { .. })),
    ];
    for (name, v, check) in cases {
        let err = s.set(name, v).unwrap_err();
        assert!(check(&err), "{name}={v}: {err:?}");
        assert!(!err.to_string().is_empty());
    }
    // f32 overflow is out of range, not infinity stored.
    assert!(matches!(
        s.set("MDL_MZ", 1e300),
        Err(ParamError::OutOfRange { .. })
    ));
    assert_eq!(s.snapshot(), before);
    assert_eq!(s.revision(), rev);
}

#[test]
fn cross_parameter_rules_are_enforced() {
    let mut s = ParamStore::new();
    s.set("MPC_M", 8.0).unwrap();
    s.set("MPC_P", 10.0).unwrap();
    let err = s.set("MPC_M", 12.0).unwrap_err();
    assert!(
        matches!(err, ParamError::Inconsistent { name: "MPC_M", .. }),
        "{err}"
    );
    assert_eq!(s.get("MPC_M"), Some(8.0));
    assert!(matches!(
        s.set("MPC_P", 7.0),
        Err(ParamError::Inconsistent { .. })
    ));
    assert!(s.set("MPC_E1", 0.5).is_err(), "E1 == E2 must be refused");
    assert!(s.set("MPC_E2", 0.05).is_err());
    // A batch can move both ends at once although each step alone would break the rule.
    s.apply_batch(
        &[(ParamId::MPC_E1, 0.8), (ParamId::MPC_E2, 1.5)],
        Source::Config,
    )
    .unwrap();
    assert_eq!(s.snapshot().mpc_e1, f64::from(0.8f32));
    // A failing batch changes nothing.
    let before = s.snapshot();
    assert!(s
        .apply_batch(
            &[(ParamId::MPC_P, 50.0), (ParamId::MPC_M, 60.0)],
            Source::Config
        )
        .is_err());
    assert_eq!(s.snapshot(), before);
}

#[test]
fn snapshot_is_typed_and_rebuild_generation_counts_structural_changes() {
    let mut s = ParamStore::new();
    let p = s.snapshot();
    assert_eq!(p, params::Params::default());
    assert_eq!(p.mpc_p, 80usize);
    assert!(!p.mpc_alpha_scheduled);
    assert_eq!(p.est_mode, params::EstimatorKind::Kalman);
    assert_eq!(p.sysid_mygcs, 255u8);

    let (revision, rb) = (s.revision(), s.rebuild_generation());
    s.set("MPC_ALPHA", 0.5).unwrap();
    assert_eq!(s.revision(), revision + 1);
    assert_eq!(s.rebuild_generation(), rb, "alpha needs no rebuild");
    s.set("MPC_P", 60.0).unwrap();
    assert_eq!(s.rebuild_generation(), rb + 1);
    // Writing the same value is not a change.
    s.set("MPC_P", 60.0).unwrap();
    assert_eq!(s.revision(), revision + 2);
    s.set("FS_GCS_ENABLE", 4.0).unwrap();
    assert_eq!(
        s.rebuild_generation(),
        rb + 1,
        "a failsafe action shapes no controller"
    );
    s.set("EST_DIST_NOISE", 3.0).unwrap();
    assert_eq!(
        s.rebuild_generation(),
        rb + 2,
        "the Kalman filter is rebuilt"
    );
    let p = s.snapshot();
    assert_eq!(p.mpc_p, 60);
    assert_eq!(p.fs_gcs_enable, params::GcsFailsafeAction::Surface);
    assert_eq!(p.mpc_alpha, 0.5);
}

#[test]
fn real32_values_are_stored_as_the_wire_carries_them() {
    let mut s = ParamStore::new();
    let stored = s.set("MPC_TC", 0.1).unwrap();
    assert_eq!(stored, f64::from(0.1f32));
    assert_eq!(s.snapshot().mpc_tc, f64::from(0.1f32));
    // The declared limits themselves are accepted even when not representable in f32.
    for d in TABLE.iter() {
        let id = find(d.name).unwrap();
        assert!(validate(id, d.min).is_ok(), "{} min", d.name);
        assert!(validate(id, d.max).is_ok(), "{} max", d.name);
    }
}

const BEGIN: &str = "<!-- params:begin -->";
const END: &str = "<!-- params:end -->";

/// The generated parameter reference.
fn readme_path() -> std::path::PathBuf {
    std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("docs/parameters.md")
}

/// The section between the markers, if present.
fn readme_section(readme: &str) -> Option<&str> {
    let start = readme.find(BEGIN)? + BEGIN.len();
    let end = readme[start..].find(END)? + start;
    Some(readme[start..end].trim_matches('\n'))
}

#[test]
fn markdown_table_lists_every_parameter() {
    let t = markdown_table();
    assert_eq!(t.lines().count(), PARAM_COUNT + 2);
    for d in TABLE.iter() {
        assert!(t.contains(&format!("| `{}` |", d.name)), "{}", d.name);
    }
    assert!(t.contains("| `MPC_TC` | mpc | REAL32 | 0.02 | 0.02 .. 2 | s |"));
}

#[test]
fn docs_hold_the_generated_parameter_table() {
    let table = markdown_table();
    let readme = std::fs::read_to_string(readme_path()).expect("docs/parameters.md");
    let section = readme_section(&readme);
    if section != Some(table.trim_end_matches('\n')) {
        println!("{BEGIN}\n{table}{END}");
        panic!(
            "docs/parameters.md parameter table is missing or stale; paste the table printed above \
             between the markers, or run: cargo test --test params_table -- --ignored regenerate"
        );
    }
}

/// Rewrites docs/parameters.md between the markers (appends the table if there are none).
#[test]
#[ignore]
fn regenerate_docs_param_table() {
    let table = markdown_table();
    let path = readme_path();
    let readme = std::fs::read_to_string(&path).expect("docs/parameters.md");
    let new = match (readme.find(BEGIN), readme.find(END)) {
        (Some(b), Some(e)) if b < e => format!("{}{BEGIN}\n{table}{}", &readme[..b], &readme[e..]),
        _ => format!(
            "{}\n# Parameters\n\nGenerated from `src/params/table.rs` (the one table); the MAVLink \
             parameter service, the `--config` TOML file and `--param NAME=VALUE` use the same \
             names, types and ranges.\n\n{BEGIN}\n{table}{END}\n",
            readme.trim_end_matches('\n').to_string() + "\n"
        ),
    };
    depthpilot::params::file::write_atomic(&path, new.as_bytes()).unwrap();
    println!("{table}");
}

proptest! {
    // Fixed seed: the same cases every run.
    #![proptest_config(ProptestConfig {
        cases: 512,
        rng_seed: proptest::test_runner::RngSeed::Fixed(0x5eed_0004),
        failure_persistence: None,
        ..ProptestConfig::default()
    })]
    /// Any value for any parameter: either stored in range (and in wire precision), or refused
    /// with the store unchanged.
    #[test]
    fn any_write_is_stored_in_range_or_refused_unchanged(
        index in 0..PARAM_COUNT,
        value in prop_oneof![
            proptest::num::f64::ANY,
            -2000.0f64..2000.0,
            (-500i32..2500).prop_map(f64::from),
        ],
    ) {
        let id = ParamId::from_index(index).unwrap();
        let mut s = ParamStore::new();
        let before = s.snapshot();
        match s.set_id(id, value, Source::Gcs) {
            Ok(stored) => {
                let d = id.def();
                prop_assert!(stored >= f64::from(d.min as f32) && stored <= f64::from(d.max as f32));
                prop_assert_eq!(s.value(id), stored);
                prop_assert_eq!(f64::from(stored as f32), stored);
            }
            Err(_) => prop_assert_eq!(s.snapshot(), before),
        }
    }
}

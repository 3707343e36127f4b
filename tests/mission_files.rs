//! Mission items, validation refusal codes, the two file formats and the shipped paper profiles.

#![allow(deprecated)] // the legacy float MISSION_ITEM is part of the protocol

use std::path::PathBuf;

use depthpilot::mission::item::{cmd, frame, SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT};
use depthpilot::mission::paper::{self, shipped_missions};
use depthpilot::mission::{
    load_mission_file, mission_to_string, parse_mission, parse_plan, parse_wpl, plan_to_string,
    save_mission_file, validate_item, wpl_to_string, Mission, MissionFileError, MissionFormat,
    MissionItem, MissionLimits, MissionProfile,
};
use mavlink::dialects::ardupilotmega::{MavMissionResult as R, MavMissionType};
use proptest::prelude::*;

fn limits() -> MissionLimits {
    MissionLimits {
        max_depth: 10.0,
        max_vspeed: 5.0,
    }
}

fn at(seq: u16, item: MissionItem) -> MissionItem {
    MissionItem { seq, ..item }
}

/// Equality that treats NaN == NaN and allows the last-bit float differences of a text round trip.
fn same_item(a: &MissionItem, b: &MissionItem) -> bool {
    let close = |x: f64, y: f64| {
        (x.is_nan() && y.is_nan())
            || x == y
            || (x - y).abs() <= 1e-15 * x.abs().max(y.abs()) + 1e-300
    };
    a.seq == b.seq
        && a.frame == b.frame
        && a.command == b.command
        && a.current == b.current
        && a.autocontinue == b.autocontinue
        && a.x == b.x
        && a.y == b.y
        && close(a.param1, b.param1)
        && close(a.param2, b.param2)
        && close(a.param3, b.param3)
        && close(a.param4, b.param4)
        && close(a.z, b.z)
}

fn assert_same_mission(a: &[MissionItem], b: &[MissionItem]) {
    assert_eq!(a.len(), b.len(), "item counts differ");
    for (x, y) in a.iter().zip(b) {
        assert!(same_item(x, y), "items differ:\n{x:?}\n{y:?}");
    }
}

fn refusal_of(item: MissionItem) -> R {
    validate_item(&item, &limits())
        .expect_err("item should be refused")
        .result
}

#[test]
fn every_refusal_code_for_bad_items() {
    let wp = |depth: f64, hold: f64| MissionItem::waypoint(1, depth, hold);
    // Commands.
    let takeoff = MissionItem {
        command: 22,
        ..wp(1.0, 0.0)
    };
    assert_eq!(refusal_of(takeoff), R::MAV_MISSION_UNSUPPORTED);
    let unknown = MissionItem {
        command: 60_000,
        ..wp(1.0, 0.0)
    };
    assert_eq!(refusal_of(unknown), R::MAV_MISSION_UNSUPPORTED);
    // Frames: absolute (MSL), local and unknown frames are refused for depth items.
    for f in [
        frame::GLOBAL,
        frame::GLOBAL_INT,
        frame::LOCAL_NED,
        frame::GLOBAL_TERRAIN_ALT,
        99,
    ] {
        let item = MissionItem {
            frame: f,
            ..wp(1.0, 0.0)
        };
        assert_eq!(
            refusal_of(item),
            R::MAV_MISSION_UNSUPPORTED_FRAME,
            "frame {f}"
        );
    }
    // Depth (z = param7): above the surface, NaN, infinite, deeper than the limit.
    for z in [0.5, f64::NAN, f64::NEG_INFINITY, -10.01] {
        let item = MissionItem { z, ..wp(1.0, 0.0) };
        assert_eq!(refusal_of(item), R::MAV_MISSION_INVALID_PARAM7, "z {z}");
    }
    let loiter = MissionItem {
        command: cmd::NAV_LOITER_TIME,
        ..wp(11.0, 5.0)
    };
    assert_eq!(refusal_of(loiter), R::MAV_MISSION_INVALID_PARAM7);
    // Hold / delay (param1).
    for hold in [f64::NAN, -1.0, f64::INFINITY, 1e9] {
        assert_eq!(
            refusal_of(wp(1.0, hold)),
            R::MAV_MISSION_INVALID_PARAM1,
            "hold {hold}"
        );
    }
    let delay = MissionItem {
        command: cmd::NAV_DELAY,
        frame: frame::MISSION,
        param1: -1.0,
        ..wp(0.0, 0.0)
    };
    assert_eq!(refusal_of(delay), R::MAV_MISSION_INVALID_PARAM1);
    // DO_CHANGE_SPEED: speed type (param1) and speed (param2).
    assert_eq!(
        refusal_of(MissionItem::change_speed(1, 5.0, 0.1)),
        R::MAV_MISSION_INVALID_PARAM1
    );
    assert_eq!(
        refusal_of(MissionItem::change_speed(1, f64::NAN, 0.1)),
        R::MAV_MISSION_INVALID_PARAM1
    );
    for v in [f64::NAN, -3.0, -0.5, 5.5, f64::INFINITY] {
        let item = MissionItem::change_speed(1, SPEED_TYPE_CLIMB, v);
        assert_eq!(refusal_of(item), R::MAV_MISSION_INVALID_PARAM2, "speed {v}");
    }
    // Sequence numbers must match positions.
    let items = vec![MissionItem::home(), MissionItem::waypoint(2, 1.0, 0.0)];
    assert_eq!(
        Mission::new(items, &limits()).unwrap_err().result,
        R::MAV_MISSION_INVALID_SEQUENCE
    );
    // A refusal names the item and says why in one line.
    let items = vec![
        MissionItem::home(),
        MissionItem::waypoint(1, 1.0, 0.0),
        MissionItem::waypoint(2, 12.0, 0.0),
    ];
    let refusal = Mission::new(items, &limits()).unwrap_err();
    assert_eq!(
        (refusal.seq, refusal.result),
        (2, R::MAV_MISSION_INVALID_PARAM7)
    );
    assert!(refusal.to_string().contains("DP_MAX_DEPTH"), "{refusal}");
    assert!(!refusal.to_string().contains('\n'));
}

#[test]
fn accepted_items_include_what_ground_stations_send() {
    // QGC's home: frame GLOBAL with an MSL altitude; never executed, so accepted.
    let home = MissionItem {
        z: 488.0,
        x: 473_977_418,
        y: 85_455_938,
        ..MissionItem::home()
    };
    validate_item(&home, &limits()).unwrap();
    // QGC waypoint: yaw NaN, frame 3 or the INT variant 6, depth at the limit, surface.
    for (f, depth) in [
        (frame::GLOBAL_RELATIVE_ALT, 10.0),
        (frame::GLOBAL_RELATIVE_ALT_INT, 0.0),
    ] {
        let wp = MissionItem {
            frame: f,
            param4: f64::NAN,
            ..MissionItem::waypoint(1, depth, 3.0)
        };
        validate_item(&wp, &limits()).unwrap();
    }
    // Horizontal speed changes are accepted and ignored; -1 and -2 are sentinels.
    for (kind, v) in [
        (1.0, 2.0),
        (0.0, 1.0),
        (SPEED_TYPE_CLIMB, -1.0),
        (SPEED_TYPE_DESCENT, -2.0),
        (SPEED_TYPE_DESCENT, 0.0),
    ] {
        validate_item(&MissionItem::change_speed(1, kind, v), &limits()).unwrap();
    }
    // RTL and LAND with whatever frame/position QGC gives them.
    for c in [cmd::NAV_RETURN_TO_LAUNCH, cmd::NAV_LAND] {
        let item = MissionItem {
            command: c,
            z: 50.0,
            frame: frame::MISSION,
            ..MissionItem::waypoint(1, 0.0, 0.0)
        };
        validate_item(&item, &limits()).unwrap();
    }
}

#[test]
fn mavlink_conversions_are_lossless_for_int_and_scale_legacy_xy() {
    let item = MissionItem {
        x: -353_632_610,
        y: 1_491_652_300,
        param4: f64::NAN,
        current: true,
        ..MissionItem::waypoint(3, 1.25, 2.5)
    };
    let int = item.to_mavlink_int((255, 190), MavMissionType::MAV_MISSION_TYPE_MISSION);
    assert_eq!((int.target_system, int.target_component), (255, 190));
    assert!(same_item(&MissionItem::from_mavlink_int(&int), &item));
    let float = item.to_mavlink_float((255, 190), MavMissionType::MAV_MISSION_TYPE_MISSION);
    assert!((f64::from(float.x) - -35.363261).abs() < 1e-5);
    let back = MissionItem::from_mavlink_float(&float).unwrap();
    // f32 degrees carry ~7 digits: within a metre or so.
    assert!((back.x - item.x).abs() < 100 && (back.y - item.y).abs() < 100);
    let mut bad = float;
    bad.x = f32::NAN;
    assert_eq!(
        MissionItem::from_mavlink_float(&bad),
        Err(R::MAV_MISSION_INVALID_PARAM5_X)
    );
    bad.x = 0.0;
    bad.y = 1e30;
    assert_eq!(
        MissionItem::from_mavlink_float(&bad),
        Err(R::MAV_MISSION_INVALID_PARAM6_Y)
    );
}

fn sample_mission() -> Mission {
    let items = vec![
        MissionItem {
            x: 473_977_418,
            y: 85_455_938,
            z: 488.25,
            current: true,
            ..MissionItem::home()
        },
        MissionItem::change_speed(1, SPEED_TYPE_DESCENT, 0.123_456_789),
        MissionItem {
            x: 473_977_000,
            y: -85_455_001,
            param4: f64::NAN,
            ..MissionItem::waypoint(2, 1.5, 10.0)
        },
        MissionItem {
            command: cmd::NAV_LOITER_TIME,
            frame: frame::GLOBAL_RELATIVE_ALT_INT,
            autocontinue: false,
            ..MissionItem::waypoint(3, 2.0, 0.1)
        },
        MissionItem {
            command: cmd::NAV_DELAY,
            frame: frame::MISSION,
            x: 7,
            y: -3,
            param2: -1.0,
            ..MissionItem::waypoint(4, 0.0, 4.0)
        },
        at(5, MissionItem::change_speed(5, SPEED_TYPE_CLIMB, -2.0)),
        MissionItem {
            command: cmd::NAV_LAND,
            ..MissionItem::waypoint(6, 0.0, 0.0)
        },
        MissionItem {
            command: cmd::NAV_RETURN_TO_LAUNCH,
            frame: frame::MISSION,
            ..MissionItem::waypoint(7, 0.0, 0.0)
        },
    ];
    Mission::new(items, &limits()).unwrap()
}

#[test]
fn plan_round_trip_keeps_every_field() {
    let m = sample_mission();
    let text = plan_to_string(m.items());
    let back = parse_plan(&text).unwrap();
    // .plan has no `current` flag: home's is lost, nothing else.
    let mut expected = m.items().to_vec();
    expected[0].current = false;
    assert_same_mission(&expected, &back);
    // NaN becomes null, as QGC writes it.
    assert!(text.contains("null"));
    let m2 = parse_mission(&text, &limits()).unwrap();
    assert_eq!(plan_to_string(m2.items()), text, "printing is stable");
}

#[test]
fn wpl_round_trip_keeps_every_field() {
    let m = sample_mission();
    let text = wpl_to_string(m.items());
    assert!(text.starts_with("QGC WPL 110\n0\t1\t0\t16\t"), "{text}");
    let back = parse_wpl(&text).unwrap();
    assert_same_mission(m.items(), &back);
    assert_eq!(
        wpl_to_string(parse_mission(&text, &limits()).unwrap().items()),
        text
    );
}

#[test]
fn empty_mission_round_trips_in_both_formats() {
    let empty = Mission::empty();
    for fmt in [MissionFormat::Plan, MissionFormat::Wpl] {
        let text = mission_to_string(&empty, fmt);
        let back = parse_mission(&text, &limits()).unwrap();
        // The plan always has a home position; WPL can be empty.
        assert!(back.len() <= 1, "{fmt:?}: {}", back.len());
    }
}

#[test]
fn reads_files_written_by_qgc_and_mavproxy() {
    let qgc = r#"{
        "fileType": "Plan", "groundStation": "QGroundControl", "version": 1,
        "geoFence": {"circles": [], "polygons": [], "version": 2},
        "rallyPoints": {"points": [], "version": 2},
        "mission": {
            "cruiseSpeed": 15, "firmwareType": 3, "hoverSpeed": 5, "vehicleType": 12, "version": 2,
            "globalPlanAltitudeMode": 1,
            "plannedHomePosition": [47.3977418, 8.5455938, 488.1],
            "items": [
                {"AMSLAltAboveTerrain": null, "Altitude": -2, "AltitudeMode": 1, "autoContinue": true,
                 "command": 16, "doJumpId": 1, "frame": 3, "params": [5, 0, 0, null, 47.3978, 8.5456, -2],
                 "type": "SimpleItem"},
                {"autoContinue": true, "command": 178, "doJumpId": 2, "frame": 2,
                 "params": [3, 0.2, -1, 0, 0, 0, 0], "type": "SimpleItem"},
                {"autoContinue": true, "command": 20, "doJumpId": 3, "frame": 2,
                 "params": [0, 0, 0, 0, 0, 0, 0], "type": "SimpleItem"}
            ]
        }
    }"#;
    let m = parse_mission(qgc, &limits()).unwrap();
    assert_eq!(m.len(), 4);
    assert_eq!(m.items()[0].x, 473_977_418);
    assert_eq!(m.items()[1].x, 473_978_000);
    assert_eq!((m.items()[1].z, m.items()[1].param1), (-2.0, 5.0));
    assert!(m.items()[1].param4.is_nan());
    let mavproxy = "QGC WPL 110\n\
        0\t1\t0\t16\t0.000000\t0.000000\t0.000000\t0.000000\t-35.363261\t149.165230\t584.090000\t1\n\
        1\t0\t3\t16\t0.00000000\t0.00000000\t0.00000000\t0.00000000\t-35.36135400\t149.16359300\t-1.500000\t1\n\
        2\t0\t3\t19\t12\t0\t0\tnan\t-35.361354\t149.163593\t-3\t1\n";
    let m = parse_mission(mavproxy, &limits()).unwrap();
    assert_eq!(m.len(), 3);
    assert_eq!(m.items()[1].x, -353_613_540);
    assert_eq!(m.items()[2].command, cmd::NAV_LOITER_TIME);
    assert!(m.items()[2].param4.is_nan());
}

#[test]
fn file_errors_are_typed_one_line_messages() {
    type Check = fn(&MissionFileError) -> bool;
    let cases: Vec<(&str, Check)> = vec![
        ("hello", |e| matches!(e, MissionFileError::UnknownFormat)),
        ("{ not json", |e| matches!(e, MissionFileError::Json(_))),
        (r#"{"fileType": "Fence"}"#, |e| matches!(e, MissionFileError::Plan(_))),
        (r#"{"fileType": "Plan", "mission": {"version": 1}}"#, |e| matches!(e, MissionFileError::Plan(_))),
        (
            r#"{"fileType": "Plan", "mission": {"version": 2, "plannedHomePosition": [0,0,0],
               "items": [{"type": "ComplexItem", "complexItemType": "survey"}]}}"#,
            |e| matches!(e, MissionFileError::Plan(m) if m.contains("ComplexItem")),
        ),
        (
            r#"{"fileType": "Plan", "mission": {"version": 2, "plannedHomePosition": [0,0,0],
               "items": [{"type": "SimpleItem", "command": 16, "frame": 3, "params": [0,0,0,0,0,0]}]}}"#,
            |e| matches!(e, MissionFileError::Plan(m) if m.contains("7 entries")),
        ),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\n", |e| matches!(e, MissionFileError::Wpl { line: 2, .. })),
        ("QGC WPL 110\n1\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n", |e| matches!(e, MissionFileError::Wpl { line: 2, .. })),
        ("QGC WPL 110\n0\t1\t0\t16\tabc\t0\t0\t0\t0\t0\t0\t1\n", |e| matches!(e, MissionFileError::Wpl { line: 2, .. })),
        ("QGC WPL 110\n0\t1\t0\t16\t0\t0\t0\t0\t0\t0\t0\t1\n1\t0\t3\t16\t0\t0\t0\t0\t0\t0\t2\t1\n", |e| {
            matches!(e, MissionFileError::Refused(r) if r.result == R::MAV_MISSION_INVALID_PARAM7 && r.seq == 1)
        }),
    ];
    for (text, check) in cases {
        let err = parse_mission(text, &limits()).unwrap_err();
        assert!(check(&err), "{text:?} gave {err:?}");
        assert!(!err.to_string().contains('\n'), "{err}");
    }
    let missing =
        load_mission_file(std::path::Path::new("/nonexistent/x.plan"), &limits()).unwrap_err();
    assert!(
        matches!(missing, MissionFileError::Io { .. })
            && missing.to_string().contains("/nonexistent/x.plan")
    );
}

#[test]
fn save_is_atomic_and_follows_the_extension() {
    let dir = std::env::temp_dir().join(format!("depthpilot-mission-save-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let m = sample_mission();
    for name in ["a.plan", "a.waypoints"] {
        let path = dir.join(name);
        save_mission_file(&path, &m).unwrap();
        assert!(!dir.join(format!("{name}.tmp")).exists());
        let back = load_mission_file(&path, &limits()).unwrap();
        assert_eq!(back.len(), m.len());
        let text = std::fs::read_to_string(&path).unwrap();
        assert_eq!(text.starts_with("QGC WPL 110"), name.ends_with("waypoints"));
    }
    std::fs::remove_dir_all(&dir).unwrap();
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha, ..ProptestConfig::default() })]
    #[test]
    fn both_formats_round_trip_arbitrary_items(
        raw in proptest::collection::vec(
            (prop::sample::select(vec![0u8, 1, 2, 3, 6, 10]), any::<u16>(), any::<bool>(),
             prop::array::uniform4(prop_oneof![any::<f64>().prop_filter("finite", |v| v.is_finite()), Just(f64::NAN), -1e6..1e6f64]),
             -900_000_000i32..900_000_000, any::<i32>(), -1e4..1e4f64),
            1..12)
    ) {
        let items: Vec<MissionItem> = raw.iter().enumerate().map(|(i, (f, c, ac, p, x, y, z))| {
            MissionItem { seq: i as u16, frame: *f, command: *c, current: false, autocontinue: *ac,
                param1: p[0], param2: p[1], param3: p[2], param4: p[3], x: *x, y: *y, z: *z }
        }).collect();
        let wpl = wpl_to_string(&items);
        let back = parse_wpl(&wpl).unwrap();
        prop_assert_eq!(back.len(), items.len());
        for (a, b) in items.iter().zip(&back) {
            prop_assert!(same_item(a, b), "{:?} vs {:?}", a, b);
        }
        // The plan has no `current` flags (all false here) and keeps home in its own field.
        let back = parse_plan(&plan_to_string(&items)).unwrap();
        prop_assert_eq!(back.len(), items.len());
        for (a, b) in items.iter().zip(&back).skip(1) {
            prop_assert!(same_item(a, b), "{:?} vs {:?}", a, b);
        }
    }
}

fn mission_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("mission")
}

/// The files in mission/ are exactly what the generator prints. Regenerate with
/// `DEPTHPILOT_REGENERATE_MISSIONS=1 cargo test --test mission_files shipped`.
#[test]
fn shipped_files_match_the_generator() {
    let regenerate = std::env::var_os("DEPTHPILOT_REGENERATE_MISSIONS").is_some();
    for (stem, mission, _, _) in shipped_missions().unwrap() {
        for (ext, fmt) in [
            ("plan", MissionFormat::Plan),
            ("waypoints", MissionFormat::Wpl),
        ] {
            let path = mission_dir().join(format!("{stem}.{ext}"));
            let text = mission_to_string(&mission, fmt);
            if regenerate {
                std::fs::write(&path, &text).unwrap();
            }
            let shipped = std::fs::read_to_string(&path).unwrap_or_default();
            assert!(
                shipped == text,
                "{} is stale: regenerate with DEPTHPILOT_REGENERATE_MISSIONS=1",
                path.display()
            );
        }
    }
}

fn max_error(profile: &MissionProfile, formula: fn(f64) -> f64, duration: f64) -> f64 {
    let n = (duration / 0.01) as usize;
    (0..=n)
        .map(|k| k as f64 * 0.01)
        .map(|t| (profile.depth_at(t) - formula(t)).abs())
        .fold(0.0, f64::max)
}

/// Each shipped file, loaded as the daemon loads it (and once more through MAVLink's f32 fields),
/// gives the paper's trajectory within 1 mm, whatever the vehicle's start depth and REF_VSPEED.
#[test]
fn shipped_files_follow_the_papers_formulas() {
    for (stem, _, formula, duration) in shipped_missions().unwrap() {
        for ext in ["plan", "waypoints"] {
            let path = mission_dir().join(format!("{stem}.{ext}"));
            let m = load_mission_file(&path, &limits()).unwrap();
            let via_mavlink: Vec<MissionItem> = m
                .items()
                .iter()
                .map(|it| {
                    MissionItem::from_mavlink_int(
                        &it.to_mavlink_int((1, 1), MavMissionType::MAV_MISSION_TYPE_MISSION),
                    )
                })
                .collect();
            let m32 = Mission::new(via_mavlink, &limits()).unwrap();
            for (label, mission) in [("file", &m), ("f32", &m32)] {
                for (start_depth, vspeed) in [(0.0, 0.0), (3.0, 0.25)] {
                    let p = MissionProfile::build(mission, start_depth, vspeed).unwrap();
                    let err = max_error(&p, formula, duration);
                    println!("{stem}.{ext} ({label}, start {start_depth} m): max |z_d - paper| = {:.3} mm, {} items", err * 1e3, mission.len());
                    assert!(err < 1e-3, "{stem}.{ext} {label}: {err} m");
                    assert!(
                        (p.duration() - duration).abs() < 1e-3,
                        "{stem}: duration {}",
                        p.duration()
                    );
                }
            }
        }
    }
}

/// The error check can fail: a sinusoid with 8 s spacing misses the 1 mm target (bound 3.9 mm).
#[test]
fn coarse_sinusoid_spacing_exceeds_the_error_bound() {
    let coarse = paper::sinusoid_mission(400.0, 8.0).unwrap();
    let p = MissionProfile::build(&coarse, 1.5, 0.0).unwrap();
    let err = max_error(&p, paper::sinusoid_depth, 400.0);
    assert!(err > 1e-3 && err < 4e-3, "{err}");
    let fine = paper::sinusoid_mission(200.0, paper::SINUSOID_SPACING_S).unwrap();
    let p = MissionProfile::build(&fine, 1.5, 0.0).unwrap();
    let err = max_error(&p, paper::sinusoid_depth, 200.0);
    assert!(err < 0.3e-3, "{err}");
}

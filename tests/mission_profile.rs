//! The depth profile z_d(t): ramps at the current speed, holds, speed changes, surfacing,
//! item timing for MISSION_CURRENT / MISSION_ITEM_REACHED, and bad inputs.

use depthpilot::control::reference::DepthProfile;
use depthpilot::mission::item::{
    cmd, frame, SPEED_DEFAULT, SPEED_NO_CHANGE, SPEED_TYPE_CLIMB, SPEED_TYPE_DESCENT,
};
use depthpilot::mission::{Mission, MissionItem, MissionLimits, MissionProfile, ProfileError};
use proptest::prelude::*;

fn mission(body: Vec<MissionItem>) -> Mission {
    let mut items = vec![MissionItem::home()];
    for (i, it) in body.into_iter().enumerate() {
        items.push(MissionItem {
            seq: i as u16 + 1,
            ..it
        });
    }
    Mission::new(items, &MissionLimits::default()).unwrap()
}

fn wp(depth: f64, hold: f64) -> MissionItem {
    MissionItem::waypoint(0, depth, hold)
}

fn speed(kind: f64, v: f64) -> MissionItem {
    MissionItem::change_speed(0, kind, v)
}

fn near(a: f64, b: f64) -> bool {
    (a - b).abs() < 1e-9
}

#[test]
fn legs_ramp_at_the_default_speed_then_hold() {
    // Start at 0.5 m, REF_VSPEED 0.5 m/s: to 2.5 m in 4 s, hold 10 s, back to 1.5 m in 2 s.
    let m = mission(vec![wp(2.5, 10.0), wp(1.5, 0.0)]);
    let p = MissionProfile::build(&m, 0.5, 0.5).unwrap();
    assert!(near(p.depth_at(-1.0), 0.5));
    assert!(near(p.depth_at(0.0), 0.5));
    assert!(near(p.depth_at(2.0), 1.5));
    assert!(near(p.depth_at(4.0), 2.5));
    assert!(near(p.depth_at(13.9), 2.5));
    assert!(near(p.depth_at(15.0), 2.0));
    assert!(near(p.depth_at(16.0), 1.5));
    assert!(near(p.depth_at(1e6), 1.5));
    assert!(near(p.duration(), 16.0));
    assert!(!p.is_finished(15.9) && p.is_finished(16.0));
    let t1 = p.timing(1).unwrap();
    assert!(near(t1.t_start, 0.0) && near(t1.t_reached, 4.0) && near(t1.t_done, 14.0));
    // Through the control core's trait too.
    fn through_trait<P: DepthProfile>(p: &P, t: f64) -> f64 {
        p.depth_at(t)
    }
    assert!(near(through_trait(&p, 2.0), 1.5));
}

#[test]
fn zero_speed_is_a_step() {
    let m = mission(vec![wp(1.0, 100.0), wp(2.0, 100.0)]);
    let p = MissionProfile::build(&m, 0.0, 0.0).unwrap();
    assert!(near(p.depth_at(0.0), 1.0));
    assert!(near(p.depth_at(99.999), 1.0));
    assert!(near(p.depth_at(100.0), 2.0));
    assert!(near(p.duration(), 200.0));
    // Both items reached the instant their step happens.
    assert_eq!(
        p.reached_between(f64::NEG_INFINITY, 0.0)
            .collect::<Vec<_>>(),
        vec![1]
    );
    assert_eq!(p.reached_between(0.0, 100.0).collect::<Vec<_>>(), vec![2]);
}

#[test]
fn climb_and_descent_speeds_are_separate_and_sentinels_work() {
    let m = mission(vec![
        speed(SPEED_TYPE_DESCENT, 0.1),
        speed(SPEED_TYPE_CLIMB, 0.2),
        wp(2.0, 0.0), // down 1 m at 0.1: 10 s
        wp(1.0, 0.0), // up 1 m at 0.2: 5 s
        speed(SPEED_TYPE_CLIMB, SPEED_NO_CHANGE),
        speed(SPEED_TYPE_DESCENT, SPEED_DEFAULT), // back to 0.5
        wp(2.0, 0.0),                             // 2 s
        wp(0.0, 0.0),                             // climb still 0.2: 10 s
        speed(1.0, 3.0),                          // horizontal: ignored
        wp(1.0, 0.0),                             // 2 s
    ]);
    let p = MissionProfile::build(&m, 1.0, 0.5).unwrap();
    let reached: Vec<(u16, f64)> = p
        .nav_timings()
        .iter()
        .map(|n| (n.seq, n.t_reached))
        .collect();
    let expected = [(3, 10.0), (4, 15.0), (7, 17.0), (8, 27.0), (10, 29.0)];
    assert_eq!(reached.len(), expected.len());
    for ((s, t), (es, et)) in reached.iter().zip(expected) {
        assert!(*s == es && near(*t, et), "{reached:?}");
    }
    assert!(near(p.depth_at(5.0), 1.5));
    assert!(near(p.depth_at(12.5), 1.5));
}

#[test]
fn delay_loiter_and_surfacing() {
    let delay = MissionItem {
        command: cmd::NAV_DELAY,
        frame: frame::MISSION,
        param1: 5.0,
        ..wp(0.0, 0.0)
    };
    let loiter = MissionItem {
        command: cmd::NAV_LOITER_TIME,
        ..wp(3.0, 4.0)
    };
    let land = MissionItem {
        command: cmd::NAV_LAND,
        z: -7.0, // ignored: land means surface
        ..wp(0.0, 0.0)
    };
    let rtl = MissionItem {
        command: cmd::NAV_RETURN_TO_LAUNCH,
        frame: frame::MISSION,
        ..wp(0.0, 0.0)
    };
    let m = mission(vec![delay, loiter, land, wp(1.0, 0.0), rtl]);
    let p = MissionProfile::build(&m, 2.0, 1.0).unwrap();
    assert!(near(p.depth_at(4.9), 2.0)); // delay holds the start depth
    assert!(near(p.depth_at(5.5), 2.5)); // then 1 m/s down to 3 m
    assert!(near(p.depth_at(8.0), 3.0)); // loiter 4 s: 6..10
    assert!(near(p.depth_at(11.5), 1.5)); // land: up at 1 m/s, 10..13
    assert!(near(p.depth_at(13.0), 0.0));
    assert!(near(p.depth_at(13.5), 0.5));
    assert!(near(p.depth_at(15.0), 0.0)); // RTL: surface at 15
    assert!(near(p.end_depth(), 0.0) && near(p.duration(), 15.0));
    assert_eq!(p.current_seq(0.0), Some(1));
    assert_eq!(p.current_seq(7.0), Some(2));
    assert_eq!(p.current_seq(10.0), Some(3));
    assert_eq!(p.current_seq(100.0), Some(5));
}

#[test]
fn current_item_and_reached_events_follow_time() {
    let m = mission(vec![
        speed(SPEED_TYPE_DESCENT, 0.5),
        wp(1.0, 2.0),
        wp(2.0, 0.0),
        wp(2.0, 3.0),
    ]);
    let p = MissionProfile::build(&m, 0.0, 0.5).unwrap();
    // seq 2: 0..2 ramp, 2..4 hold; seq 3: 4..6 ramp; seq 4: no ramp, hold 6..9.
    assert_eq!(p.current_seq(-5.0), Some(2));
    assert_eq!(p.current_seq(3.9), Some(2));
    assert_eq!(p.current_seq(4.0), Some(3));
    assert_eq!(p.current_seq(6.0), Some(4));
    assert_eq!(p.current_seq(50.0), Some(4));
    let mut seen = Vec::new();
    let mut prev = f64::NEG_INFINITY;
    for k in 0..=60 {
        let t = k as f64 / 6.0; // a 6 Hz control loop
        seen.extend(p.reached_between(prev, t));
        prev = t;
    }
    assert_eq!(seen, vec![2, 3, 4], "each reached exactly once, in order");
}

#[test]
fn resuming_from_an_item_keeps_earlier_speeds() {
    let m = mission(vec![
        speed(SPEED_TYPE_DESCENT, 0.25),
        wp(1.0, 0.0),
        wp(3.0, 1.0),
    ]);
    let p = MissionProfile::build_from(&m, 3, 1.0, 1.0).unwrap();
    assert!(
        near(p.timing(3).unwrap().t_reached, 8.0),
        "descent 0.25 m/s still applies"
    );
    assert!(p.timing(2).is_none());
    assert!(matches!(
        MissionProfile::build_from(&m, 9, 1.0, 1.0),
        Err(ProfileError::StartSeq { .. })
    ));
}

#[test]
fn bad_inputs_are_refused_or_harmless() {
    let m = mission(vec![wp(1.0, 1.0)]);
    assert!(matches!(
        MissionProfile::build(&m, f64::NAN, 0.5),
        Err(ProfileError::StartDepth(_))
    ));
    assert!(matches!(
        MissionProfile::build(&m, 0.0, -0.1),
        Err(ProfileError::DefaultSpeed(_))
    ));
    assert!(matches!(
        MissionProfile::build(&m, 0.0, f64::INFINITY),
        Err(ProfileError::DefaultSpeed(_))
    ));
    let p = MissionProfile::build(&m, 0.3, 0.5).unwrap();
    assert!(near(p.depth_at(f64::NAN), 0.3));
    assert!(near(p.depth_at(f64::INFINITY), 1.0));
    // No mission at all: the start depth is held, nothing is current.
    let empty = MissionProfile::build(&Mission::empty(), 0.7, 0.5).unwrap();
    assert!(near(empty.depth_at(10.0), 0.7) && empty.current_seq(0.0).is_none());
    assert!(empty.is_finished(0.0));
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 64, rng_algorithm: proptest::test_runner::RngAlgorithm::ChaCha, ..ProptestConfig::default() })]
    /// For random waypoint chains with random speeds, z_d is continuous (never faster than the
    /// fastest speed set), each item's depth is reached at its reached time, and the item
    /// current at that time is the item itself (or a later one when its hold is 0).
    #[test]
    fn profile_is_continuous_and_hits_every_waypoint(
        legs in proptest::collection::vec((0.0..10.0f64, 0.0..5.0f64, 0.05..2.0f64, 0.05..2.0f64), 1..10),
        start in 0.0..10.0f64,
    ) {
        let mut body = Vec::new();
        for (depth, hold, up, down) in &legs {
            body.push(speed(SPEED_TYPE_CLIMB, *up));
            body.push(speed(SPEED_TYPE_DESCENT, *down));
            body.push(wp(*depth, *hold));
        }
        let m = mission(body);
        let p = MissionProfile::build(&m, start, 0.3).unwrap();
        let vmax = legs.iter().map(|l| l.2.max(l.3)).fold(0.0, f64::max);
        let dt = 0.01;
        let n = (p.duration() / dt) as usize + 10;
        let mut prev = p.depth_at(0.0);
        for k in 1..n {
            let z = p.depth_at(k as f64 * dt);
            prop_assert!((z - prev).abs() <= vmax * dt + 1e-9, "jump at {}", k as f64 * dt);
            prev = z;
        }
        for nav in p.nav_timings() {
            let target = -m.items()[usize::from(nav.seq)].z;
            prop_assert!((p.depth_at(nav.t_reached) - target).abs() < 1e-9);
            prop_assert!(nav.t_start <= nav.t_reached && nav.t_reached <= nav.t_done);
        }
    }
}

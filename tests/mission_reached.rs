//! MISSION_ITEM_REACHED and its STATUSTEXT while a mission is flown, in lockstep with the real
//! simulator through encoded MAVLink frames: each item is reported once, in order, when the
//! vehicle is at its depth (not when the profile's clock says so), and the "Reached" text is
//! rate-limited on a dense mission.

use depthpilot::analysis::gcs_client::{command, heartbeat};
use depthpilot::analysis::lockstep::Lockstep;
use depthpilot::autopilot::Mode;
use depthpilot::mission::{paper, Mission, MissionProfile};
use depthpilot::params::ParamStore;
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::{MavCmd, MavMessage, MavResult};

/// What the ground station saw: (time, seq, true depth) per MISSION_ITEM_REACHED, and texts.
struct Seen {
    reached: Vec<(f64, u16, f64)>,
    texts: Vec<(f64, String)>,
    complete_at: Option<f64>,
}

/// Arms at the surface, starts `mission` with MISSION_START and flies `seconds` of it.
fn fly_mission(mission: Mission, seconds: f64) -> Seen {
    let mut rig = Lockstep::new(ParamStore::new(), SimConfig::new(3));
    rig.daemon.load_mission(mission);
    let mut seen = Seen {
        reached: Vec::new(),
        texts: Vec::new(),
        complete_at: None,
    };
    let mut acks = Vec::new();
    let mut next_heartbeat = 0.0;
    let mut step = |rig: &mut Lockstep, seen: &mut Seen, acks: &mut Vec<(MavCmd, MavResult)>| {
        if rig.time() >= next_heartbeat {
            rig.gcs_send(&heartbeat());
            next_heartbeat = rig.time() + 1.0;
        }
        rig.advance(0.05);
        let (t, z) = (rig.time(), rig.sim.truth().z);
        for m in rig.take_gcs_messages() {
            match m {
                MavMessage::MISSION_ITEM_REACHED(r) => seen.reached.push((t, r.seq, z)),
                MavMessage::STATUSTEXT(s) => {
                    let text = s.text.to_str().unwrap_or("").trim_end_matches('\0');
                    if text.starts_with("Mission complete") {
                        seen.complete_at.get_or_insert(t);
                    }
                    seen.texts.push((t, text.to_string()));
                }
                MavMessage::COMMAND_ACK(a) => acks.push((a.command, a.result)),
                _ => {}
            }
        }
    };
    for _ in 0..60 {
        step(&mut rig, &mut seen, &mut acks);
    }
    rig.gcs_send(&command(1, MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    rig.gcs_send(&command(
        1,
        MavCmd::MAV_CMD_DO_SET_MODE,
        1.0,
        Mode::Guided.custom_mode() as f32,
    ));
    for _ in 0..40 {
        step(&mut rig, &mut seen, &mut acks);
    }
    assert!(rig.daemon.armed(), "armed: {acks:?}");
    rig.gcs_send(&command(1, MavCmd::MAV_CMD_MISSION_START, 0.0, 0.0));
    assert_eq!(rig.daemon.mode(), Mode::Auto, "{acks:?}");
    let start = rig.time();
    while rig.time() < start + seconds {
        step(&mut rig, &mut seen, &mut acks);
    }
    for (t, text) in &mut seen.texts {
        *t -= start;
        println!("{t:8.2} {text}");
    }
    for r in &mut seen.reached {
        r.0 -= start;
    }
    seen.complete_at = seen.complete_at.map(|t| t - start);
    seen
}

/// (seq, depth) of the mission's nav items, in flying order.
fn nav_items(mission: &Mission) -> Vec<(u16, f64)> {
    MissionProfile::build(mission, 0.0, 0.0)
        .expect("profile")
        .nav_timings()
        .iter()
        .map(|n| (n.seq, n.depth))
        .collect()
}

#[test]
fn each_item_is_reported_once_when_the_vehicle_reaches_its_depth() {
    // The paper's step mission from the surface: 1 m, 2 m, 1 m, 100 s each, steps in z_d.
    let mission = paper::step_mission().expect("step mission");
    let items = nav_items(&mission);
    let seen = fly_mission(mission, 320.0);
    let seqs: Vec<u16> = seen.reached.iter().map(|r| r.1).collect();
    assert_eq!(
        seqs,
        items.iter().map(|i| i.0).collect::<Vec<_>>(),
        "every item once, in order, the first included: {:?}",
        seen.reached
    );
    for ((t, seq, z), (_, depth)) in seen.reached.iter().zip(&items) {
        println!("item {seq} ({depth} m) reached at {t:.2} s, true depth {z:.3} m");
        // 0.1 m on the estimate, plus the estimate's error and one 50 ms sample of motion.
        assert!(
            (z - depth).abs() < 0.13,
            "item {seq} ({depth} m) reported at {z:.3} m"
        );
    }
    // A 1 m step takes the vehicle several seconds, so no item is reported at its step.
    for (t, _, _) in &seen.reached {
        let since_step = t.rem_euclid(100.0);
        assert!(
            since_step > 3.0,
            "reported {since_step:.2} s after its step"
        );
    }
    for (seq, depth) in &items {
        let want = format!("Reached waypoint #{seq} at ");
        assert!(
            seen.texts.iter().any(|(_, s)| s.starts_with(&want)),
            "a STATUSTEXT for item {seq} ({depth} m)"
        );
    }
    let complete = seen.complete_at.expect("Mission complete");
    assert!(
        complete >= 300.0 - 1e-6,
        "complete at the end of the last hold"
    );
}

#[test]
fn a_dense_mission_reports_every_item_but_rate_limits_the_text() {
    // The shipped sinusoid's shape: a waypoint every 2 s for 400 s.
    let mission = paper::sinusoid_mission(400.0, 2.0).expect("sinusoid mission");
    let items = nav_items(&mission);
    let seen = fly_mission(mission, 430.0);
    let seqs: Vec<u16> = seen.reached.iter().map(|r| r.1).collect();
    assert_eq!(seqs, items.iter().map(|i| i.0).collect::<Vec<_>>());
    let texts: Vec<&(f64, String)> = seen
        .texts
        .iter()
        .filter(|(_, s)| s.starts_with("Reached"))
        .collect();
    println!(
        "{} items, {} MISSION_ITEM_REACHED, {} Reached texts",
        items.len(),
        seen.reached.len(),
        texts.len()
    );
    assert!(
        texts.len() <= 430 / 10 + 1,
        "{} texts for {} items",
        texts.len(),
        items.len()
    );
    // At most one every 10 s; what is left is told with "Mission complete".
    let complete = seen.complete_at.expect("Mission complete");
    assert!(
        texts
            .windows(2)
            .all(|w| w[1].0 - w[0].0 >= 10.0 - 1e-6 || (w[1].0 - complete).abs() < 1e-9),
        "at most one every 10 s"
    );
    // Every item is named by some text ("#a-#b" ranges).
    let mut named = Vec::new();
    for (_, s) in &texts {
        let nums: Vec<u16> = s
            .split('#')
            .skip(1)
            .filter_map(|p| {
                p.chars()
                    .take_while(char::is_ascii_digit)
                    .collect::<String>()
                    .parse()
                    .ok()
            })
            .collect();
        match nums[..] {
            [one] => named.push(one),
            [a, b] => named.extend(a..=b),
            _ => panic!("unexpected text {s:?}"),
        }
    }
    let nav_seqs: Vec<u16> = items.iter().map(|i| i.0).collect();
    assert!(
        nav_seqs.iter().all(|s| named.contains(s)),
        "every item named"
    );
}

//! MPC_MODEL 1 (thruster lag, dead time and the disturbance in the prediction) against the
//! paper's model, flown through the daemon core and the bundled simulator in lockstep. The
//! simulator's thrusters lag (SIM_THR_TAU 0.2 s) and its depth arrives late (SIM_DEPTH_DELAY
//! 0.1 s): the model that knows them tracks better, at the same weight and rate.

use depthpilot::analysis::scenario::{run, Profile, Scenario};

fn mean_mae(augmented: bool) -> f64 {
    let seeds = 1..=3u64;
    let n = seeds.clone().count() as f64;
    seeds
        .map(|seed| {
            let mut case = Scenario::new(Profile::Sinusoid { duration: 200.0 })
                .seed(seed)
                .param("MPC_ALPHA_MODE", 0.0)
                .param("MPC_ALPHA", 0.03)
                .param("MPC_TC", 0.05)
                .param("MPC_HORIZON", 10.0)
                .param("EST_DIST_NOISE", 1.0)
                .param("MPC_MODEL", 0.0);
            if augmented {
                case = case
                    .param("MPC_MODEL", 1.0)
                    .param("MDL_LAG", 0.2)
                    .param("MDL_DELAY", 0.1);
            }
            let flown = run(&case).expect("case flies");
            assert_eq!(flown.non_optimal_steps, 0);
            flown.error_stats(5.0, flown.duration).unwrap().mae
        })
        .sum::<f64>()
        / n
}

#[test]
fn the_model_with_lag_and_dead_time_tracks_better_than_the_papers() {
    let paper = mean_mae(false);
    let augmented = mean_mae(true);
    println!("sinusoid MAE over 3 seeds: paper model {paper:.5} m, augmented {augmented:.5} m");
    assert!(
        augmented < 0.85 * paper,
        "augmented {augmented:.5} m vs paper {paper:.5} m"
    );
}

#[test]
fn the_augmented_model_needs_the_kalman_filter() {
    let refused = run(&Scenario::new(Profile::Sinusoid { duration: 10.0 })
        .param("EST_MODE", 0.0)
        .param("MPC_MODEL", 1.0));
    let err = refused
        .expect_err("MPC_MODEL 1 with differencing is refused")
        .to_string();
    assert!(err.contains("EST_MODE"), "{err}");
}

/// Mean of the signed error (true depth minus z_d, + = deeper) on a 5 cm/s descent, 1 -> 3 m.
fn ramp_lead(extra: &[(&str, f64)]) -> f64 {
    use depthpilot::mission::item::{MissionItem, SPEED_TYPE_DESCENT};
    use depthpilot::mission::{Mission, MissionLimits};
    let mission = Mission::new(
        vec![
            MissionItem::home(),
            MissionItem::change_speed(1, SPEED_TYPE_DESCENT, 0.05),
            MissionItem::waypoint(2, 3.0, 0.0),
        ],
        &MissionLimits::default(),
    )
    .expect("valid mission");
    let mut case = Scenario::new(Profile::Mission {
        mission,
        start_depth: Some(1.0),
        duration: 40.0,
    });
    for &(name, value) in extra {
        case = case.param(name, value);
    }
    let flown = run(&case).expect("case flies");
    let (sum, n) = flown
        .times()
        .iter()
        .zip(flown.errors())
        .filter(|(t, _)| (15.0..35.0).contains(*t))
        .fold((0.0, 0), |(s, n), (_, e)| (s + e, n + 1));
    sum / n as f64
}

#[test]
fn the_true_depth_is_put_on_the_profile_not_the_late_reading() {
    // The reading is 0.1 s late: steering it onto z_d(t) puts the vehicle 0.1 s ahead of the
    // profile, 5 mm on a 5 cm/s ramp.
    let aligned = ramp_lead(&[]);
    let reading = ramp_lead(&[("MDL_SENS_DELAY", 0.0)]);
    println!("mean lead on the ramp: defaults {aligned:+.5} m, MDL_SENS_DELAY 0 {reading:+.5} m");
    assert!(aligned.abs() < 0.0015, "defaults lead by {aligned:+.5} m");
    assert!(reading > 0.0035, "reading on z_d: lead {reading:+.5} m");
}

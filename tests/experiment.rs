use depthpilot::scenario::{self, Profile, Scenario};
#[test]
fn scratch() {
    for seed in 1..4u64 {
    for sched in [false, true] {
    let base = || Scenario::paper(Profile::Step, sched, 0).param("MPC_ENVELOPE", 0.0).seed(seed);
    for (name, case) in [
        ("paper", base()),
        ("kalman", base().param("EST_MODE", 1.0)),
        ("e1=.02", base().param("MPC_E1", 0.02)),
        ("e2=.3", base().param("MPC_E2", 0.3)),
    ] {
        let run = scenario::run(&case).unwrap();
        let r: Vec<_> = [(0.0, 0.0, 1.0), (100.0, 1.0, 2.0), (200.0, 2.0, 1.0)].iter().map(|&(t, a, b)| run.step_response(t, t + 100.0, a, b, 0.05).settling_time.unwrap_or(f64::NAN)).collect();
        let e1 = run.error_stats(60.0, 100.0).unwrap();
        let e2 = run.error_stats(160.0, 200.0).unwrap();
        let e3 = run.error_stats(260.0, 300.0).unwrap();
        eprintln!("seed {seed} sched {sched} {name}: {:.1?} avg {:.2} nonopt {} tail mae {:.3} {:.3} {:.3}", r, r.iter().sum::<f64>()/3.0, run.non_optimal_steps, e1.mae, e2.mae, e3.mae);
    }}}
}

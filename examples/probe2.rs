use depthpilot::controller::DepthController;
use depthpilot::params::ParamStore;
fn main() {
    let p = ParamStore::new().snapshot();
    let mut c = DepthController::new(&p, 30.0).unwrap();
    let target = |_t: f64| 2.0;
    for k in 0..40 {
        let t = 2.0 + k as f64 * 0.05;
        let r = c.observe(t, 0.01 * k as f64);
        if c.is_due(t) {
            let s = c.step(t, &target);
            println!("k {k} t {t:.2} observe {r:?} step {:?}", s.map(|s| (s.estimate.depth, s.u)));
        }
    }
}

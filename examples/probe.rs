use depthpilot::lockstep::Lockstep;
use depthpilot::params::ParamStore;
use depthpilot_sim::SimConfig;
use mavlink::dialects::ardupilotmega::*;
fn command(command: MavCmd, p1: f32, p2: f32) -> MavMessage {
    MavMessage::COMMAND_LONG(COMMAND_LONG_DATA { param1: p1, param2: p2, command, target_system: 1, target_component: 1, ..Default::default() })
}
fn main() {
    let mut rig = Lockstep::new(ParamStore::new(), SimConfig::new(7));
    rig.advance(3.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_COMPONENT_ARM_DISARM, 1.0, 0.0));
    rig.advance(1.0);
    rig.gcs_send(&command(MavCmd::MAV_CMD_DO_SET_MODE, 1.0, 4.0));
    rig.gcs_send(&MavMessage::SET_POSITION_TARGET_GLOBAL_INT(SET_POSITION_TARGET_GLOBAL_INT_DATA { alt: -2.0, target_system: 1, target_component: 1, ..Default::default() }));
    for i in 0..30 {
        rig.advance(0.5);
        let steps = rig.daemon.take_steps();
        println!("{i} reading {:?} truth {:.3} status {} steps {} rej {} {:?}", rig.sim.depth_reading(), rig.sim.truth().z, rig.daemon.status_line(), steps.len(), rig.daemon.rejected_samples(), steps.last().map(|s| (s.t, s.depth, s.u)));
    }
    for (_, m) in rig.take_gcs_messages() { if let MavMessage::STATUSTEXT(s) = m { println!("{:?}", s.text.to_str()); } }
}

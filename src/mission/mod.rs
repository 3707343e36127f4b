//! Missions, pure: items and their validation, the depth profile z_d(t), QGC `.plan` and
//! `QGC WPL 110` files, the paper's reference profiles, and the mission transfer protocol as a
//! state machine with time passed in.

pub mod item;
pub mod profile;

pub use item::{validate_item, Mission, MissionItem, MissionLimits, MissionRefusal};
pub use profile::{MissionProfile, NavTiming, ProfileError, Segment};
pub mod file;
pub mod paper;
pub mod transfer;

pub use file::{
    load_mission_file, mission_to_string, parse_mission, parse_plan, parse_wpl, plan_to_string,
    save_mission_file, wpl_to_string, MissionFileError, MissionFormat,
};
pub use transfer::{
    MissionEvent, MissionService, Outgoing, Peer, RawMissionItem, Reply, TransferConfig,
};

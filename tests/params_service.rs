//! The MAVLink parameter service, through real ardupilotmega message structs and encoded frames.

use depthpilot::params::service::{decode_param_id, ParamService};
use depthpilot::params::{ParamId, ParamStore, PARAM_COUNT, TABLE};
use mavlink::dialects::ardupilotmega::{
    MavMessage, MavParamType, PARAM_REQUEST_LIST_DATA, PARAM_REQUEST_READ_DATA, PARAM_SET_DATA,
    PARAM_VALUE_DATA,
};

fn set_msg(name: &str, value: f32, ty: MavParamType) -> MavMessage {
    MavMessage::PARAM_SET(PARAM_SET_DATA {
        param_value: value,
        target_system: 1,
        target_component: 1,
        param_id: name.into(),
        param_type: ty,
    })
}

fn read_by_name(name: &str) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: -1,
        target_system: 1,
        target_component: 0,
        param_id: name.into(),
    })
}

fn read_by_index(i: i16) -> MavMessage {
    MavMessage::PARAM_REQUEST_READ(PARAM_REQUEST_READ_DATA {
        param_index: i,
        target_system: 1,
        target_component: 1,
        // QGC sends an empty id when it asks by index; a stale name must not win.
        param_id: "MPC_P".into(),
    })
}

/// Encode and decode through MAVLink 2 bytes, so the test sees what a client would.
fn over_the_wire(msg: &MavMessage) -> MavMessage {
    let header = mavlink::MavHeader {
        system_id: 1,
        component_id: 1,
        sequence: 0,
    };
    let mut buf = Vec::new();
    mavlink::write_v2_msg(&mut buf, header, msg).unwrap();
    let mut reader = mavlink::MavlinkReader::new(&buf[..]);
    let (_, decoded) = reader
        .read_message::<MavMessage>(mavlink::MavlinkVersion::V2)
        .unwrap();
    decoded
}

fn value_of(msg: MavMessage) -> PARAM_VALUE_DATA {
    match over_the_wire(&msg) {
        MavMessage::PARAM_VALUE(v) => v,
        other => panic!("expected PARAM_VALUE, got {other:?}"),
    }
}

#[test]
fn request_list_streams_every_index_once_with_a_constant_count() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    let r = svc.handle(
        &mut store,
        &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
            target_system: 1,
            target_component: 0,
        }),
    );
    assert!(r.stream_started && r.value.is_none());
    let mut seen = [false; PARAM_COUNT];
    let mut n = 0;
    while let Some(v) = svc.next_streamed(&store) {
        let v = value_of(MavMessage::PARAM_VALUE(v));
        assert_eq!(usize::from(v.param_count), PARAM_COUNT);
        let i = usize::from(v.param_index);
        assert!(!seen[i], "index {i} twice");
        seen[i] = true;
        let name = v.param_id.to_str().unwrap();
        assert_eq!(name, TABLE[i].name);
        assert_eq!(f64::from(v.param_value), f64::from(TABLE[i].default as f32));
        n += 1;
        assert!(n <= PARAM_COUNT, "stream does not end");
    }
    assert!(seen.iter().all(|&s| s));
    assert!(!svc.streaming());
    assert!(svc.next_streamed(&store).is_none());
}

#[test]
fn a_repeated_list_request_restarts_the_stream() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    let list = MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
        target_system: 0,
        target_component: 0,
    });
    svc.handle(&mut store, &list);
    for _ in 0..5 {
        svc.next_streamed(&store).unwrap();
    }
    svc.handle(&mut store, &list);
    assert_eq!(svc.next_streamed(&store).unwrap().param_index, 0);
}

#[test]
fn messages_for_other_systems_or_components_are_ignored() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    for (ts, tc) in [(2u8, 1u8), (1, 190), (7, 0)] {
        let r = svc.handle(
            &mut store,
            &MavMessage::PARAM_REQUEST_LIST(PARAM_REQUEST_LIST_DATA {
                target_system: ts,
                target_component: tc,
            }),
        );
        assert!(!r.stream_started, "{ts}/{tc}");
        let r = svc.handle(
            &mut store,
            &MavMessage::PARAM_SET(PARAM_SET_DATA {
                param_value: 60.0,
                target_system: ts,
                target_component: tc,
                param_id: "MPC_P".into(),
                param_type: MavParamType::MAV_PARAM_TYPE_INT32,
            }),
        );
        assert_eq!(r.value, None);
        assert_eq!(store.get("MPC_P"), Some(80.0));
    }
}

#[test]
fn read_by_name_and_by_index() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    let v = value_of(MavMessage::PARAM_VALUE(
        svc.handle(&mut store, &over_the_wire(&read_by_name("MPC_TC")))
            .value
            .unwrap(),
    ));
    assert_eq!(v.param_id.to_str().unwrap(), "MPC_TC");
    assert_eq!(
        f64::from(v.param_value),
        ParamStore::new().get("MPC_TC").unwrap()
    );
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_REAL32);
    assert_eq!(usize::from(v.param_index), ParamId::MPC_TC.index());

    let last = (PARAM_COUNT - 1) as i16;
    let v = svc.handle(&mut store, &read_by_index(last)).value.unwrap();
    assert_eq!(v.param_id.to_str().unwrap(), TABLE[PARAM_COUNT - 1].name);

    let r = svc.handle(&mut store, &read_by_index(PARAM_COUNT as i16));
    assert!(r.value.is_none());
    assert!(r.status.unwrap().text.contains("out of"));
    let r = svc.handle(&mut store, &read_by_name("NO_SUCH"));
    assert!(r.value.is_none());
    assert!(r.status.unwrap().text.contains("NO_SUCH"));
}

#[test]
fn a_sixteen_character_name_needs_no_terminator() {
    let mut raw = [0u8; 16];
    raw.copy_from_slice(b"FS_PILOT_TIMEOUT");
    assert_eq!(decode_param_id(&raw), Some("FS_PILOT_TIMEOUT"));
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    let v = svc
        .handle(
            &mut store,
            &over_the_wire(&set_msg(
                "FS_PILOT_TIMEOUT",
                2.5,
                MavParamType::MAV_PARAM_TYPE_REAL32,
            )),
        )
        .value
        .unwrap();
    assert_eq!(*v.param_id, raw);
    assert_eq!(store.get("FS_PILOT_TIMEOUT"), Some(2.5));
}

#[test]
fn accepted_set_echoes_the_new_value_with_the_table_type() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    // The GCS's param_type is ignored (ArduPilot does the same): the table decides.
    let r = svc.handle(
        &mut store,
        &set_msg("MPC_P", 60.0, MavParamType::MAV_PARAM_TYPE_REAL32),
    );
    assert_eq!(r.changed, Some(ParamId::MPC_P));
    assert!(r.status.is_none() && r.refused.is_none());
    let v = value_of(MavMessage::PARAM_VALUE(r.value.unwrap()));
    assert_eq!(v.param_value, 60.0);
    assert_eq!(v.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
    assert_eq!(store.snapshot().mpc_p, 60);

    let r = svc.handle(
        &mut store,
        &set_msg("MPC_E1", 0.07, MavParamType::MAV_PARAM_TYPE_REAL32),
    );
    // MAVSDK wants the echoed float bit-identical to what it sent.
    assert_eq!(r.value.unwrap().param_value.to_bits(), 0.07f32.to_bits());
}

#[test]
fn every_refused_set_keeps_the_old_value_and_still_answers_param_value() {
    let cases: [(&str, f32); 7] = [
        ("MPC_P", f32::NAN),
        ("MPC_P", f32::INFINITY),
        ("MPC_P", 80.5),
        ("MPC_P", 1000.0),
        ("DP_MAX_DEPTH", -3.0),
        ("MPC_M", 81.0),
        ("MPC_E1", 0.9),
    ];
    for (name, value) in cases {
        let mut store = ParamStore::new();
        let mut svc = ParamService::new(1, 1);
        let before = store.snapshot();
        let old = store.get(name).unwrap();
        let r = svc.handle(
            &mut store,
            &over_the_wire(&set_msg(name, value, MavParamType::MAV_PARAM_TYPE_REAL32)),
        );
        let v = value_of(MavMessage::PARAM_VALUE(
            r.value.expect("PARAM_VALUE even when refused"),
        ));
        assert_eq!(v.param_id.to_str().unwrap(), name);
        assert_eq!(f64::from(v.param_value), old, "{name}={value}");
        assert_eq!(store.snapshot(), before);
        assert_eq!(r.changed, None);
        assert!(r.refused.is_some(), "{name}={value}");
        let text = r.status.unwrap().text;
        assert!(text.len() <= 50 && text.contains(name), "{text}");
    }
}

#[test]
fn unknown_name_gets_a_statustext_and_changes_nothing() {
    let mut store = ParamStore::new();
    let mut svc = ParamService::new(1, 1);
    let before = store.snapshot();
    let r = svc.handle(
        &mut store,
        &set_msg("mpc_p", 10.0, MavParamType::MAV_PARAM_TYPE_INT32),
    );
    assert!(r.value.is_none());
    assert!(r.status.unwrap().text.contains("mpc_p"));
    assert_eq!(store.snapshot(), before);
}

#[test]
fn c_cast_round_trip_of_every_parameter() {
    // Every parameter, at min, default and max: set over the wire, read back over the wire.
    for d in TABLE.iter() {
        for x in [d.min, d.default, d.max] {
            let mut store = ParamStore::new();
            let mut svc = ParamService::new(1, 1);
            let sent = x as f32;
            let r = svc.handle(
                &mut store,
                &over_the_wire(&set_msg(d.name, sent, MavParamType::MAV_PARAM_TYPE_REAL32)),
            );
            // Cross rules may refuse an extreme (e.g. MPC_M at max with MPC_P at min); skip those.
            if r.refused.is_some() {
                continue;
            }
            let back = value_of(MavMessage::PARAM_VALUE(
                svc.handle(&mut store, &read_by_name(d.name)).value.unwrap(),
            ));
            assert_eq!(back.param_value.to_bits(), sent.to_bits(), "{}={x}", d.name);
            if d.kind == depthpilot::params::ParamKind::Int32 {
                // C-cast: the float holds the integer, not its bit pattern.
                assert_eq!(back.param_value, x as i32 as f32);
                assert_eq!(back.param_type, MavParamType::MAV_PARAM_TYPE_INT32);
            }
        }
    }
}

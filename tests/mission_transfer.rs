//! The mission transfer state machine, driven the way QGC, MAVSDK and MAVProxy drive it:
//! uploads (atomic), downloads, refusals, timeouts, cancels, fence/rally, two ground stations.

#![allow(deprecated)] // MISSION_ITEM / MISSION_REQUEST / MISSION_SET_CURRENT are part of the protocol

use depthpilot::mission::item::{frame, SPEED_TYPE_DESCENT};
use depthpilot::mission::{
    MissionEvent, MissionItem, MissionLimits, MissionService, Outgoing, Peer, RawMissionItem,
    Reply, TransferConfig,
};
use mavlink::dialects::ardupilotmega::{
    MavMessage, MavMissionResult as R, MavMissionType as T, MISSION_ACK_DATA,
    MISSION_CLEAR_ALL_DATA, MISSION_COUNT_DATA, MISSION_ITEM_INT_DATA, MISSION_REQUEST_DATA,
    MISSION_REQUEST_INT_DATA, MISSION_REQUEST_LIST_DATA, MISSION_REQUEST_PARTIAL_LIST_DATA,
    MISSION_SET_CURRENT_DATA, MISSION_WRITE_PARTIAL_LIST_DATA,
};

const QGC: Peer = (255, 190);
const MAVSDK: Peer = (245, 190);
const US: Peer = (1, 1);

fn service() -> MissionService {
    MissionService::new(TransferConfig {
        own: US,
        limits: MissionLimits {
            max_depth: 10.0,
            max_vspeed: 5.0,
        },
        max_items: 50,
        ..TransferConfig::default()
    })
}

fn count(n: u16, t: T) -> MavMessage {
    MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: n,
        target_system: US.0,
        target_component: US.1,
        mission_type: t,
        opaque_id: 0,
    })
}

fn item_msg(it: &MissionItem) -> MavMessage {
    MavMessage::MISSION_ITEM_INT(it.to_mavlink_int(US, T::MAV_MISSION_TYPE_MISSION))
}

fn legacy_item_msg(it: &MissionItem) -> MavMessage {
    MavMessage::MISSION_ITEM(it.to_mavlink_float(US, T::MAV_MISSION_TYPE_MISSION))
}

fn request_list(t: T) -> MavMessage {
    MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: US.0,
        target_component: US.1,
        mission_type: t,
    })
}

fn request_int(seq: u16) -> MavMessage {
    MavMessage::MISSION_REQUEST_INT(MISSION_REQUEST_INT_DATA {
        seq,
        target_system: US.0,
        target_component: US.1,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    })
}

fn gcs_ack(result: R) -> MavMessage {
    MavMessage::MISSION_ACK(MISSION_ACK_DATA {
        target_system: US.0,
        target_component: US.1,
        mavtype: result,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    })
}

fn clear_all(t: T) -> MavMessage {
    MavMessage::MISSION_CLEAR_ALL(MISSION_CLEAR_ALL_DATA {
        target_system: US.0,
        target_component: US.1,
        mission_type: t,
    })
}

/// A QGC-style plan: home in frame GLOBAL with an MSL altitude, waypoints in frame 3, NaN yaw.
fn plan(depths: &[f64]) -> Vec<MissionItem> {
    let mut items = vec![MissionItem {
        z: 488.0,
        x: 473_977_418,
        y: 85_455_938,
        current: true,
        ..MissionItem::home()
    }];
    items.push(MissionItem::change_speed(1, SPEED_TYPE_DESCENT, 0.25)); // f32-exact
    for (i, d) in depths.iter().enumerate() {
        items.push(MissionItem {
            param4: f64::NAN,
            x: 473_978_000 + i as i32,
            ..MissionItem::waypoint(i as u16 + 2, *d, 5.0)
        });
    }
    items
}

/// The single message of a reply, sent to `to`.
fn only(r: &Reply, to: Peer) -> MavMessage {
    assert_eq!(r.out.len(), 1, "expected one message, got {:?}", r.out);
    assert_eq!(r.out[0].to, to);
    r.out[0].msg.clone()
}

fn expect_request(r: &Reply, to: Peer, seq: u16) {
    match only(r, to) {
        MavMessage::MISSION_REQUEST_INT(d) => {
            assert_eq!(
                (d.seq, d.target_system, d.target_component),
                (seq, to.0, to.1)
            );
            assert_eq!(d.mission_type, T::MAV_MISSION_TYPE_MISSION);
        }
        other => panic!("expected MISSION_REQUEST_INT({seq}), got {other:?}"),
    }
}

fn expect_ack(r: &Reply, to: Peer, result: R) -> MISSION_ACK_DATA {
    match only(r, to) {
        MavMessage::MISSION_ACK(d) => {
            assert_eq!(d.mavtype, result, "{d:?}");
            assert_eq!((d.target_system, d.target_component), to);
            d
        }
        other => panic!("expected MISSION_ACK({result:?}), got {other:?}"),
    }
}

/// Uploads `items` from `from` starting at `t`, answering each request; returns the final reply.
fn upload(s: &mut MissionService, t: f64, from: Peer, items: &[MissionItem]) -> Reply {
    let mut r = s.handle(
        t,
        from,
        &count(items.len() as u16, T::MAV_MISSION_TYPE_MISSION),
    );
    for (i, it) in items.iter().enumerate() {
        expect_request(&r, from, i as u16);
        r = s.handle(t + 0.01 * (i + 1) as f64, from, &item_msg(it));
    }
    r
}

fn same(a: &[MissionItem], b: &[MissionItem]) -> bool {
    a.len() == b.len()
        && a.iter().zip(b).all(|(x, y)| {
            let f = |v: f64| if v.is_nan() { u64::MAX } else { v.to_bits() };
            (
                x.seq,
                x.frame,
                x.command,
                x.current,
                x.autocontinue,
                x.x,
                x.y,
            ) == (
                y.seq,
                y.frame,
                y.command,
                y.current,
                y.autocontinue,
                y.x,
                y.y,
            ) && [x.param1, x.param2, x.param3, x.param4, x.z].map(f)
                == [y.param1, y.param2, y.param3, y.param4, y.z].map(f)
        })
}

#[test]
fn qgc_upload_is_accepted_and_downloads_back_identically() {
    let mut s = service();
    let items = plan(&[1.0, 2.0, 1.5]);
    let r = upload(&mut s, 0.0, QGC, &items);
    let ack = expect_ack(&r, QGC, R::MAV_MISSION_ACCEPTED);
    assert_eq!(ack.opaque_id, s.mission().id());
    assert_ne!(ack.opaque_id, 0);
    assert_eq!(
        r.events,
        vec![MissionEvent::Changed {
            change_count: 1,
            mission_id: s.mission().id()
        }]
    );
    assert_eq!(s.change_count(), 1);
    assert!(same(s.mission().items(), &items));
    // Download: COUNT with the mission id, then every item as MISSION_ITEM_INT.
    match only(
        &s.handle(1.0, QGC, &request_list(T::MAV_MISSION_TYPE_MISSION)),
        QGC,
    ) {
        MavMessage::MISSION_COUNT(d) => {
            assert_eq!((d.count, d.opaque_id), (5, s.mission().id()));
            assert_eq!((d.target_system, d.target_component), QGC);
        }
        other => panic!("{other:?}"),
    }
    let mut back = Vec::new();
    for seq in 0..5 {
        match only(&s.handle(1.0, QGC, &request_int(seq)), QGC) {
            MavMessage::MISSION_ITEM_INT(d) => {
                assert_eq!((d.target_system, d.target_component), QGC);
                back.push(MissionItem::from_mavlink_int(&d));
            }
            other => panic!("{other:?}"),
        }
    }
    assert!(same(&back, &items));
    // Beyond the end: a specific refusal, not silence.
    expect_ack(
        &s.handle(1.0, QGC, &request_int(5)),
        QGC,
        R::MAV_MISSION_INVALID_SEQUENCE,
    );
    // The GCS's closing ACK changes nothing.
    let r = s.handle(1.1, QGC, &gcs_ack(R::MAV_MISSION_ACCEPTED));
    assert!(r.out.is_empty() && r.events.is_empty());
    assert_eq!(s.change_count(), 1);
}

#[test]
fn legacy_mission_item_upload_and_mission_request_download() {
    let mut s = service();
    let items = plan(&[3.0]);
    let mut r = s.handle(
        0.0,
        MAVSDK,
        &count(items.len() as u16, T::MAV_MISSION_TYPE_MISSION),
    );
    for (i, it) in items.iter().enumerate() {
        expect_request(&r, MAVSDK, i as u16);
        r = s.handle(0.1, MAVSDK, &legacy_item_msg(it));
    }
    expect_ack(&r, MAVSDK, R::MAV_MISSION_ACCEPTED);
    // Float degrees are rounded to f32: positions within ~1 m, depths exact.
    let got = s.mission().items();
    assert_eq!(got.len(), 3);
    assert!((got[2].x - items[2].x).abs() < 100);
    assert_eq!(got[2].z, -3.0);
    let legacy_request = MavMessage::MISSION_REQUEST(MISSION_REQUEST_DATA {
        seq: 2,
        target_system: US.0,
        target_component: US.1,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    });
    // Answered as ArduPilot does: MISSION_ITEM ...
    match only(&s.handle(1.0, MAVSDK, &legacy_request), MAVSDK) {
        MavMessage::MISSION_ITEM(d) => assert_eq!((d.seq, d.z), (2, -3.0)),
        other => panic!("{other:?}"),
    }
    // ... or as mavlink.io recommends when configured.
    let mut s2 = MissionService::with_mission(
        TransferConfig {
            legacy_request_answer_int: true,
            ..TransferConfig::default()
        },
        s.mission().clone(),
    );
    assert_eq!(s2.change_count(), 0);
    match only(&s2.handle(1.0, MAVSDK, &legacy_request), MAVSDK) {
        MavMessage::MISSION_ITEM_INT(d) => assert_eq!(d.seq, 2),
        other => panic!("{other:?}"),
    }
}

/// Every refusal arrives as the specific MISSION_ACK at the bad item, and the old mission stays.
#[test]
fn refused_uploads_keep_the_old_mission() {
    let wp = |z: f64| MissionItem {
        z,
        ..MissionItem::waypoint(2, 0.0, 0.0)
    };
    let cases: Vec<(MissionItem, R)> = vec![
        (
            MissionItem {
                command: 22,
                ..wp(-1.0)
            },
            R::MAV_MISSION_UNSUPPORTED,
        ),
        (
            MissionItem {
                frame: frame::GLOBAL,
                ..wp(-1.0)
            },
            R::MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (
            MissionItem {
                frame: frame::LOCAL_NED,
                ..wp(-1.0)
            },
            R::MAV_MISSION_UNSUPPORTED_FRAME,
        ),
        (wp(1.0), R::MAV_MISSION_INVALID_PARAM7),
        (wp(-10.5), R::MAV_MISSION_INVALID_PARAM7),
        (wp(f64::NAN), R::MAV_MISSION_INVALID_PARAM7),
        (
            MissionItem {
                param1: f64::NAN,
                ..wp(-1.0)
            },
            R::MAV_MISSION_INVALID_PARAM1,
        ),
        (
            MissionItem::change_speed(2, 7.0, 0.1),
            R::MAV_MISSION_INVALID_PARAM1,
        ),
        (
            MissionItem::change_speed(2, SPEED_TYPE_DESCENT, f64::NAN),
            R::MAV_MISSION_INVALID_PARAM2,
        ),
    ];
    for (bad, code) in cases {
        let mut s = service();
        let good = plan(&[1.0, 2.0]);
        expect_ack(
            &upload(&mut s, 0.0, QGC, &good),
            QGC,
            R::MAV_MISSION_ACCEPTED,
        );
        let before = s.mission().clone();
        let mut items = plan(&[1.0, 2.0, 3.0]);
        items[2] = bad;
        let mut r = s.handle(
            10.0,
            QGC,
            &count(items.len() as u16, T::MAV_MISSION_TYPE_MISSION),
        );
        for it in &items[..2] {
            r = s.handle(10.1, QGC, &item_msg(it));
        }
        expect_request(&r, QGC, 2);
        let r = s.handle(10.2, QGC, &item_msg(&items[2]));
        expect_ack(&r, QGC, code);
        match &r.events[..] {
            [MissionEvent::UploadRefused { from, refusal }] => {
                assert_eq!((*from, refusal.seq, refusal.result), (QGC, 2, code));
                assert!(!refusal.reason.is_empty());
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(s.mission(), &before, "{code:?}: old mission kept");
        assert_eq!(s.change_count(), 1);
        assert!(!s.upload_in_progress());
        // The rest of the abandoned upload is refused, and a resent bad item gets the same code.
        expect_ack(&s.handle(10.3, QGC, &item_msg(&items[2])), QGC, code);
        expect_ack(
            &s.handle(10.3, QGC, &item_msg(&items[3])),
            QGC,
            R::MAV_MISSION_ERROR,
        );
        assert_eq!(s.mission(), &before);
    }
}

#[test]
fn too_many_items_is_no_space_and_count_zero_clears() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    let r = s.handle(1.0, QGC, &count(51, T::MAV_MISSION_TYPE_MISSION));
    expect_ack(&r, QGC, R::MAV_MISSION_NO_SPACE);
    assert_eq!(s.mission().len(), 3);
    let r = s.handle(2.0, QGC, &count(0, T::MAV_MISSION_TYPE_MISSION));
    expect_ack(&r, QGC, R::MAV_MISSION_ACCEPTED);
    assert!(s.mission().is_empty());
    assert!(matches!(
        r.events[..],
        [MissionEvent::Changed {
            change_count: 2,
            mission_id: 0
        }]
    ));
}

#[test]
fn out_of_order_items_are_re_requested_and_duplicates_dropped_without_an_echo() {
    let mut s = service();
    let items = plan(&[1.0, 2.0]);
    let r = s.handle(0.0, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION));
    expect_request(&r, QGC, 0);
    expect_request(&s.handle(0.1, QGC, &item_msg(&items[0])), QGC, 1);
    // Skipped ahead: drop, ask for 1 again.
    expect_request(&s.handle(0.2, QGC, &item_msg(&items[2])), QGC, 1);
    // Duplicate of 0 (a slow GCS answering a repeated request): dropped, and no new request,
    // or every echo would bring another; the timer repeats the request for 1.
    assert!(s.handle(0.3, QGC, &item_msg(&items[0])).out.is_empty());
    assert!(s.poll(1.0).out.is_empty(), "within the re-request interval");
    expect_request(&s.poll(1.25), QGC, 1);
    expect_request(&s.handle(1.3, QGC, &item_msg(&items[1])), QGC, 2);
    expect_request(&s.handle(1.4, QGC, &item_msg(&items[2])), QGC, 3);
    expect_ack(
        &s.handle(1.5, QGC, &item_msg(&items[3])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    assert!(same(s.mission().items(), &items));
}

#[test]
fn silence_brings_re_requests_then_a_cancel_that_keeps_the_old_mission() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    let before = s.mission().clone();
    let items = plan(&[4.0, 5.0]);
    s.handle(100.0, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION));
    expect_request(&s.handle(100.1, QGC, &item_msg(&items[0])), QGC, 1);
    assert!(
        s.poll(100.6).out.is_empty(),
        "nothing before the re-request interval"
    );
    expect_request(&s.poll(101.2), QGC, 1);
    assert!(s.poll(101.5).out.is_empty());
    expect_request(&s.poll(102.3), QGC, 1);
    // An item resets the inactivity clock.
    expect_request(&s.handle(105.0, QGC, &item_msg(&items[1])), QGC, 2);
    for k in 1..8 {
        let r = s.poll(105.0 + k as f64);
        expect_request(&r, QGC, 2);
        assert!(r.events.is_empty());
    }
    let r = s.poll(113.0);
    expect_ack(&r, QGC, R::MAV_MISSION_OPERATION_CANCELLED);
    assert!(matches!(
        r.events[..],
        [MissionEvent::UploadCancelled { from: QGC, .. }]
    ));
    assert_eq!(s.mission(), &before);
    assert_eq!(s.change_count(), 1);
    assert!(!s.upload_in_progress());
    assert!(s.poll(200.0).out.is_empty());
}

#[test]
fn gcs_cancel_keeps_the_old_mission() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    let before = s.mission().clone();
    s.handle(1.0, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION));
    s.handle(1.1, QGC, &item_msg(&plan(&[6.0, 7.0])[0]));
    let r = s.handle(1.2, QGC, &gcs_ack(R::MAV_MISSION_OPERATION_CANCELLED));
    assert!(matches!(
        r.events[..],
        [MissionEvent::UploadCancelled { from: QGC, .. }]
    ));
    assert!(!s.upload_in_progress());
    assert_eq!(s.mission(), &before);
}

#[test]
fn a_second_gcs_is_denied_during_an_upload_and_served_the_old_mission() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    let old = s.mission().clone();
    let new_items = plan(&[2.0, 3.0]);
    expect_request(
        &s.handle(10.0, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION)),
        QGC,
        0,
    );
    // MAVSDK tries to upload too: DENIED, QGC's upload unaffected.
    let r = s.handle(10.05, MAVSDK, &count(2, T::MAV_MISSION_TYPE_MISSION));
    expect_ack(&r, MAVSDK, R::MAV_MISSION_DENIED);
    assert!(matches!(
        r.events[..],
        [MissionEvent::UploadDenied {
            from: MAVSDK,
            busy_with: QGC
        }]
    ));
    expect_ack(
        &s.handle(10.06, MAVSDK, &item_msg(&new_items[0])),
        MAVSDK,
        R::MAV_MISSION_DENIED,
    );
    expect_ack(
        &s.handle(10.07, MAVSDK, &clear_all(T::MAV_MISSION_TYPE_MISSION)),
        MAVSDK,
        R::MAV_MISSION_DENIED,
    );
    // MAVSDK downloads meanwhile: it sees the old, consistent mission.
    match only(
        &s.handle(10.08, MAVSDK, &request_list(T::MAV_MISSION_TYPE_MISSION)),
        MAVSDK,
    ) {
        MavMessage::MISSION_COUNT(d) => assert_eq!(d.count as usize, old.len()),
        other => panic!("{other:?}"),
    }
    match only(&s.handle(10.09, MAVSDK, &request_int(2)), MAVSDK) {
        MavMessage::MISSION_ITEM_INT(d) => assert_eq!(d.z, -1.0),
        other => panic!("{other:?}"),
    }
    let mut r = Reply::default();
    for (i, it) in new_items.iter().enumerate() {
        r = s.handle(10.1 + 0.01 * i as f64, QGC, &item_msg(it));
    }
    expect_ack(&r, QGC, R::MAV_MISSION_ACCEPTED);
    assert!(same(s.mission().items(), &new_items));
    // Now MAVSDK may upload.
    let r = upload(&mut s, 20.0, MAVSDK, &plan(&[0.5]));
    expect_ack(&r, MAVSDK, R::MAV_MISSION_ACCEPTED);
    assert_eq!(s.mission().len(), 3);
    assert_eq!(s.change_count(), 3);
}

#[test]
fn an_abandoned_upload_frees_the_service_for_another_gcs_after_the_timeout() {
    let mut s = service();
    s.handle(0.0, QGC, &count(3, T::MAV_MISSION_TYPE_MISSION));
    expect_ack(
        &s.handle(3.0, MAVSDK, &count(3, T::MAV_MISSION_TYPE_MISSION)),
        MAVSDK,
        R::MAV_MISSION_DENIED,
    );
    expect_ack(&s.poll(8.0), QGC, R::MAV_MISSION_OPERATION_CANCELLED);
    expect_ack(
        &upload(&mut s, 8.5, MAVSDK, &plan(&[1.0])),
        MAVSDK,
        R::MAV_MISSION_ACCEPTED,
    );
}

#[test]
fn the_same_gcs_restarting_its_upload_starts_over() {
    let mut s = service();
    let items = plan(&[1.0, 2.0]);
    s.handle(0.0, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION));
    s.handle(0.1, QGC, &item_msg(&items[0]));
    // QGC resends MISSION_COUNT (its 1.5 s timeout): start again at 0, no DENIED.
    expect_request(
        &s.handle(1.6, QGC, &count(4, T::MAV_MISSION_TYPE_MISSION)),
        QGC,
        0,
    );
    expect_ack(
        &upload(&mut s, 2.0, QGC, &items),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    assert_eq!(s.change_count(), 1);
}

#[test]
fn a_lost_final_ack_is_repeated_without_a_second_change() {
    let mut s = service();
    let items = plan(&[1.0]);
    expect_ack(
        &upload(&mut s, 0.0, MAVSDK, &items),
        MAVSDK,
        R::MAV_MISSION_ACCEPTED,
    );
    let r = s.handle(0.6, MAVSDK, &item_msg(&items[2]));
    let ack = expect_ack(&r, MAVSDK, R::MAV_MISSION_ACCEPTED);
    assert_eq!(ack.opaque_id, s.mission().id());
    assert!(r.events.is_empty());
    assert_eq!(s.change_count(), 1);
}

#[test]
fn fence_and_rally_are_empty_plans() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    for t in [T::MAV_MISSION_TYPE_FENCE, T::MAV_MISSION_TYPE_RALLY] {
        match only(&s.handle(1.0, QGC, &request_list(t)), QGC) {
            MavMessage::MISSION_COUNT(d) => assert_eq!((d.count, d.mission_type), (0, t)),
            other => panic!("{other:?}"),
        }
        let d = expect_ack(
            &s.handle(1.0, QGC, &count(0, t)),
            QGC,
            R::MAV_MISSION_ACCEPTED,
        );
        assert_eq!(d.mission_type, t);
        expect_ack(
            &s.handle(1.0, QGC, &count(4, t)),
            QGC,
            R::MAV_MISSION_UNSUPPORTED,
        );
        expect_ack(
            &s.handle(1.0, QGC, &clear_all(t)),
            QGC,
            R::MAV_MISSION_ACCEPTED,
        );
        let fence_item = MavMessage::MISSION_ITEM_INT(MISSION_ITEM_INT_DATA {
            target_system: 1,
            target_component: 1,
            mission_type: t,
            ..MISSION_ITEM_INT_DATA::default()
        });
        expect_ack(
            &s.handle(1.0, QGC, &fence_item),
            QGC,
            R::MAV_MISSION_UNSUPPORTED,
        );
    }
    assert_eq!(s.mission().len(), 3, "the mission is untouched");
    assert_eq!(s.change_count(), 1);
}

#[test]
fn clear_all_clears_once() {
    let mut s = service();
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    let r = s.handle(1.0, QGC, &clear_all(T::MAV_MISSION_TYPE_MISSION));
    expect_ack(&r, QGC, R::MAV_MISSION_ACCEPTED);
    assert!(matches!(
        r.events[..],
        [MissionEvent::Changed {
            change_count: 2,
            mission_id: 0
        }]
    ));
    assert!(s.mission().is_empty());
    let r = s.handle(2.0, QGC, &clear_all(T::MAV_MISSION_TYPE_ALL));
    expect_ack(&r, QGC, R::MAV_MISSION_ACCEPTED);
    assert!(r.events.is_empty(), "already empty: nothing to persist");
    assert_eq!(s.change_count(), 2);
    match only(
        &s.handle(3.0, QGC, &request_list(T::MAV_MISSION_TYPE_MISSION)),
        QGC,
    ) {
        MavMessage::MISSION_COUNT(d) => assert_eq!(d.count, 0),
        other => panic!("{other:?}"),
    }
}

#[test]
fn set_current_is_checked() {
    let mut s = service();
    let set = |seq| {
        MavMessage::MISSION_SET_CURRENT(MISSION_SET_CURRENT_DATA {
            seq,
            target_system: 1,
            target_component: 1,
        })
    };
    assert!(matches!(
        s.handle(0.0, QGC, &set(1)).events[..],
        [MissionEvent::SetCurrentRefused { seq: 1, .. }]
    ));
    expect_ack(
        &upload(&mut s, 0.0, QGC, &plan(&[1.0, 2.0])),
        QGC,
        R::MAV_MISSION_ACCEPTED,
    );
    assert_eq!(
        s.handle(1.0, QGC, &set(3)).events,
        vec![MissionEvent::SetCurrent { seq: 3 }]
    );
    for bad in [0, 1, 4, 999] {
        // home, a DO_CHANGE_SPEED, beyond the end
        let ev = s.set_current(bad);
        assert!(
            matches!(ev, MissionEvent::SetCurrentRefused { .. }),
            "{bad}: {ev:?}"
        );
    }
}

#[test]
fn messages_for_others_and_nan_times_are_ignored() {
    let mut s = service();
    let other = MavMessage::MISSION_COUNT(MISSION_COUNT_DATA {
        count: 3,
        target_system: 2,
        target_component: 1,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
        opaque_id: 0,
    });
    assert!(s.handle(0.0, QGC, &other).out.is_empty());
    let gimbal = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 1,
        target_component: 154,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    });
    assert!(s.handle(0.0, QGC, &gimbal).out.is_empty());
    // Broadcast targets (0) are for us.
    let broadcast = MavMessage::MISSION_REQUEST_LIST(MISSION_REQUEST_LIST_DATA {
        target_system: 0,
        target_component: 0,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    });
    assert_eq!(s.handle(0.0, QGC, &broadcast).out.len(), 1);
    assert!(s
        .handle(f64::NAN, QGC, &count(3, T::MAV_MISSION_TYPE_MISSION))
        .out
        .is_empty());
    assert!(!s.upload_in_progress());
    s.handle(1.0, QGC, &count(3, T::MAV_MISSION_TYPE_MISSION));
    assert!(s.poll(f64::NAN).out.is_empty());
    assert!(s.upload_in_progress());
}

/// Every message the service emits survives real MAVLink 2 framing.
#[test]
fn outgoing_messages_encode_and_decode_as_mavlink2() {
    let mut s = service();
    let mut sent: Vec<Outgoing> = Vec::new();
    let items = plan(&[1.0]);
    let mut r = s.handle(0.0, QGC, &count(3, T::MAV_MISSION_TYPE_MISSION));
    for it in &items {
        sent.append(&mut r.out);
        r = s.handle(0.1, QGC, &item_msg(it));
    }
    sent.extend(r.out);
    sent.extend(
        s.handle(1.0, QGC, &request_list(T::MAV_MISSION_TYPE_MISSION))
            .out,
    );
    sent.extend(s.handle(1.0, QGC, &request_int(2)).out);
    sent.extend(
        s.handle(1.0, QGC, &request_list(T::MAV_MISSION_TYPE_FENCE))
            .out,
    );
    assert_eq!(sent.len(), 7);
    for o in sent {
        let mut buf = Vec::new();
        let header = mavlink::MavHeader {
            system_id: 1,
            component_id: 1,
            sequence: 0,
        };
        mavlink::write_v2_msg(&mut buf, header, &o.msg).unwrap();
        let mut reader = mavlink::MavlinkReader::new(&buf[..]);
        let (_, back): (_, MavMessage) = reader.read_any_message().unwrap();
        assert_eq!(format!("{back:?}"), format!("{:?}", o.msg));
    }
}

/// rust-mavlink cannot parse an item whose command or frame its dialect does not know; the shell
/// decodes the payload itself and the item still gets the specific refusal.
#[test]
fn items_the_dialect_cannot_parse_get_the_specific_refusal() {
    use mavlink::{MavlinkVersion, MessageData};
    for (offset, value, code) in [
        (
            30,
            9999u16.to_le_bytes().to_vec(),
            R::MAV_MISSION_UNSUPPORTED,
        ),
        (34, vec![77u8], R::MAV_MISSION_UNSUPPORTED_FRAME),
    ] {
        let mut s = service();
        expect_ack(
            &upload(&mut s, 0.0, QGC, &plan(&[1.0])),
            QGC,
            R::MAV_MISSION_ACCEPTED,
        );
        let before = s.mission().clone();
        s.handle(1.0, QGC, &count(2, T::MAV_MISSION_TYPE_MISSION));
        expect_request(&s.handle(1.1, QGC, &item_msg(&plan(&[])[0])), QGC, 1);
        let d = MissionItem::waypoint(1, 1.0, 0.0).to_mavlink_int(US, T::MAV_MISSION_TYPE_MISSION);
        let mut buf = [0u8; 64];
        let n = d.ser(MavlinkVersion::V2, &mut buf);
        buf[offset..offset + value.len()].copy_from_slice(&value);
        assert!(MISSION_ITEM_INT_DATA::deser(MavlinkVersion::V2, &buf[..n]).is_err());
        let raw = RawMissionItem::decode(&buf[..n]).unwrap();
        assert_eq!((raw.target, raw.item.seq, raw.item.z), (US, 1, -1.0));
        expect_ack(&s.handle_raw_item(1.2, QGC, &raw), QGC, code);
        assert_eq!(s.mission(), &before);
        assert!(!s.upload_in_progress());
    }
    assert!(
        RawMissionItem::decode(&[0u8; 39]).is_none(),
        "longer than the message"
    );
    let mut bad_type = [0u8; 38];
    bad_type[37] = 9;
    assert!(
        RawMissionItem::decode(&bad_type).is_none(),
        "unknown mission_type"
    );
    // A trimmed MAVLink 2 payload is zero-padded.
    assert_eq!(RawMissionItem::decode(&[0u8; 4]).unwrap().item.command, 0);
}

#[test]
fn partial_lists_are_answered_unsupported() {
    let mut s = service();
    let write = MavMessage::MISSION_WRITE_PARTIAL_LIST(MISSION_WRITE_PARTIAL_LIST_DATA {
        start_index: 1,
        end_index: 2,
        target_system: 1,
        target_component: 1,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    });
    expect_ack(&s.handle(0.0, QGC, &write), QGC, R::MAV_MISSION_UNSUPPORTED);
    let read = MavMessage::MISSION_REQUEST_PARTIAL_LIST(MISSION_REQUEST_PARTIAL_LIST_DATA {
        start_index: 0,
        end_index: 1,
        target_system: 1,
        target_component: 1,
        mission_type: T::MAV_MISSION_TYPE_MISSION,
    });
    expect_ack(&s.handle(0.0, QGC, &read), QGC, R::MAV_MISSION_UNSUPPORTED);
    assert_eq!(s.change_count(), 0);
}

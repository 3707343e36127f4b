//! ByteLink over real loopback sockets and a pty pair: peers come and go, the link survives and
//! reports it.

use std::time::Duration;

use depthpilot_link::{ByteLink, FrameEncoder, FramedLink, LinkAddress, LinkEvent};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::time::timeout;

const WAIT: Duration = Duration::from_secs(5);

fn addr(s: &str) -> LinkAddress {
    s.parse().expect("address")
}

async fn recv_some(link: &mut ByteLink) -> Vec<u8> {
    let mut buf = [0u8; 2048];
    let n = timeout(WAIT, link.recv(&mut buf))
        .await
        .expect("recv timed out")
        .expect("recv");
    buf[..n].to_vec()
}

#[tokio::test]
async fn tcpin_serves_one_client_then_the_next() {
    let mut link = ByteLink::open(&addr("tcpin:127.0.0.1:0")).await.unwrap();
    let local = link.local_addr().unwrap();
    assert!(!link.is_up());
    link.send(b"nobody").await.unwrap();
    assert_eq!(link.dropped_bytes(), 6);

    let mut first = TcpStream::connect(local).await.unwrap();
    first.write_all(b"hello").await.unwrap();
    assert_eq!(recv_some(&mut link).await, b"hello");
    let events = link.take_events();
    assert!(
        matches!(events.as_slice(), [LinkEvent::Up { .. }]),
        "{events:?}"
    );
    link.send(b"back").await.unwrap();
    let mut got = [0u8; 4];
    first.read_exact(&mut got).await.unwrap();
    assert_eq!(&got, b"back");
    drop(first);

    let mut second = TcpStream::connect(local).await.unwrap();
    second.write_all(b"again").await.unwrap();
    assert_eq!(recv_some(&mut link).await, b"again");
    let events = link.take_events();
    assert!(
        matches!(
            events.as_slice(),
            [LinkEvent::Down { .. }, LinkEvent::Up { .. }]
        ),
        "{events:?}"
    );
}

#[tokio::test]
async fn tcpout_reconnects_after_the_server_drops_it() {
    // Reserve a port, then start without a server: the link must keep trying, not fail.
    let probe = TcpListener::bind("127.0.0.1:0").await.unwrap();
    let port = probe.local_addr().unwrap().port();
    drop(probe);
    let mut link = ByteLink::open(&addr(&format!("tcpout:127.0.0.1:{port}")))
        .await
        .unwrap();
    assert!(!link.is_up());
    assert!(link
        .take_events()
        .iter()
        .any(|e| matches!(e, LinkEvent::ConnectFailed { .. })));

    let server = TcpListener::bind(("127.0.0.1", port)).await.unwrap();
    let reader = tokio::spawn(async move {
        let mut link = link;
        let got = recv_some(&mut link).await;
        (link, got)
    });
    let (mut conn, _) = timeout(WAIT, server.accept()).await.unwrap().unwrap();
    conn.write_all(b"one").await.unwrap();
    let (mut link, got) = reader.await.unwrap();
    assert_eq!(got, b"one");
    assert!(link.is_up());
    drop(conn);

    let reader = tokio::spawn(async move {
        let got = recv_some(&mut link).await;
        (link, got)
    });
    let (mut conn, _) = timeout(WAIT, server.accept()).await.unwrap().unwrap();
    conn.write_all(b"two").await.unwrap();
    let (mut link, got) = reader.await.unwrap();
    assert_eq!(got, b"two");
    let events = link.take_events();
    assert!(
        events.iter().any(|e| matches!(e, LinkEvent::Down { .. }))
            && matches!(events.last(), Some(LinkEvent::Up { .. })),
        "{events:?}"
    );
}

#[tokio::test]
async fn udpin_replies_to_the_last_sender() {
    let mut link = ByteLink::open(&addr("udpin:127.0.0.1:0")).await.unwrap();
    let local = link.local_addr().unwrap();
    let a = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let b = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    a.send_to(b"from a", local).await.unwrap();
    assert_eq!(recv_some(&mut link).await, b"from a");
    b.send_to(b"from b", local).await.unwrap();
    assert_eq!(recv_some(&mut link).await, b"from b");
    assert_eq!(link.peer(), Some(b.local_addr().unwrap()));
    link.send(b"reply").await.unwrap();
    let mut buf = [0u8; 16];
    let (n, _) = timeout(WAIT, b.recv_from(&mut buf)).await.unwrap().unwrap();
    assert_eq!(&buf[..n], b"reply");
    assert_eq!(link.take_events().len(), 2);
}

#[tokio::test]
async fn udpout_sends_and_hears_replies() {
    let server = UdpSocket::bind("127.0.0.1:0").await.unwrap();
    let target = server.local_addr().unwrap();
    let mut link = ByteLink::open(&LinkAddress::UdpOut(target)).await.unwrap();
    link.send(b"ping").await.unwrap();
    let mut buf = [0u8; 16];
    let (n, from) = timeout(WAIT, server.recv_from(&mut buf))
        .await
        .unwrap()
        .unwrap();
    assert_eq!(&buf[..n], b"ping");
    server.send_to(b"pong", from).await.unwrap();
    assert_eq!(recv_some(&mut link).await, b"pong");
}

#[tokio::test]
async fn framed_links_exchange_messages_over_a_pty_pair() {
    let Ok((a, b)) = tokio_serial::SerialStream::pair() else {
        eprintln!("skipping: no pseudo-terminals on this machine");
        return;
    };
    let serial = LinkAddress::Serial {
        device: "pty".into(),
        baud: 115_200,
    };
    let mut left = FramedLink::new(
        ByteLink::from_serial(serial.clone(), a),
        FrameEncoder::new(255, 190),
    );
    let mut right = FramedLink::new(ByteLink::from_serial(serial, b), FrameEncoder::new(1, 1));
    let msg = MavMessage::MANUAL_CONTROL(apm::MANUAL_CONTROL_DATA {
        target: 1,
        z: 300,
        ..Default::default()
    });
    left.send(&msg).await.unwrap();
    left.send(&msg).await.unwrap();
    for seq in 0..2u8 {
        let frame = timeout(WAIT, right.recv()).await.unwrap().unwrap();
        assert_eq!(frame.message, msg);
        assert_eq!(frame.header.system_id, 255);
        assert_eq!(frame.header.component_id, 190);
        assert_eq!(frame.header.sequence, seq);
    }
}

#[tokio::test]
async fn sim_address_has_no_transport() {
    let err = ByteLink::open(&LinkAddress::Sim).await.unwrap_err();
    assert_eq!(err.kind(), std::io::ErrorKind::Unsupported);
}

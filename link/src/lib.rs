//! depthpilot-link: where MAVLink bytes come from and go to, and how they are framed.
//!
//! Used by the daemon (vehicle link and GCS links), its tools and the simulator binary:
//! - [`LinkAddress`]: `udpin:H:P`, `udpout:H:P`, `tcpin:H:P`, `tcpout:H:P` (alias `tcp:H:P`),
//!   `serial:DEV:BAUD`, `sim:`; parsed with [`str::parse`], printed back canonically.
//! - [`ByteLink`]: an async raw-byte transport over tokio that survives peers coming and going and
//!   reports that as [`LinkEvent`]s.
//! - [`FrameParser`]: splits a byte stream into MAVLink 1/2 frames of the ardupilotmega dialect
//!   (pure, no I/O); [`FrameEncoder`]: writes MAVLink 2 frames with a per-link sequence counter;
//!   [`frame_len`]: a frame's length from its header, the one place it is computed.
//! - [`FramedLink`]: the three together, message in, message out.
//! - [`signing`]: MAVLink 2 signing of a link: verification, replay refusal, signed output.
//! - [`messages`]: the messages every ground-station role sends (HEARTBEAT, COMMAND_LONG).
//!
//! # Why not rust-mavlink's own reader, connections and `SigningData`
//! The wire format (CRC, serialisation, the signature's SHA-256) is the mavlink crate's. Its
//! readers and connections are not used, for behaviours they lack (each pinned by a test here):
//! - A CRC-valid frame whose payload the dialect cannot decode (COMMAND_LONG of an unknown
//!   command id) is an error there and its bytes are gone; the daemon must still answer it with
//!   COMMAND_ACK(UNSUPPORTED) to its sender, so [`FrameParser`] keeps it as [`Parsed::Undecodable`]
//!   ([`RawFrame`]) (`tests::mavlink_reader_loses_undecodable_frames`).
//! - A pure push parser: bytes in, frames out, no `Read` behind it, so the daemon's GCS port, the
//!   lockstep rig and the fuzz targets drive it without sockets or blocking.
//! - Signing needs an injected clock (replay windows tested deterministically) and a per-type
//!   filter (unsigned heartbeats and read-only requests accepted); `SigningData` reads
//!   `SystemTime` inside and accepts or refuses unsigned frames wholesale (see [`signing`]).
//! - The connections' transports have no reconnect with backoff, no peer events, and no
//!   serial device hot-plug ([`ByteLink`]).

use std::collections::VecDeque;
use std::fmt;
use std::future::Future;
use std::io;
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, ToSocketAddrs};
use std::pin::Pin;
use std::str::FromStr;
use std::time::Duration;

use mavlink::dialects::ardupilotmega::MavMessage;
use mavlink::{MAVLinkV2MessageRaw, MavHeader, MavlinkVersion, Message};
use tokio::io::{AsyncReadExt, AsyncWriteExt};
use tokio::net::{TcpListener, TcpStream, UdpSocket};
use tokio::time::Instant;

pub mod messages;
pub mod signing;

// ---------------------------------------------------------------------------------------------
// Addresses
// ---------------------------------------------------------------------------------------------

/// Where a link connects or listens.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkAddress {
    /// Bind here; reply to the last peer that sent a datagram.
    UdpIn(SocketAddr),
    /// Send datagrams to this address; receive the replies.
    UdpOut(SocketAddr),
    /// Listen here; serve one client at a time.
    TcpIn(SocketAddr),
    /// Connect to this address; reconnect with backoff when it drops.
    TcpOut(SocketAddr),
    /// A serial device at a baud rate.
    Serial { device: String, baud: u32 },
    /// The bundled simulator, in-process (no transport; the caller drives the lockstep API).
    Sim,
}

/// Why a link address string was refused.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
pub enum AddressProblem {
    #[error("expected SCHEME:..., one of udpin, udpout, tcpin, tcpout, tcp, serial, sim")]
    MissingScheme,
    #[error("unknown scheme `{0}` (use udpin, udpout, tcpin, tcpout, tcp, serial or sim)")]
    UnknownScheme(String),
    #[error("expected HOST:PORT after the scheme")]
    MissingPort,
    #[error("port `{0}` is not a number in 0..=65535")]
    BadPort(String),
    #[error("an outgoing link needs a host")]
    EmptyHost,
    #[error("host `{0}` does not resolve")]
    Unresolvable(String),
    #[error("expected serial:DEVICE:BAUD")]
    EmptyDevice,
    #[error("baud `{0}` is not a positive integer")]
    BadBaud(String),
    #[error("`sim:` takes no argument")]
    SimArgument,
}

/// A refused link address: the input and a one-line reason.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("bad link address `{input}`: {problem}")]
pub struct LinkAddressError {
    pub input: String,
    pub problem: AddressProblem,
}

impl LinkAddress {
    /// The socket address of network links, `None` for serial and sim.
    pub fn socket_addr(&self) -> Option<SocketAddr> {
        match self {
            Self::UdpIn(a) | Self::UdpOut(a) | Self::TcpIn(a) | Self::TcpOut(a) => Some(*a),
            Self::Serial { .. } | Self::Sim => None,
        }
    }
}

/// Resolves `host:port`; an empty host (`udpin::14550`) means "all interfaces" for listeners.
fn parse_host_port(rest: &str, listener: bool) -> Result<SocketAddr, AddressProblem> {
    let (host, port) = rest.rsplit_once(':').ok_or(AddressProblem::MissingPort)?;
    let port: u16 = port
        .parse()
        .map_err(|_| AddressProblem::BadPort(port.to_string()))?;
    let host = host
        .strip_prefix('[')
        .and_then(|h| h.strip_suffix(']'))
        .unwrap_or(host);
    if host.is_empty() {
        return if listener {
            Ok(SocketAddr::from((Ipv4Addr::UNSPECIFIED, port)))
        } else {
            Err(AddressProblem::EmptyHost)
        };
    }
    if let Ok(ip) = host.parse::<std::net::IpAddr>() {
        return Ok(SocketAddr::new(ip, port));
    }
    let unresolvable = || AddressProblem::Unresolvable(host.to_string());
    let candidates: Vec<SocketAddr> = (host, port)
        .to_socket_addrs()
        .map_err(|_| unresolvable())?
        .collect();
    // IPv4 first: `localhost` then matches what most ground stations bind.
    candidates
        .iter()
        .find(|a| a.is_ipv4())
        .or(candidates.first())
        .copied()
        .ok_or_else(unresolvable)
}

impl FromStr for LinkAddress {
    type Err = LinkAddressError;

    fn from_str(input: &str) -> Result<Self, Self::Err> {
        let fail = |problem| LinkAddressError {
            input: input.to_string(),
            problem,
        };
        let trimmed = input.trim();
        if trimmed == "sim" {
            return Ok(Self::Sim);
        }
        let (scheme, rest) = trimmed
            .split_once(':')
            .ok_or_else(|| fail(AddressProblem::MissingScheme))?;
        match scheme.to_ascii_lowercase().as_str() {
            "udpin" => parse_host_port(rest, true).map(Self::UdpIn),
            "udpout" | "udp" => parse_host_port(rest, false).map(Self::UdpOut),
            "tcpin" => parse_host_port(rest, true).map(Self::TcpIn),
            "tcpout" | "tcp" => parse_host_port(rest, false).map(Self::TcpOut),
            "serial" => {
                let Some((device, baud)) = rest.rsplit_once(':') else {
                    return Err(fail(AddressProblem::EmptyDevice));
                };
                if device.is_empty() {
                    return Err(fail(AddressProblem::EmptyDevice));
                }
                match baud.parse::<u32>() {
                    Ok(b) if b > 0 => Ok(Self::Serial {
                        device: device.to_string(),
                        baud: b,
                    }),
                    _ => Err(AddressProblem::BadBaud(baud.to_string())),
                }
            }
            "sim" if rest.is_empty() => Ok(Self::Sim),
            "sim" => Err(AddressProblem::SimArgument),
            "" => Err(AddressProblem::MissingScheme),
            other => Err(AddressProblem::UnknownScheme(other.to_string())),
        }
        .map_err(fail)
    }
}

impl fmt::Display for LinkAddress {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::UdpIn(a) => write!(f, "udpin:{a}"),
            Self::UdpOut(a) => write!(f, "udpout:{a}"),
            Self::TcpIn(a) => write!(f, "tcpin:{a}"),
            Self::TcpOut(a) => write!(f, "tcpout:{a}"),
            Self::Serial { device, baud } => write!(f, "serial:{device}:{baud}"),
            Self::Sim => write!(f, "sim:"),
        }
    }
}

// ---------------------------------------------------------------------------------------------
// Raw-byte transport
// ---------------------------------------------------------------------------------------------

/// A change in who is at the other end of a link, for logs and STATUSTEXT.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum LinkEvent {
    /// A peer became reachable: TCP client accepted, TCP connection made, or a new UDP sender.
    Up { peer: SocketAddr },
    /// The peer went away; the link keeps listening or reconnecting.
    Down { peer: SocketAddr, reason: String },
    /// An outgoing TCP connection attempt failed; the next one is in `retry_in`.
    ConnectFailed {
        peer: SocketAddr,
        reason: String,
        retry_in: Duration,
    },
    /// The serial device failed or went away (unplugged, USB re-enumeration); it is reopened
    /// by its path with backoff, silently until it is back.
    DeviceLost { device: String, reason: String },
    /// The serial device was opened again.
    DeviceBack { device: String },
}

impl fmt::Display for LinkEvent {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match self {
            Self::Up { peer } => write!(f, "link up: {peer}"),
            Self::Down { peer, reason } => write!(f, "link down: {peer} ({reason})"),
            Self::ConnectFailed {
                peer,
                reason,
                retry_in,
            } => write!(
                f,
                "connect to {peer} failed ({reason}); retry in {:.1} s",
                retry_in.as_secs_f64()
            ),
            // What matters first: a STATUSTEXT carries 50 characters and device paths are long.
            Self::DeviceLost { device, reason } => {
                write!(f, "serial lost, reopening: {device} ({reason})")
            }
            Self::DeviceBack { device } => write!(f, "serial reopened: {device}"),
        }
    }
}

/// Largest UDP datagram we send: fits an Ethernet MTU without IP fragmentation.
const MAX_DATAGRAM: usize = 1472;
/// A TCP peer that does not take our bytes for this long is dropped.
const TCP_WRITE_TIMEOUT: Duration = Duration::from_secs(2);
const TCP_CONNECT_TIMEOUT: Duration = Duration::from_secs(3);
const RECONNECT_MIN: Duration = Duration::from_millis(250);
const RECONNECT_MAX: Duration = Duration::from_secs(5);

type ConnectFuture = Pin<Box<dyn Future<Output = io::Result<TcpStream>> + Send>>;

enum Transport {
    UdpIn {
        socket: UdpSocket,
        peer: Option<SocketAddr>,
    },
    UdpOut {
        socket: UdpSocket,
        remote: SocketAddr,
    },
    TcpIn {
        listener: TcpListener,
        client: Option<(TcpStream, SocketAddr)>,
    },
    TcpOut {
        remote: SocketAddr,
        stream: Option<TcpStream>,
        // Kept across calls so that `recv` stays cancel-safe in a `select!` loop.
        connecting: Option<ConnectFuture>,
        retry_at: Instant,
        backoff: Duration,
    },
    Serial {
        device: String,
        baud: u32,
        /// `None` while the device is gone and being reopened.
        port: Option<tokio_serial::SerialStream>,
        retry_at: Instant,
        backoff: Duration,
    },
}

/// An async raw-byte link. `recv` is cancel-safe (use it in `select!`); await `send` to the end.
///
/// Peer loss is not an error: a `tcpin` link accepts the next client, a `tcpout` link reconnects
/// with backoff, a `udpin` link answers whoever sent last. Such changes are queued as
/// [`LinkEvent`]s, read them with [`ByteLink::take_events`]. Bytes sent while no peer is there
/// are dropped (and counted). Accepting and reconnecting happen inside `recv`, so keep a `recv`
/// pending (a `select!` loop with a send/tick branch). UDP has no liveness: judge a UDP peer by
/// its heartbeats.
pub struct ByteLink {
    address: LinkAddress,
    transport: Transport,
    events: VecDeque<LinkEvent>,
    dropped_bytes: u64,
}

impl fmt::Debug for ByteLink {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.debug_struct("ByteLink")
            .field("address", &self.address)
            .field("peer", &self.peer())
            .finish()
    }
}

fn connect_future(remote: SocketAddr) -> ConnectFuture {
    Box::pin(async move {
        match tokio::time::timeout(TCP_CONNECT_TIMEOUT, TcpStream::connect(remote)).await {
            Ok(result) => result,
            Err(_) => Err(io::Error::new(io::ErrorKind::TimedOut, "connect timed out")),
        }
    })
}

impl ByteLink {
    /// Binds, listens, connects or opens the device. A `tcpout` peer that is not up yet is not an
    /// error: the link keeps trying. `sim:` has no transport and is refused with `Unsupported`.
    pub async fn open(address: &LinkAddress) -> io::Result<ByteLink> {
        let transport = match address {
            LinkAddress::UdpIn(a) => Transport::UdpIn {
                socket: UdpSocket::bind(a).await?,
                peer: None,
            },
            LinkAddress::UdpOut(a) => {
                let any: SocketAddr = if a.is_ipv4() {
                    (Ipv4Addr::UNSPECIFIED, 0).into()
                } else {
                    (Ipv6Addr::UNSPECIFIED, 0).into()
                };
                Transport::UdpOut {
                    socket: UdpSocket::bind(any).await?,
                    remote: *a,
                }
            }
            LinkAddress::TcpIn(a) => Transport::TcpIn {
                listener: TcpListener::bind(a).await?,
                client: None,
            },
            LinkAddress::TcpOut(a) => Transport::TcpOut {
                remote: *a,
                stream: None,
                connecting: Some(connect_future(*a)),
                retry_at: Instant::now(),
                backoff: RECONNECT_MIN,
            },
            LinkAddress::Serial { device, baud } => Transport::Serial {
                device: device.clone(),
                baud: *baud,
                port: Some(open_serial(device, *baud)?),
                retry_at: Instant::now(),
                backoff: RECONNECT_MIN,
            },
            LinkAddress::Sim => {
                return Err(io::Error::new(
                    io::ErrorKind::Unsupported,
                    "sim: is in-process; drive depthpilot_sim::Simulator directly",
                ))
            }
        };
        let mut link = ByteLink {
            address: address.clone(),
            transport,
            events: VecDeque::new(),
            dropped_bytes: 0,
        };
        // A local tcpout peer usually answers at once: be connected before the first send.
        if matches!(link.transport, Transport::TcpOut { .. }) {
            let _ = tokio::time::timeout(Duration::from_millis(200), link.poll_connect()).await;
        }
        Ok(link)
    }

    /// Wraps an already connected serial stream (e.g. one end of `SerialStream::pair()` in tests).
    pub fn from_serial(address: LinkAddress, port: tokio_serial::SerialStream) -> ByteLink {
        let (device, baud) = match &address {
            LinkAddress::Serial { device, baud } => (device.clone(), *baud),
            _ => (String::new(), 0),
        };
        ByteLink {
            address,
            transport: Transport::Serial {
                device,
                baud,
                port: Some(port),
                retry_at: Instant::now(),
                backoff: RECONNECT_MIN,
            },
            events: VecDeque::new(),
            dropped_bytes: 0,
        }
    }

    /// The address this link was opened with.
    pub fn address(&self) -> &LinkAddress {
        &self.address
    }

    /// The bound local address of network links (useful after binding port 0).
    pub fn local_addr(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::UdpIn { socket, .. } | Transport::UdpOut { socket, .. } => {
                socket.local_addr().ok()
            }
            Transport::TcpIn { listener, .. } => listener.local_addr().ok(),
            Transport::TcpOut { stream, .. } => stream.as_ref().and_then(|s| s.local_addr().ok()),
            Transport::Serial { .. } => None,
        }
    }

    /// The current peer, if any (serial: none, but always up).
    pub fn peer(&self) -> Option<SocketAddr> {
        match &self.transport {
            Transport::UdpIn { peer, .. } => *peer,
            Transport::UdpOut { remote, .. } => Some(*remote),
            Transport::TcpIn { client, .. } => client.as_ref().map(|(_, a)| *a),
            Transport::TcpOut { remote, stream, .. } => stream.as_ref().map(|_| *remote),
            Transport::Serial { .. } => None,
        }
    }

    /// Whether sent bytes currently have somewhere to go.
    pub fn is_up(&self) -> bool {
        match &self.transport {
            Transport::UdpIn { peer, .. } => peer.is_some(),
            Transport::UdpOut { .. } => true,
            Transport::Serial { port, .. } => port.is_some(),
            Transport::TcpIn { client, .. } => client.is_some(),
            Transport::TcpOut { stream, .. } => stream.is_some(),
        }
    }

    /// Link events since the last call, oldest first.
    pub fn take_events(&mut self) -> Vec<LinkEvent> {
        self.events.drain(..).collect()
    }

    /// Bytes given to `send` that had no peer to go to, or were lost with a dropped peer.
    pub fn dropped_bytes(&self) -> u64 {
        self.dropped_bytes
    }

    /// Drives an outgoing TCP connection until it is up. Cancel-safe.
    async fn poll_connect(&mut self) {
        let Transport::TcpOut {
            remote,
            stream,
            connecting,
            retry_at,
            backoff,
        } = &mut self.transport
        else {
            return;
        };
        while stream.is_none() {
            if connecting.is_none() {
                tokio::time::sleep_until(*retry_at).await;
                *connecting = Some(connect_future(*remote));
            }
            let Some(attempt) = connecting.as_mut() else {
                continue;
            };
            let result = attempt.await;
            *connecting = None;
            match result {
                Ok(s) => {
                    let _ = s.set_nodelay(true);
                    *stream = Some(s);
                    *backoff = RECONNECT_MIN;
                    self.events.push_back(LinkEvent::Up { peer: *remote });
                }
                Err(e) => {
                    *retry_at = Instant::now() + *backoff;
                    self.events.push_back(LinkEvent::ConnectFailed {
                        peer: *remote,
                        reason: e.to_string(),
                        retry_in: *backoff,
                    });
                    *backoff = (*backoff * 2).min(RECONNECT_MAX);
                }
            }
        }
    }

    /// Waits for the next bytes from the peer; never returns `Ok(0)`.
    ///
    /// TCP peers that drop are handled inside (accept the next / reconnect); an `Err` means the
    /// local endpoint itself failed (socket or device error). Cancel-safe.
    pub async fn recv(&mut self, buf: &mut [u8]) -> io::Result<usize> {
        if buf.is_empty() {
            return Err(io::Error::new(
                io::ErrorKind::InvalidInput,
                "empty receive buffer",
            ));
        }
        loop {
            match &mut self.transport {
                Transport::UdpIn { socket, peer } => {
                    let (n, from) = socket.recv_from(buf).await?;
                    if *peer != Some(from) {
                        *peer = Some(from);
                        self.events.push_back(LinkEvent::Up { peer: from });
                    }
                    if n > 0 {
                        return Ok(n);
                    }
                }
                Transport::UdpOut { socket, .. } => {
                    let (n, _) = socket.recv_from(buf).await?;
                    if n > 0 {
                        return Ok(n);
                    }
                }
                Transport::TcpIn { listener, client } => match client {
                    None => match listener.accept().await {
                        Ok((s, a)) => {
                            let _ = s.set_nodelay(true);
                            *client = Some((s, a));
                            self.events.push_back(LinkEvent::Up { peer: a });
                        }
                        // Out of file descriptors and the like: wait, then try again.
                        Err(_) => tokio::time::sleep(Duration::from_millis(100)).await,
                    },
                    Some((s, a)) => match read_some(s, buf, "closed by peer").await {
                        Ok(n) => return Ok(n),
                        Err(reason) => {
                            self.events.push_back(LinkEvent::Down { peer: *a, reason });
                            *client = None;
                        }
                    },
                },
                Transport::TcpOut {
                    remote,
                    stream,
                    retry_at,
                    ..
                } => match stream {
                    None => self.poll_connect().await,
                    Some(s) => match read_some(s, buf, "closed by peer").await {
                        Ok(n) => return Ok(n),
                        Err(reason) => {
                            self.events.push_back(LinkEvent::Down {
                                peer: *remote,
                                reason,
                            });
                            *stream = None;
                            *retry_at = Instant::now() + RECONNECT_MIN;
                        }
                    },
                },
                Transport::Serial {
                    device,
                    baud,
                    port,
                    retry_at,
                    backoff,
                } => match port {
                    None => {
                        tokio::time::sleep_until(*retry_at).await;
                        match open_serial(device, *baud) {
                            Ok(p) => {
                                *port = Some(p);
                                *backoff = RECONNECT_MIN;
                                let device = device.clone();
                                self.events.push_back(LinkEvent::DeviceBack { device });
                            }
                            Err(e) => {
                                // Said once when lost; retries stay quiet.
                                tracing::debug!("reopen failed: {e}");
                                *retry_at = Instant::now() + *backoff;
                                *backoff = (*backoff * 2).min(RECONNECT_MAX);
                            }
                        }
                    }
                    Some(p) => match read_some(p, buf, "device closed").await {
                        Ok(n) => return Ok(n),
                        Err(reason) => {
                            let device = device.clone();
                            self.events
                                .push_back(LinkEvent::DeviceLost { device, reason });
                            *port = None;
                            *retry_at = Instant::now() + RECONNECT_MIN;
                        }
                    },
                },
            }
        }
    }

    /// Sends bytes to the current peer. With no peer they are dropped and counted, not an error.
    /// UDP datagrams are cut at MAVLink frame boundaries, at most 1472 bytes each. A TCP peer that
    /// fails or stalls is dropped (a `Down` event). `Err` only for local socket/device errors.
    pub async fn send(&mut self, bytes: &[u8]) -> io::Result<()> {
        if bytes.is_empty() {
            return Ok(());
        }
        // Err(None): no peer, the bytes are dropped; Err(Some(event)): the peer was lost with them.
        let unsent: Result<(), Option<LinkEvent>> = match &mut self.transport {
            Transport::UdpIn { socket, peer } => match peer {
                Some(p) => return send_datagrams(socket, *p, bytes).await,
                None => Err(None),
            },
            Transport::UdpOut { socket, remote } => {
                return send_datagrams(socket, *remote, bytes).await
            }
            Transport::TcpIn { client, .. } => match client {
                None => Err(None),
                Some((s, a)) => {
                    let peer = *a;
                    write_with_timeout(s, bytes).await.map_err(|reason| {
                        *client = None;
                        Some(LinkEvent::Down { peer, reason })
                    })
                }
            },
            Transport::TcpOut {
                remote,
                stream,
                retry_at,
                ..
            } => match stream {
                None => Err(None),
                Some(s) => write_with_timeout(s, bytes).await.map_err(|reason| {
                    *stream = None;
                    *retry_at = Instant::now() + RECONNECT_MIN;
                    Some(LinkEvent::Down {
                        peer: *remote,
                        reason,
                    })
                }),
            },
            Transport::Serial {
                device,
                port,
                retry_at,
                ..
            } => match port {
                None => Err(None),
                Some(p) => p.write_all(bytes).await.map_err(|e| {
                    *port = None;
                    *retry_at = Instant::now() + RECONNECT_MIN;
                    Some(LinkEvent::DeviceLost {
                        device: device.clone(),
                        reason: e.to_string(),
                    })
                }),
            },
        };
        if let Err(event) = unsent {
            self.dropped_bytes += bytes.len() as u64;
            self.events.extend(event);
        }
        Ok(())
    }
}

/// Opens a serial device by path (a udev symlink survives re-enumeration, the device node may
/// not), raw, at `baud`.
fn open_serial(device: &str, baud: u32) -> io::Result<tokio_serial::SerialStream> {
    use tokio_serial::SerialPortBuilderExt;
    tokio_serial::new(device, baud)
        .open_native_async()
        .map_err(|e| io::Error::other(format!("{device}: {e}")))
}

/// Some bytes from `reader`, or why it is gone (`closed` when it closed).
async fn read_some<R: tokio::io::AsyncRead + Unpin>(
    reader: &mut R,
    buf: &mut [u8],
    closed: &str,
) -> Result<usize, String> {
    match reader.read(buf).await {
        Ok(0) => Err(closed.to_string()),
        Ok(n) => Ok(n),
        Err(e) => Err(e.to_string()),
    }
}

async fn write_with_timeout(stream: &mut TcpStream, bytes: &[u8]) -> Result<(), String> {
    match tokio::time::timeout(TCP_WRITE_TIMEOUT, stream.write_all(bytes)).await {
        Ok(Ok(())) => Ok(()),
        Ok(Err(e)) => Err(e.to_string()),
        Err(_) => Err("peer stalled; write timed out".to_string()),
    }
}

async fn send_datagrams(socket: &UdpSocket, to: SocketAddr, bytes: &[u8]) -> io::Result<()> {
    let mut rest = bytes;
    while !rest.is_empty() {
        let n = datagram_len(rest);
        match socket.send_to(&rest[..n], to).await {
            Ok(_) => {}
            // Nobody listening at a udpout address yet: ICMP errors are not local failures.
            Err(e) if e.kind() == io::ErrorKind::ConnectionRefused => {}
            Err(e) => return Err(e),
        }
        rest = &rest[n..];
    }
    Ok(())
}

/// How many leading bytes of `bytes` to put in one datagram: whole frames up to the limit, or a
/// plain cut when the bytes are not a frame sequence (or one frame alone is too long).
fn datagram_len(bytes: &[u8]) -> usize {
    let mut end = 0;
    while end < bytes.len() {
        match frame_len(&bytes[end..]) {
            Some(n) if end + n <= MAX_DATAGRAM && end + n <= bytes.len() => end += n,
            _ => break,
        }
    }
    if end == 0 {
        bytes.len().min(MAX_DATAGRAM)
    } else {
        end
    }
}

/// The total length of the frame that starts at `bytes[0]`, read from its header (no CRC check);
/// `None` when `bytes` does not start with a frame's STX or is too short to tell.
pub fn frame_len(bytes: &[u8]) -> Option<usize> {
    let len = *bytes.get(1)? as usize;
    match bytes[0] {
        mavlink::MAV_STX_V2 => {
            let signed = bytes.get(2)? & mavlink::consts::v2::IFLAG_SIGNED != 0;
            Some(V2_HEADER + len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 })
        }
        mavlink::MAV_STX => Some(V1_HEADER + len + CRC_LEN),
        _ => None,
    }
}

// ---------------------------------------------------------------------------------------------
// Framing
// ---------------------------------------------------------------------------------------------

/// STX plus header bytes of a MAVLink 2 frame (no 32-bit system ids on the wire).
pub(crate) const V2_HEADER: usize = 10;
/// STX plus header bytes of a MAVLink 1 frame.
const V1_HEADER: usize = 6;
pub(crate) const CRC_LEN: usize = 2;
/// Signature of a MAVLink 2 frame: link id + 6 timestamp bytes + 6 signature bytes.
pub const SIGNATURE_LEN: usize = 13;

/// One decoded frame.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub header: MavHeader,
    pub message: MavMessage,
    pub version: MavlinkVersion,
    /// The frame carried a MAVLink 2 signature. It was verified only if the parser has a
    /// verifier ([`FrameParser::set_verifier`]).
    pub signed: bool,
}

/// What the parser has seen, for link-quality reports.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct ParserStats {
    /// Frames decoded and returned.
    pub frames: u64,
    /// Frames of known messages whose CRC did not match.
    pub crc_errors: u64,
    /// Frame-shaped bytes with a message id this dialect does not know.
    pub unknown_messages: u64,
    /// Frames with a valid CRC whose payload would not decode (bad enum value, ...).
    pub decode_errors: u64,
    /// Incomplete candidates given up early because a complete, CRC-valid frame already sits
    /// inside the length they claim (a start byte in garbage; see [`FrameParser`]).
    pub false_starts: u64,
    /// Bytes skipped while looking for a start of frame.
    pub skipped_bytes: u64,
    /// CRC-valid frames refused by the signing check (unsigned, bad signature, replay).
    pub signing_rejects: u64,
    /// Frames cut inside their CRC or signature, with the next frame right behind (dropped).
    pub cut_frames: u64,
}

impl ParserStats {
    /// Frames lost to corruption as a ground station counts them (SYS_STATUS `errors_comm`):
    /// bad CRCs plus frame-shaped bytes of unknown message ids.
    pub fn comm_errors(&self) -> u64 {
        self.crc_errors + self.unknown_messages + self.cut_frames
    }
}

/// Splits a byte stream, fed in arbitrary chunks, into MAVLink 1 and 2 frames (ardupilotmega).
///
/// Partial frames wait for more bytes; garbage is skipped; a candidate frame with a bad CRC is
/// counted and the search resumes one byte after its start, so a real frame hidden behind a
/// false start is not lost. Pure: no I/O, no clock.
///
/// A start byte in garbage claims up to 280 bytes. So that such a false start does not hold up
/// the real frames behind it until that many more bytes arrive (seconds on a quiet link), an
/// incomplete candidate is given up at once when a complete frame with a valid CRC already sits
/// at a later start byte in the buffer (it lies inside the claimed length, so the candidate
/// cannot be a frame as well). The one case this gets wrong is a frame that carries a whole
/// CRC-valid MAVLink frame in its payload (tunnelling) and arrives split: the inner frame is
/// returned and the outer one lost.
#[derive(Debug, Default, Clone)]
pub struct FrameParser {
    buf: Vec<u8>,
    start: usize,
    /// Index in `buf` of a complete, CRC-valid frame found behind an incomplete candidate: every
    /// incomplete candidate before it is a false start (no need to search again).
    resync: Option<usize>,
    stats: ParserStats,
    /// MAVLink 2 signing check (`crate::signing`), applied to every CRC-valid frame.
    verifier: Option<Box<crate::signing::Verifier>>,
}

/// The verdict on the bytes at a start byte, before decoding.
enum Check {
    /// Need more bytes.
    Incomplete,
    /// Not a frame: unknown incompatibility flags (or 32-bit system ids).
    BadFlags,
    /// Not a frame: a message id the dialect does not know (the CRC cannot be checked).
    UnknownId,
    /// Not a frame: the CRC does not match.
    BadCrc,
    /// A whole frame with a valid CRC.
    Valid(Layout),
}

/// Where the parts of a CRC-valid frame are.
#[derive(Debug, Clone, Copy)]
struct Layout {
    version: MavlinkVersion,
    header_len: usize,
    msgid: u32,
    signed: bool,
    /// Header, payload, CRC and signature.
    total: usize,
}

/// Judges the candidate frame at the start of `data` (which begins with a start byte); pure.
fn check(data: &[u8]) -> Check {
    let Some(&len) = data.get(1) else {
        return Check::Incomplete;
    };
    let len = len as usize;
    let (version, header_len, msgid, signed) = if data[0] == mavlink::MAV_STX_V2 {
        if data.len() < V2_HEADER {
            return Check::Incomplete;
        }
        let incompat = data[2];
        // Unknown incompatibility flags (and 32-bit sysids) mean we cannot read it.
        if incompat & !mavlink::consts::v2::IFLAG_SIGNED != 0 {
            return Check::BadFlags;
        }
        let msgid = u32::from_le_bytes([data[7], data[8], data[9], 0]);
        (MavlinkVersion::V2, V2_HEADER, msgid, incompat != 0)
    } else {
        if data.len() < V1_HEADER {
            return Check::Incomplete;
        }
        (MavlinkVersion::V1, V1_HEADER, u32::from(data[5]), false)
    };
    // An unknown id is rejected as soon as the header is in, so a false start in garbage
    // does not hold up the frames behind it while waiting for its claimed length.
    if MavMessage::default_message_from_id(msgid).is_none() {
        return Check::UnknownId;
    }
    let total = header_len + len + CRC_LEN + if signed { SIGNATURE_LEN } else { 0 };
    if data.len() < total {
        return Check::Incomplete;
    }
    let crc_at = header_len + len;
    let wire_crc = u16::from_le_bytes([data[crc_at], data[crc_at + 1]]);
    let crc = mavlink::calculate_crc(&data[1..crc_at], MavMessage::extra_crc(msgid));
    if crc != wire_crc {
        return Check::BadCrc;
    }
    Check::Valid(Layout {
        version,
        header_len,
        msgid,
        signed,
        total,
    })
}

/// Where a complete, CRC-valid frame starts inside the CRC or signature of the CRC-valid frame
/// at the start of `data`, if one does: the frame was cut there and the next frame's first
/// bytes completed it. Inside the signature this always passes the CRC (it covers header and
/// payload only); inside the CRC it passes when the next frame's start byte happens to be the
/// missing CRC byte (1 in 256 cuts). A real frame whose CRC or signature holds a start byte
/// followed by a whole valid frame is a 1-in-65536 coincidence, so the inner frame wins. (An
/// incomplete one cannot be told from a tail byte that happens to be a start byte, ~10 % of
/// signatures; waiting for it would hold up good frames.)
fn cut_tail(data: &[u8], layout: Layout) -> Option<usize> {
    let tail = if layout.signed {
        CRC_LEN + SIGNATURE_LEN
    } else {
        CRC_LEN
    };
    (layout.total - tail..layout.total)
        .filter(|&i| is_stx(data[i]))
        .find(|&i| matches!(check(&data[i..]), Check::Valid(_)))
}

fn is_stx(b: u8) -> bool {
    b == mavlink::MAV_STX_V2 || b == mavlink::MAV_STX
}

/// Decodes a CRC-valid frame laid out as `layout` at the start of `data`.
fn decode(data: &[u8], layout: Layout) -> Parsed {
    let Layout {
        version,
        header_len,
        msgid,
        signed,
        ..
    } = layout;
    let header = match version {
        MavlinkVersion::V2 => MavHeader {
            sequence: data[4],
            system_id: u32::from(data[5]),
            component_id: data[6],
        },
        MavlinkVersion::V1 => MavHeader {
            sequence: data[2],
            system_id: u32::from(data[3]),
            component_id: data[4],
        },
    };
    let payload =
        &data[header_len..layout.total - CRC_LEN - if signed { SIGNATURE_LEN } else { 0 }];
    match MavMessage::parse(version, msgid, payload) {
        Ok(message) => Parsed::Frame(Frame {
            header,
            message,
            version,
            signed,
        }),
        Err(_) => Parsed::Undecodable(RawFrame {
            header,
            version,
            message_id: msgid,
            payload: payload.to_vec(),
        }),
    }
}

/// What the parser yields: a decoded frame, or a CRC-valid frame the dialect cannot decode.
// Moved once per frame; boxing would allocate for every message.
#[allow(clippy::large_enum_variant)]
#[derive(Debug, Clone, PartialEq)]
pub enum Parsed {
    Frame(Frame),
    Undecodable(RawFrame),
}

/// A frame with a valid CRC whose payload does not decode, typically a COMMAND_LONG/INT whose
/// command id is not in the dialect's enum. Kept so it can still be answered (UNSUPPORTED).
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct RawFrame {
    pub header: MavHeader,
    pub version: MavlinkVersion,
    pub message_id: u32,
    /// The payload as on the wire (MAVLink 2 trailing zeros may be truncated).
    pub payload: Vec<u8>,
}

impl RawFrame {
    /// `(command, target_system, target_component)` of a COMMAND_LONG (76) or COMMAND_INT (75).
    pub fn command(&self) -> Option<(u16, u8, u8)> {
        if self.message_id != 75 && self.message_id != 76 {
            return None;
        }
        // Both messages carry command (u16) at byte 28 and the targets at 30 and 31; MAVLink 2
        // drops trailing zero bytes, so read past the end as zero.
        let at = |i: usize| self.payload.get(i).copied().unwrap_or(0);
        Some((u16::from_le_bytes([at(28), at(29)]), at(30), at(31)))
    }
}

impl FrameParser {
    pub fn new() -> Self {
        Self::default()
    }

    /// Appends received bytes.
    pub fn push(&mut self, bytes: &[u8]) {
        // Compact once the consumed prefix dominates, so the buffer stays small without
        // shifting on every frame.
        if self.start > 0 && self.start * 2 >= self.buf.len() {
            self.buf.drain(..self.start);
            self.resync = self
                .resync
                .and_then(|r| r.checked_sub(self.start))
                .filter(|&r| r > 0);
            self.start = 0;
        }
        self.buf.extend_from_slice(bytes);
    }

    /// Bytes held that are not yet part of a returned frame.
    pub fn pending(&self) -> usize {
        self.buf.len() - self.start
    }

    pub fn stats(&self) -> ParserStats {
        self.stats
    }

    /// Verifies MAVLink 2 signatures from now on (see [`crate::signing`]).
    pub fn set_verifier(&mut self, verifier: crate::signing::Verifier) {
        self.verifier = Some(Box::new(verifier));
    }

    /// Drops any partial frame (e.g. after the link was reopened).
    pub fn clear(&mut self) {
        self.buf.clear();
        self.start = 0;
        self.resync = None;
    }

    /// The next complete frame, or `None` until more bytes are pushed. CRC-valid frames that
    /// do not decode are skipped (counted in `decode_errors`); see [`FrameParser::next_parsed`].
    pub fn next_frame(&mut self) -> Option<Frame> {
        loop {
            match self.next_parsed()? {
                Parsed::Frame(frame) => return Some(frame),
                Parsed::Undecodable(_) => {}
            }
        }
    }

    /// The next complete frame, decoded or not, or `None` until more bytes are pushed.
    pub fn next_parsed(&mut self) -> Option<Parsed> {
        loop {
            let data = &self.buf[self.start..];
            let Some(stx) = data.iter().position(|&b| is_stx(b)) else {
                self.stats.skipped_bytes += data.len() as u64;
                self.clear();
                return None;
            };
            self.stats.skipped_bytes += stx as u64;
            self.start += stx;
            let data = &self.buf[self.start..];
            match check(data) {
                Check::Incomplete => {
                    if !self.valid_frame_behind() {
                        return None;
                    }
                    self.stats.false_starts += 1;
                }
                Check::BadFlags => {}
                Check::UnknownId => self.stats.unknown_messages += 1,
                Check::BadCrc => self.stats.crc_errors += 1,
                Check::Valid(layout) => {
                    // A frame cut inside its CRC or signature, completed by the start of the
                    // next frame: drop it and resume at that frame.
                    if let Some(next) = cut_tail(data, layout) {
                        self.stats.cut_frames += 1;
                        self.stats.skipped_bytes += next as u64;
                        self.start += next;
                        continue;
                    }
                    // --- signing (crate::signing): refused frames are dropped and counted.
                    if let Some(verifier) = self.verifier.as_mut() {
                        if verifier.check(&data[..layout.total], layout.msgid).is_err() {
                            self.stats.signing_rejects += 1;
                            self.start += layout.total;
                            continue;
                        }
                    }
                    let parsed = decode(data, layout);
                    match parsed {
                        Parsed::Frame(_) => self.stats.frames += 1,
                        Parsed::Undecodable(_) => self.stats.decode_errors += 1,
                    }
                    self.start += layout.total;
                    return Some(parsed);
                }
            }
            // Not a frame at `start`: resume one byte on.
            self.stats.skipped_bytes += 1;
            self.start += 1;
        }
    }

    /// Whether a complete, CRC-valid frame sits at a start byte after the incomplete candidate
    /// at `start` (remembered in `resync`, so the candidates up to it are not searched again).
    fn valid_frame_behind(&mut self) -> bool {
        if let Some(r) = self.resync {
            if r > self.start {
                return true;
            }
            self.resync = None;
        }
        let data = &self.buf[self.start..];
        let found = (1..data.len())
            .filter(|&i| is_stx(data[i]))
            .find(|&i| matches!(check(&data[i..]), Check::Valid(_)));
        self.resync = found.map(|i| self.start + i);
        found.is_some()
    }
}

impl Iterator for FrameParser {
    type Item = Frame;
    fn next(&mut self) -> Option<Frame> {
        self.next_frame()
    }
}

/// Writes MAVLink 2 frames from one system/component with its own sequence counter.
#[derive(Debug, Clone)]
pub struct FrameEncoder {
    system_id: u8,
    component_id: u8,
    sequence: u8,
    /// MAVLink 2 signing of every frame written (`crate::signing`).
    signer: Option<Box<crate::signing::Signer>>,
}

impl FrameEncoder {
    pub fn new(system_id: u8, component_id: u8) -> Self {
        Self {
            system_id,
            component_id,
            sequence: 0,
            signer: None,
        }
    }

    /// Signs every later frame (see [`crate::signing`]).
    pub fn set_signer(&mut self, signer: crate::signing::Signer) {
        self.signer = Some(Box::new(signer));
    }

    pub fn system_id(&self) -> u8 {
        self.system_id
    }

    pub fn component_id(&self) -> u8 {
        self.component_id
    }

    /// Changes the source system id of later frames (a vehicle whose `SYSID` parameter changed);
    /// the sequence counter carries on.
    pub fn set_system_id(&mut self, system_id: u8) {
        self.system_id = system_id;
    }

    /// The sequence number the next frame will carry.
    pub fn next_sequence(&self) -> u8 {
        self.sequence
    }

    /// Counts a frame lost on the way (a telemetry dropout) without encoding it: the sequence
    /// number still advances, as on a real link, so the receiver can see the loss.
    pub fn skip(&mut self) {
        self.sequence = self.sequence.wrapping_add(1);
    }

    /// Appends one MAVLink 2 frame of `message` to `out`; returns its length. No allocation
    /// beyond `out` growing.
    pub fn encode(&mut self, message: &MavMessage, out: &mut Vec<u8>) -> usize {
        self.encode_as(self.system_id, self.component_id, message, out)
    }

    /// Appends a COMMAND_ACK for a command id the dialect does not know: the typed COMMAND_ACK
    /// cannot carry an unknown MAV_CMD, so the frame is written by hand. Returns its length.
    pub fn encode_raw_command_ack(
        &mut self,
        command: u16,
        result: u8,
        target: (u8, u8),
        out: &mut Vec<u8>,
    ) -> usize {
        const COMMAND_ACK_ID: u32 = 77;
        let c = command.to_le_bytes();
        // command, result, progress, result_param2 (i32), target_system, target_component
        let payload = [c[0], c[1], result, 0, 0, 0, 0, 0, target.0, target.1];
        // MAVLink 2 truncates trailing zero bytes but keeps at least one.
        let len = payload.iter().rposition(|&b| b != 0).map_or(1, |i| i + 1);
        let start = out.len();
        out.extend_from_slice(&[
            mavlink::MAV_STX_V2,
            len as u8,
            0,
            0,
            self.sequence,
            self.system_id,
            self.component_id,
            COMMAND_ACK_ID as u8,
            0,
            0,
        ]);
        out.extend_from_slice(&payload[..len]);
        let crc = mavlink::calculate_crc(&out[start + 1..], MavMessage::extra_crc(COMMAND_ACK_ID));
        out.extend_from_slice(&crc.to_le_bytes());
        self.sequence = self.sequence.wrapping_add(1);
        if let Some(signer) = self.signer.as_mut() {
            signer.sign(out, start);
        }
        out.len() - start
    }

    /// As [`FrameEncoder::encode`] with another source id (a router forwarding for others),
    /// still counting on this link's sequence.
    pub fn encode_as(
        &mut self,
        system_id: u8,
        component_id: u8,
        message: &MavMessage,
        out: &mut Vec<u8>,
    ) -> usize {
        let header = MavHeader {
            system_id: u32::from(system_id),
            component_id,
            sequence: self.sequence,
        };
        self.sequence = self.sequence.wrapping_add(1);
        let mut raw = MAVLinkV2MessageRaw::new();
        raw.serialize_message(header, message);
        let bytes = raw.raw_bytes();
        let start = out.len();
        out.extend_from_slice(bytes);
        if let Some(signer) = self.signer.as_mut() {
            signer.sign(out, start);
        }
        out.len() - start
    }
}

// ---------------------------------------------------------------------------------------------
// Message-level link
// ---------------------------------------------------------------------------------------------

/// A [`ByteLink`] with a parser and an encoder: MAVLink messages in and out.
#[derive(Debug)]
pub struct FramedLink {
    pub link: ByteLink,
    pub parser: FrameParser,
    pub encoder: FrameEncoder,
    rx: Vec<u8>,
    tx: Vec<u8>,
}

impl FramedLink {
    pub fn new(link: ByteLink, encoder: FrameEncoder) -> Self {
        Self {
            link,
            parser: FrameParser::new(),
            encoder,
            rx: vec![0; 4096],
            tx: Vec::with_capacity(512),
        }
    }

    /// Opens `address` and frames it; outgoing frames carry `system_id`/`component_id`.
    pub async fn open(address: &LinkAddress, system_id: u8, component_id: u8) -> io::Result<Self> {
        Ok(Self::new(
            ByteLink::open(address).await?,
            FrameEncoder::new(system_id, component_id),
        ))
    }

    /// The next decoded frame (undecodable ones skipped). Cancel-safe: bytes read are kept in
    /// the parser.
    pub async fn recv(&mut self) -> io::Result<Frame> {
        loop {
            if let Some(frame) = self.parser.next_frame() {
                return Ok(frame);
            }
            let n = self.link.recv(&mut self.rx).await?;
            self.parser.push(&self.rx[..n]);
        }
    }

    /// The next frame, decoded or not (to answer unknown commands). Cancel-safe.
    pub async fn recv_parsed(&mut self) -> io::Result<Parsed> {
        loop {
            if let Some(parsed) = self.parser.next_parsed() {
                return Ok(parsed);
            }
            let n = self.link.recv(&mut self.rx).await?;
            self.parser.push(&self.rx[..n]);
        }
    }

    /// Encodes and sends one message.
    pub async fn send(&mut self, message: &MavMessage) -> io::Result<()> {
        self.tx.clear();
        self.encoder.encode(message, &mut self.tx);
        self.link.send(&self.tx).await
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
    use proptest::prelude::*;

    fn heartbeat() -> MavMessage {
        MavMessage::HEARTBEAT(apm::HEARTBEAT_DATA {
            custom_mode: 19,
            mavtype: apm::MavType::MAV_TYPE_SUBMARINE,
            autopilot: apm::MavAutopilot::MAV_AUTOPILOT_ARDUPILOTMEGA,
            base_mode: apm::MavModeFlag::MAV_MODE_FLAG_CUSTOM_MODE_ENABLED,
            system_status: apm::MavState::MAV_STATE_STANDBY,
            mavlink_version: 3,
        })
    }

    fn sample_messages() -> Vec<MavMessage> {
        vec![
            heartbeat(),
            MavMessage::MANUAL_CONTROL(apm::MANUAL_CONTROL_DATA {
                target: 1,
                x: 0,
                y: 0,
                z: 300,
                r: 0,
                buttons: 0,
                ..Default::default()
            }),
            MavMessage::NAMED_VALUE_FLOAT(apm::NAMED_VALUE_FLOAT_DATA {
                time_boot_ms: 1234,
                name: mavlink::types::CharArray::new(*b"PilotGain\0"),
                value: 0.5,
            }),
            MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
                time_boot_ms: 99,
                relative_alt: -1500,
                vz: 12,
                ..Default::default()
            }),
            MavMessage::default_message_from_id(0).unwrap_or_else(heartbeat),
        ]
    }

    /// Feeds `bytes` to `parser` in pieces of the lengths `cuts` (cycled) and returns every
    /// message decoded along the way.
    fn decode_in_cuts(parser: &mut FrameParser, bytes: &[u8], cuts: &[usize]) -> Vec<MavMessage> {
        let mut decoded = Vec::new();
        let mut rest = bytes;
        for &cut in cuts.iter().cycle() {
            if rest.is_empty() {
                break;
            }
            let n = cut.min(rest.len());
            parser.push(&rest[..n]);
            rest = &rest[n..];
            while let Some(f) = parser.next_frame() {
                decoded.push(f.message);
            }
        }
        decoded
    }

    fn encode_all(messages: &[MavMessage]) -> Vec<u8> {
        let mut enc = FrameEncoder::new(1, 1);
        let mut out = Vec::new();
        for m in messages {
            enc.encode(m, &mut out);
        }
        out
    }

    #[test]
    fn addresses_round_trip() {
        for s in [
            "udpin:0.0.0.0:14550",
            "udpout:127.0.0.1:14550",
            "tcpin:127.0.0.1:5760",
            "tcpout:10.0.0.2:5760",
            "tcpin:[::1]:5760",
            "serial:/dev/ttyACM0:115200",
            "sim:",
        ] {
            let a: LinkAddress = s.parse().unwrap_or_else(|e| panic!("{s}: {e}"));
            assert_eq!(a.to_string(), s);
            assert_eq!(a.to_string().parse::<LinkAddress>(), Ok(a));
        }
    }

    #[test]
    fn aliases_and_hostnames() {
        let tcp: LinkAddress = "tcp:127.0.0.1:5760".parse().unwrap();
        assert_eq!(tcp, LinkAddress::TcpOut("127.0.0.1:5760".parse().unwrap()));
        assert_eq!(tcp.to_string(), "tcpout:127.0.0.1:5760");
        let local: LinkAddress = "udpout:localhost:14550".parse().unwrap();
        let addr = local.socket_addr().unwrap();
        assert!(addr.ip().is_loopback(), "{addr}");
        assert_eq!(addr.port(), 14550);
        assert_eq!("sim".parse::<LinkAddress>(), Ok(LinkAddress::Sim));
        assert_eq!(
            "udpin::14550".parse::<LinkAddress>(),
            Ok(LinkAddress::UdpIn("0.0.0.0:14550".parse().unwrap()))
        );
    }

    #[test]
    fn bad_addresses_are_refused_with_a_reason() {
        let cases: [(&str, AddressProblem); 9] = [
            (
                "127.0.0.1:5760",
                AddressProblem::UnknownScheme("127.0.0.1".into()),
            ),
            ("nonsense", AddressProblem::MissingScheme),
            (
                "ftp:1.2.3.4:21",
                AddressProblem::UnknownScheme("ftp".into()),
            ),
            ("udpin:5760", AddressProblem::MissingPort),
            (
                "tcpin:127.0.0.1:99999",
                AddressProblem::BadPort("99999".into()),
            ),
            ("tcpout::5760", AddressProblem::EmptyHost),
            (
                "serial:/dev/ttyUSB0:fast",
                AddressProblem::BadBaud("fast".into()),
            ),
            ("serial::57600", AddressProblem::EmptyDevice),
            ("sim:extra", AddressProblem::SimArgument),
        ];
        for (input, problem) in cases {
            let err = input.parse::<LinkAddress>().unwrap_err();
            assert_eq!(err.problem, problem, "{input}");
            let line = err.to_string();
            assert!(line.contains(input) && !line.contains('\n'), "{line}");
        }
        let unresolved = "tcpout:no-such-host.invalid:5760"
            .parse::<LinkAddress>()
            .unwrap_err();
        assert!(matches!(
            unresolved.problem,
            AddressProblem::Unresolvable(_)
        ));
    }

    #[test]
    fn decodes_its_own_frames_in_order_with_sequence() {
        let messages = sample_messages();
        let mut parser = FrameParser::new();
        parser.push(&encode_all(&messages));
        let frames: Vec<Frame> = parser.by_ref().collect();
        assert_eq!(frames.len(), messages.len());
        for (i, (f, m)) in frames.iter().zip(&messages).enumerate() {
            assert_eq!(&f.message, m);
            assert_eq!(f.header.sequence as usize, i);
            assert_eq!(f.header.system_id, 1);
            assert_eq!(f.version, MavlinkVersion::V2);
        }
        assert_eq!(parser.stats().frames, messages.len() as u64);
        assert_eq!(parser.pending(), 0);
    }

    #[test]
    fn decodes_mavlink1_frames() {
        let mut bytes = Vec::new();
        let header = MavHeader {
            system_id: 255,
            component_id: 190,
            sequence: 7,
        };
        mavlink::write_v1_msg(&mut bytes, header, &heartbeat()).unwrap();
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        let f = parser.next_frame().expect("v1 frame");
        assert_eq!(f.version, MavlinkVersion::V1);
        assert_eq!(f.header, header);
        assert_eq!(f.message, heartbeat());
    }

    #[test]
    fn bad_crc_is_counted_and_the_next_frame_survives() {
        let mut bytes = encode_all(&[heartbeat(), heartbeat()]);
        let first_len = frame_len(&bytes).unwrap();
        bytes[first_len - 1] ^= 0xFF; // corrupt the first frame's CRC
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        let frames: Vec<Frame> = parser.by_ref().collect();
        assert_eq!(frames.len(), 1);
        assert_eq!(frames[0].header.sequence, 1);
        assert_eq!(parser.stats().crc_errors, 1);
    }

    #[test]
    fn unknown_command_ids_surface_as_raw_frames() {
        let mut msg = apm::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            command: apm::MavCmd::MAV_CMD_COMPONENT_ARM_DISARM,
            ..Default::default()
        };
        msg.param1 = 1.0;
        let mut bytes = encode_all(&[MavMessage::COMMAND_LONG(msg)]);
        // Rewrite the command id to 65000 (not in the dialect) and fix the CRC.
        let len = bytes[1] as usize;
        bytes[V2_HEADER + 28..V2_HEADER + 30].copy_from_slice(&65000u16.to_le_bytes());
        let crc = mavlink::calculate_crc(&bytes[1..V2_HEADER + len], MavMessage::extra_crc(76));
        bytes[V2_HEADER + len..V2_HEADER + len + 2].copy_from_slice(&crc.to_le_bytes());
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        parser.push(&bytes);
        match parser.next_parsed() {
            Some(Parsed::Undecodable(raw)) => {
                assert_eq!(raw.message_id, 76);
                assert_eq!(raw.command(), Some((65000, 1, 1)));
            }
            other => panic!("{other:?}"),
        }
        assert_eq!(parser.next_frame(), None);
        assert_eq!(parser.stats().decode_errors, 2);
        assert_eq!(parser.stats().crc_errors, 0);
    }

    /// Why the parser is ours: rust-mavlink's reader turns a CRC-valid COMMAND_LONG of an unknown
    /// command into an error without its bytes, so nobody could answer it UNSUPPORTED.
    #[test]
    fn mavlink_reader_loses_undecodable_frames() {
        let mut bytes = encode_all(&[MavMessage::COMMAND_LONG(apm::COMMAND_LONG_DATA {
            target_system: 1,
            target_component: 1,
            ..Default::default()
        })]);
        let len = bytes[1] as usize;
        bytes[V2_HEADER + 28..V2_HEADER + 30].copy_from_slice(&65000u16.to_le_bytes());
        let crc = mavlink::calculate_crc(&bytes[1..V2_HEADER + len], MavMessage::extra_crc(76));
        bytes[V2_HEADER + len..V2_HEADER + len + 2].copy_from_slice(&crc.to_le_bytes());
        bytes.extend(encode_all(&[heartbeat()]));

        let mut theirs = mavlink::MavlinkReader::new(&bytes[..]);
        assert!(theirs.read_any_message::<MavMessage>().is_err());
        assert!(matches!(
            theirs.read_any_message::<MavMessage>(),
            Ok((_, MavMessage::HEARTBEAT(_)))
        ));

        let mut ours = FrameParser::new();
        ours.push(&bytes);
        match ours.next_parsed() {
            Some(Parsed::Undecodable(raw)) => assert_eq!(raw.command(), Some((65000, 1, 1))),
            other => panic!("{other:?}"),
        }
        assert!(
            matches!(ours.next_parsed(), Some(Parsed::Frame(f)) if matches!(f.message, MavMessage::HEARTBEAT(_)))
        );
    }

    #[test]
    fn garbage_between_frames_is_skipped() {
        let one = encode_all(&[heartbeat()]);
        let mut bytes = vec![0x00, 0x13, 0xFD, 0x02];
        bytes.extend_from_slice(&one);
        bytes.extend_from_slice(&[0xAA; 17]);
        bytes.extend_from_slice(&one);
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        assert_eq!(parser.by_ref().count(), 2);
        assert!(parser.stats().skipped_bytes >= 4 + 17);
    }

    /// The garbage measured against the daemon: ends in a MAVLink 1 start byte that claims a
    /// 263-byte HEARTBEAT, so a parser waiting for it held up the frames behind it.
    fn measured_garbage() -> Vec<u8> {
        let mut g: Vec<u8> = (0..=255u8).cycle().take(256 * 20).collect();
        g.extend_from_slice(b"\xfd\x09\x00\x00");
        g.extend_from_slice(&[0u8; 40]);
        g
    }

    #[test]
    fn garbage_then_one_frame_decodes_that_frame_at_once() {
        let garbage = measured_garbage();
        let frame = encode_all(&[heartbeat()]);
        // Whole, and in the chunks a socket would deliver (garbage first, the frame later).
        for split in [false, true] {
            let mut parser = FrameParser::new();
            parser.push(&garbage);
            if split {
                assert_eq!(parser.next_frame(), None, "nothing to decode yet");
                assert!(parser.pending() > 0, "the false start waits while alone");
            }
            parser.push(&frame);
            let f = parser
                .next_frame()
                .expect("frame behind the garbage, no more input");
            assert_eq!(f.message, heartbeat());
            assert_eq!(parser.next_frame(), None);
            assert_eq!(parser.pending(), 0);
            let stats = parser.stats();
            assert_eq!(stats.frames, 1);
            assert!(stats.false_starts >= 1, "{stats:?}");
            assert!(stats.skipped_bytes >= garbage.len() as u64, "{stats:?}");
        }
    }

    #[test]
    fn a_signed_frame_cut_inside_its_signature_does_not_eat_the_next_frame() {
        // Found by the cargo-fuzz target gcs_frames: a signed MISSION_SET_CURRENT cut 11 bytes
        // into its signature, then a whole MISSION_REQUEST_LIST; the first one's CRC still
        // matches, and it used to swallow the start of the second.
        let hex = |s: &str| -> Vec<u8> {
            (0..s.len())
                .step_by(2)
                .map(|i| u8::from_str_radix(&s[i..i + 2], 16).unwrap())
                .collect()
        };
        let mut bytes = hex("fd04010004ffbe29000003000193f67d07f13943d3");
        let next = hex("fd02010005ffbe2b0000010121b707d83d43d3901f527420a16089");
        bytes.extend_from_slice(&next);
        for keyed in [false, true] {
            let mut parser = FrameParser::new();
            if keyed {
                // The next frame is signed with another key: refused, but not lost in the cut.
                let key = crate::signing::SigningKey([7; 32]);
                let clock: crate::signing::Clock = std::sync::Arc::new(|| 0);
                parser.set_verifier(crate::signing::Verifier::new(key, clock));
            }
            parser.push(&bytes);
            let got: Vec<_> = std::iter::from_fn(|| parser.next_frame()).collect();
            let stats = parser.stats();
            assert_eq!(stats.cut_frames, 1, "{stats:?}");
            if keyed {
                assert_eq!(
                    stats.signing_rejects, 1,
                    "the second frame was judged: {stats:?}"
                );
                assert!(got.is_empty());
            } else {
                assert_eq!(got.len(), 1, "{stats:?}");
                assert!(matches!(
                    got[0].message,
                    MavMessage::MISSION_REQUEST_LIST(_)
                ));
            }
            assert_eq!(parser.pending(), 0);
        }
    }

    #[test]
    fn a_frame_cut_before_its_last_crc_byte_does_not_eat_the_next_frame() {
        // Found by gcs_frames in CI: a PARAM_REQUEST_READ whose CRC ends in 0xFD, cut before
        // that byte, then a whole MISSION_REQUEST_LIST. The next frame's start byte completed
        // the CRC, and the request was skipped as the tail of the first frame.
        let mut bytes = vec![
            0xfd, 0x0d, 0x00, 0x00, 0x05, 0xff, 0x44, 0x14, 0x00, 0x00, 0xbe, 0x8f, 0x01, 0x00,
            0x44, 0x45, 0x50, 0x54, 0x48, 0x5f, 0x52, 0x48, 0x4f, 0x6b,
        ];
        bytes.extend_from_slice(&[
            0xfd, 0x01, 0x00, 0x00, 0x06, 0xff, 0xbe, 0x2b, 0x00, 0x00, 0x00, 0x2f, 0x28,
        ]);
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        let got: Vec<_> = std::iter::from_fn(|| parser.next_frame()).collect();
        let stats = parser.stats();
        assert_eq!(got.len(), 1, "{stats:?}");
        assert!(matches!(
            got[0].message,
            MavMessage::MISSION_REQUEST_LIST(_)
        ));
        assert_eq!(stats.cut_frames, 1, "{stats:?}");
        assert_eq!(parser.pending(), 0);
    }

    #[test]
    fn a_frame_cut_anywhere_never_costs_the_whole_frame_behind_it() {
        // Every cut of every sample frame under all 256 sequence numbers (so some CRCs hold a
        // start byte), signed and unsigned, then a whole frame: the second frame is always
        // read, whichever bytes of it the cut one claimed.
        let key = crate::signing::SigningKey([3; 32]);
        let clock: crate::signing::Clock = std::sync::Arc::new(|| 1 << 40);
        let next = heartbeat();
        for signed in [false, true] {
            let mut signer = crate::signing::Signer::new(key.clone(), 0, clock.clone());
            let mut encoder = FrameEncoder::new(1, 1);
            let mut encode = |m: &MavMessage| {
                let mut out = Vec::new();
                encoder.encode(m, &mut out);
                if signed {
                    signer.sign(&mut out, 0);
                }
                out
            };
            let whole = encode(&next);
            let frames: Vec<(MavMessage, Vec<u8>)> = sample_messages()
                .into_iter()
                .flat_map(|m| std::iter::repeat_n(m, 256))
                .map(|m| {
                    let frame = encode(&m);
                    (m, frame)
                })
                .collect();
            for (cut_message, frame) in frames {
                for keep in 1..frame.len() {
                    let mut bytes = frame[..keep].to_vec();
                    bytes.extend_from_slice(&whole);
                    let mut parser = FrameParser::new();
                    parser.push(&bytes);
                    let got: Vec<_> = std::iter::from_fn(|| parser.next_frame()).collect();
                    assert_eq!(
                        got.last().map(|f| &f.message),
                        Some(&next),
                        "signed {signed}, {cut_message:?} cut to {keep} bytes: {:?}",
                        parser.stats()
                    );
                }
            }
        }
    }

    #[test]
    fn a_frame_behind_a_false_start_within_its_claimed_length_is_not_lost() {
        // A v2 false start claiming 255 payload bytes, then two frames well inside that length.
        let mut bytes = vec![0xFD, 0xFF, 0x00, 0x00, 0x00, 0x01, 0x01, 0x00, 0x00, 0x00];
        bytes.extend_from_slice(&encode_all(&[heartbeat(), sample_messages()[2].clone()]));
        let mut parser = FrameParser::new();
        parser.push(&bytes);
        let got: Vec<MavMessage> = parser.by_ref().map(|f| f.message).collect();
        assert_eq!(got, vec![heartbeat(), sample_messages()[2].clone()]);
        assert_eq!(parser.stats().false_starts, 1);
    }

    #[test]
    fn a_partial_real_frame_with_start_bytes_inside_still_waits() {
        // Payload bytes equal to start bytes must not make the parser give up a real frame.
        let msg = MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
            lat: i32::from_le_bytes([0xFD, 0x05, 0x00, 0x00]),
            lon: i32::from_le_bytes([0xFE, 0x09, 0xFD, 0xFE]),
            relative_alt: -1,
            ..Default::default()
        });
        let bytes = encode_all(std::slice::from_ref(&msg));
        for cut in 1..bytes.len() {
            let mut parser = FrameParser::new();
            parser.push(&bytes[..cut]);
            assert_eq!(parser.next_frame(), None, "cut {cut}");
            parser.push(&bytes[cut..]);
            assert_eq!(
                parser.next_frame().map(|f| f.message),
                Some(msg.clone()),
                "cut {cut}"
            );
            assert_eq!(parser.stats().false_starts, 0);
        }
    }

    #[test]
    fn signed_frames_are_accepted_and_unknown_flags_skipped() {
        let plain = encode_all(&[heartbeat()]);
        let mut signed = plain.clone();
        signed[2] = mavlink::consts::v2::IFLAG_SIGNED;
        let n = signed.len();
        let crc = mavlink::calculate_crc(&signed[1..n - 2], MavMessage::extra_crc(0));
        signed[n - 2..].copy_from_slice(&crc.to_le_bytes());
        signed.extend_from_slice(&[0u8; SIGNATURE_LEN]);
        let mut parser = FrameParser::new();
        parser.push(&signed);
        let f = parser.next_frame().expect("signed frame");
        assert!(f.signed);
        assert_eq!(f.message, heartbeat());
        let mut odd = plain.clone();
        odd[2] = 0x80;
        parser.push(&odd);
        assert_eq!(parser.next_frame(), None);
        assert_eq!(parser.stats().frames, 1);
        assert_eq!(parser.pending(), 0);
    }

    #[test]
    fn encoder_skip_and_system_id_keep_one_sequence() {
        let mut enc = FrameEncoder::new(1, 1);
        let mut out = Vec::new();
        enc.encode(&heartbeat(), &mut out);
        enc.skip();
        enc.set_system_id(7);
        enc.encode_raw_command_ack(65000, 3, (255, 190), &mut out);
        let mut parser = FrameParser::new();
        parser.push(&out);
        let Some(Parsed::Frame(first)) = parser.next_parsed() else {
            panic!("first frame")
        };
        assert_eq!((first.header.system_id, first.header.sequence), (1, 0));
        let Some(Parsed::Undecodable(ack)) = parser.next_parsed() else {
            panic!("raw ack")
        };
        assert_eq!((ack.header.system_id, ack.header.sequence), (7, 2));
        assert_eq!(ack.message_id, 77);
        assert_eq!(&ack.payload[..3], &[0xE8, 0xFD, 3]);
        assert_eq!(&ack.payload[8..], &[255, 190]);
    }

    #[test]
    fn datagrams_are_cut_at_frame_boundaries() {
        let bytes = encode_all(&vec![heartbeat(); 200]);
        let frame = frame_len(&bytes).unwrap();
        let first = datagram_len(&bytes);
        assert!(first > 0 && first <= MAX_DATAGRAM);
        assert_eq!(first / frame * frame, first, "cut inside a frame");
        assert_eq!(datagram_len(&[1, 2, 3]), 3);
    }

    proptest! {
        // Seeded, no persistence files: the same cases on every run.
        #![proptest_config(ProptestConfig {
            cases: 256,
            rng_seed: proptest::test_runner::RngSeed::Fixed(0x114b_2018),
            failure_persistence: None,
            ..ProptestConfig::default()
        })]

        #[test]
        fn random_bytes_never_panic(chunks in proptest::collection::vec(
            proptest::collection::vec(any::<u8>(), 0..300), 0..8)) {
            let mut parser = FrameParser::new();
            for c in &chunks {
                parser.push(c);
                while parser.next_frame().is_some() {}
            }
            prop_assert!(parser.pending() <= chunks.iter().map(Vec::len).sum::<usize>());
        }

        #[test]
        fn frames_split_anywhere_decode_identically(
            picks in proptest::collection::vec(0usize..5, 1..12),
            cuts in proptest::collection::vec(1usize..64, 1..40),
            // Leading garbage without start bytes (garbage with them: the test below).
            noise in proptest::collection::vec(0u8..0xFD, 0..20),
        ) {
            let pool = sample_messages();
            let messages: Vec<MavMessage> = picks.iter().map(|&i| pool[i].clone()).collect();
            let mut bytes = noise.clone();
            bytes.extend_from_slice(&encode_all(&messages));
            let mut parser = FrameParser::new();
            let decoded = decode_in_cuts(&mut parser, &bytes, &cuts);
            prop_assert_eq!(decoded, messages);
        }

        #[test]
        fn frames_behind_any_garbage_decode_without_more_input(
            parts in proptest::collection::vec(
                (
                    // Garbage rich in start bytes, often ending in a long false start.
                    proptest::collection::vec(
                        prop_oneof![3 => any::<u8>(), 1 => Just(0xFDu8), 1 => Just(0xFEu8)],
                        0..300,
                    ),
                    0usize..6,
                    any::<bool>(),
                ),
                1..8,
            ),
            cuts in proptest::collection::vec(1usize..200, 1..20),
        ) {
            let mut pool = sample_messages();
            // Payload bytes that look like start bytes.
            pool.push(MavMessage::GLOBAL_POSITION_INT(apm::GLOBAL_POSITION_INT_DATA {
                lat: i32::from_le_bytes([0xFD, 0x05, 0x00, 0x00]),
                lon: i32::from_le_bytes([0xFE, 0x09, 0xFD, 0xFE]),
                ..Default::default()
            }));
            let mut encoder = FrameEncoder::new(1, 1);
            let mut bytes = Vec::new();
            let mut messages = Vec::new();
            for (garbage, pick, v1) in &parts {
                bytes.extend_from_slice(garbage);
                let m = pool[*pick].clone();
                if *v1 {
                    let header = MavHeader { system_id: 2, component_id: 1, sequence: 0 };
                    mavlink::write_v1_msg(&mut bytes, header, &m).expect("v1 encode");
                } else {
                    encoder.encode(&m, &mut bytes);
                }
                messages.push(m);
            }
            let mut parser = FrameParser::new();
            let decoded = decode_in_cuts(&mut parser, &bytes, &cuts);
            // Every frame is out once its last byte is in: nothing is left waiting.
            prop_assert_eq!(&decoded, &messages);
            prop_assert_eq!(parser.pending(), 0);
            prop_assert_eq!(parser.stats().frames, messages.len() as u64);
        }
    }
}

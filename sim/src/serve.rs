//! Runs a lockstep simulator behind a [`ByteLink`] in real time or faster.
//!
//! This is the only place in the simulator that reads a clock: every `tick` of wall time the
//! simulator is advanced by `tick * speedup` of simulated time, in fixed steps of at most
//! `max_step_s`, and whatever it produced is sent. Received bytes are handed to it as they
//! arrive, so they are in before the next step. A client that disconnects does not stop the
//! simulation; the link accepts the next one (as ArduSub SITL does). While the simulator says
//! its link is down (the `SIM_LINK_*` fault) the socket is really closed, and reopened after.

use std::future::Future;
use std::io;
use std::time::Duration;

use tokio::time::{Instant, MissedTickBehavior};

use depthpilot_link::{ByteLink, LinkAddress, LinkEvent};

/// The lockstep face `serve` drives: simulated time goes forward only when told.
pub trait Lockstep {
    /// Simulated time since boot [s].
    fn time_s(&self) -> f64;
    /// Bytes from the link (any chunking; the simulator frames them).
    fn receive_bytes(&mut self, bytes: &[u8]);
    /// Advances simulated time by `dt_s` seconds.
    fn advance(&mut self, dt_s: f64);
    /// Encoded frames produced since the last call.
    fn drain_output(&mut self) -> Vec<u8>;
    /// False while a link-closed fault is active: the transport is then closed for real.
    fn link_up(&self) -> bool {
        true
    }
    /// A different peer is at the other end now: drop partial input of the old one.
    fn peer_changed(&mut self) {}
}

impl Lockstep for crate::Simulator {
    fn time_s(&self) -> f64 {
        crate::Simulator::time_s(self)
    }
    fn receive_bytes(&mut self, bytes: &[u8]) {
        crate::Simulator::receive_bytes(self, bytes);
    }
    fn advance(&mut self, dt_s: f64) {
        crate::Simulator::advance(self, dt_s);
    }
    fn drain_output(&mut self) -> Vec<u8> {
        crate::Simulator::drain_output(self)
    }
    fn link_up(&self) -> bool {
        crate::Simulator::link_up(self)
    }
    fn peer_changed(&mut self) {
        // As when a TCP client of ArduSub SITL reconnects: the vehicle flies on.
        self.restart();
    }
}

/// How fast to run.
#[derive(Debug, Clone, PartialEq)]
pub struct ServeConfig {
    /// Simulated seconds per wall second (1 = real time).
    pub speedup: f64,
    /// Wall time between steps of the loop.
    pub tick: Duration,
    /// Longest single simulator step [s of sim time]; a tick is split into steps this long.
    pub max_step_s: f64,
    /// If the process was stalled for longer than this (wall), the lost time is skipped instead
    /// of being simulated in one burst.
    pub max_catch_up: Duration,
}

impl Default for ServeConfig {
    fn default() -> Self {
        Self {
            speedup: 1.0,
            tick: Duration::from_millis(5),
            max_step_s: 0.005,
            max_catch_up: Duration::from_millis(500),
        }
    }
}

/// Why a configuration cannot run.
#[derive(Debug, Clone, PartialEq, thiserror::Error)]
pub enum ServeConfigError {
    #[error("speedup must be a finite number in (0, 10000], got {0}")]
    Speedup(f64),
    #[error("max step must be a finite positive number of seconds, got {0}")]
    MaxStep(f64),
    #[error("tick must be longer than zero")]
    Tick,
}

impl ServeConfig {
    pub fn validate(&self) -> Result<(), ServeConfigError> {
        if !(self.speedup.is_finite() && self.speedup > 0.0 && self.speedup <= 10_000.0) {
            return Err(ServeConfigError::Speedup(self.speedup));
        }
        if !(self.max_step_s.is_finite() && self.max_step_s > 0.0) {
            return Err(ServeConfigError::MaxStep(self.max_step_s));
        }
        if self.tick.is_zero() {
            return Err(ServeConfigError::Tick);
        }
        Ok(())
    }
}

/// Runs `sim` behind `link` until `shutdown` completes. Link events are logged with `tracing`.
/// Returns `Err` only when the link's local endpoint fails for good (e.g. a serial device gone).
pub async fn serve<S: Lockstep>(
    sim: &mut S,
    link: ByteLink,
    config: &ServeConfig,
    shutdown: impl Future<Output = ()>,
) -> io::Result<()> {
    config
        .validate()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
    tokio::pin!(shutdown);
    let reopen_at = reopen_address(&link);
    let mut link = Some(link);
    let mut ticker = tokio::time::interval(config.tick);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut buf = vec![0u8; 8192];
    let mut clock = PacedClock::new(Instant::now(), config);
    let mut consecutive_errors = 0u32;
    loop {
        tokio::select! {
            biased;
            () = &mut shutdown => return Ok(()),
            // The tick before input: a flood of bytes cannot starve the simulation, and the
            // ticker's Delay behaviour leaves room for input between ticks.
            _ = ticker.tick() => {
                for _ in 0..clock.steps_due(Instant::now()) {
                    sim.advance(config.max_step_s);
                }
                let out = sim.drain_output();
                match (&mut link, sim.link_up()) {
                    (Some(open), true) => {
                        if let Err(e) = open.send(&out).await {
                            tracing::warn!("send on {reopen_at}: {e}");
                        }
                        handle_events(open, sim);
                    }
                    (Some(_), false) => {
                        tracing::info!("link fault: closing {reopen_at}");
                        link = None;
                    }
                    (None, true) => match ByteLink::open(&reopen_at).await {
                        Ok(open) => {
                            tracing::info!("link fault over: reopened {reopen_at}");
                            link = Some(open);
                        }
                        Err(e) => tracing::warn!("reopen {reopen_at}: {e}; retrying"),
                    },
                    (None, false) => {}
                }
            }
            received = recv_if_open(&mut link, &mut buf) => match received {
                Ok(n) => {
                    consecutive_errors = 0;
                    if let Some(open) = link.as_mut() {
                        handle_events(open, sim);
                    }
                    sim.receive_bytes(&buf[..n]);
                }
                Err(e) => {
                    consecutive_errors += 1;
                    tracing::warn!("receive on {reopen_at}: {e}");
                    if consecutive_errors >= 50 {
                        return Err(e);
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            },
        }
    }
}

/// Where to reopen after a link fault: a listener comes back on the port it actually bound.
fn reopen_address(link: &ByteLink) -> LinkAddress {
    match (link.address(), link.local_addr()) {
        (LinkAddress::TcpIn(_), Some(bound)) => LinkAddress::TcpIn(bound),
        (LinkAddress::UdpIn(_), Some(bound)) => LinkAddress::UdpIn(bound),
        (other, _) => other.clone(),
    }
}

async fn recv_if_open(link: &mut Option<ByteLink>, buf: &mut [u8]) -> io::Result<usize> {
    match link {
        Some(open) => open.recv(buf).await,
        None => std::future::pending().await,
    }
}

/// Logs link events; a peer that came or went means a fresh byte stream for the simulator.
fn handle_events<S: Lockstep>(link: &mut ByteLink, sim: &mut S) {
    for event in link.take_events() {
        match event {
            LinkEvent::ConnectFailed { .. } => tracing::debug!("{event}"),
            LinkEvent::Up { .. }
            | LinkEvent::Down { .. }
            | LinkEvent::DeviceLost { .. }
            | LinkEvent::DeviceBack { .. } => {
                tracing::info!("{event}");
                sim.peer_changed();
            }
        }
    }
}

/// Turns wall time into a whole number of fixed simulator steps, carrying the remainder, so sim
/// time advances in identical quanta however the ticks jitter.
#[derive(Debug, Clone)]
struct PacedClock {
    last: Instant,
    owed_s: f64,
    speedup: f64,
    step_s: f64,
    max_catch_up: Duration,
}

impl PacedClock {
    fn new(now: Instant, config: &ServeConfig) -> Self {
        Self {
            last: now,
            owed_s: 0.0,
            speedup: config.speedup,
            step_s: config.max_step_s,
            max_catch_up: config.max_catch_up,
        }
    }

    fn steps_due(&mut self, now: Instant) -> u64 {
        let wall = now
            .saturating_duration_since(self.last)
            .min(self.max_catch_up);
        self.last = now;
        self.owed_s += wall.as_secs_f64() * self.speedup;
        let steps = (self.owed_s / self.step_s).floor();
        self.owed_s -= steps * self.step_s;
        steps as u64
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use tokio::io::{AsyncReadExt, AsyncWriteExt};

    /// Echoes received bytes and counts steps; its link is down in `down_s`.
    #[derive(Default)]
    struct Echo {
        time_s: f64,
        steps: u64,
        out: Vec<u8>,
        down_s: Option<(f64, f64)>,
    }

    impl Lockstep for Echo {
        fn time_s(&self) -> f64 {
            self.time_s
        }
        fn receive_bytes(&mut self, bytes: &[u8]) {
            self.out.extend_from_slice(bytes);
        }
        fn advance(&mut self, dt_s: f64) {
            self.time_s += dt_s;
            self.steps += 1;
        }
        fn drain_output(&mut self) -> Vec<u8> {
            std::mem::take(&mut self.out)
        }
        fn link_up(&self) -> bool {
            !matches!(self.down_s, Some((a, b)) if self.time_s >= a && self.time_s < b)
        }
    }

    /// Serves `sim` at 10x on a fresh tcpin: port until the sender fires; the task gives back
    /// serve's result and the simulator.
    async fn serve_at_10x(
        mut sim: Echo,
    ) -> (
        u16,
        tokio::sync::oneshot::Sender<()>,
        tokio::task::JoinHandle<(io::Result<()>, Echo)>,
    ) {
        let link = ByteLink::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = link.local_addr().unwrap().port();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(async move {
            let config = ServeConfig {
                speedup: 10.0,
                ..ServeConfig::default()
            };
            let result = serve(&mut sim, link, &config, async {
                let _ = stop_rx.await;
            })
            .await;
            (result, sim)
        });
        (port, stop_tx, server)
    }

    #[test]
    fn paced_clock_carries_the_remainder_and_caps_stalls() {
        let config = ServeConfig {
            speedup: 3.0,
            ..ServeConfig::default()
        };
        let t0 = Instant::now();
        let mut clock = PacedClock::new(t0, &config);
        // 7 ms wall at 3x = 21 ms sim = 4 steps of 5 ms, 1 ms owed.
        assert_eq!(clock.steps_due(t0 + Duration::from_millis(7)), 4);
        // 3 ms more = 9 ms + 1 owed = 10 ms = 2 steps.
        assert_eq!(clock.steps_due(t0 + Duration::from_millis(10)), 2);
        // A 10 s stall counts as 0.5 s wall = 1.5 s sim = 300 steps.
        assert_eq!(clock.steps_due(t0 + Duration::from_millis(10_010)), 300);
    }

    #[test]
    fn bad_configs_are_refused() {
        for speedup in [0.0, -1.0, f64::NAN, f64::INFINITY, 1e9] {
            let config = ServeConfig {
                speedup,
                ..ServeConfig::default()
            };
            assert!(
                matches!(config.validate(), Err(ServeConfigError::Speedup(_))),
                "{speedup}"
            );
        }
        assert!(ServeConfig::default().validate().is_ok());
    }

    #[tokio::test]
    async fn serves_a_client_and_stops_on_shutdown() {
        let (port, stop_tx, server) = serve_at_10x(Echo::default()).await;
        for round in 0..2u8 {
            let mut client = tokio::net::TcpStream::connect(("127.0.0.1", port))
                .await
                .unwrap();
            client.write_all(&[round, 42]).await.unwrap();
            let mut got = [0u8; 2];
            tokio::time::timeout(Duration::from_secs(5), client.read_exact(&mut got))
                .await
                .unwrap()
                .unwrap();
            assert_eq!(got, [round, 42]);
        }
        stop_tx.send(()).unwrap();
        let (result, sim) = server.await.unwrap();
        result.unwrap();
        assert!(sim.steps > 0);
        let quanta = sim.time_s / 0.005;
        assert!((quanta - quanta.round()).abs() < 1e-6);
    }

    #[tokio::test]
    async fn a_link_fault_closes_the_socket_and_reopens_it() {
        let (port, stop_tx, server) = serve_at_10x(Echo {
            down_s: Some((3.0, 4.0)),
            ..Echo::default()
        })
        .await;
        // Connected before the fault (sim t < 3 s = 300 ms wall): the fault must cut us off.
        let mut client = tokio::net::TcpStream::connect(("127.0.0.1", port))
            .await
            .unwrap();
        let mut byte = [0u8; 1];
        let cut = tokio::time::timeout(Duration::from_secs(5), client.read(&mut byte)).await;
        assert!(matches!(cut, Ok(Ok(0)) | Ok(Err(_))), "{cut:?}");
        // After the window the port listens again.
        let mut again = None;
        for _ in 0..100 {
            if let Ok(c) = tokio::net::TcpStream::connect(("127.0.0.1", port)).await {
                again = Some(c);
                break;
            }
            tokio::time::sleep(Duration::from_millis(20)).await;
        }
        let mut again = again.expect("listener reopened");
        again.write_all(&[7]).await.unwrap();
        tokio::time::timeout(Duration::from_secs(5), again.read_exact(&mut byte))
            .await
            .unwrap()
            .unwrap();
        assert_eq!(byte, [7]);
        stop_tx.send(()).unwrap();
        server.await.unwrap().0.unwrap();
    }
}

//! Runs a lockstep simulator behind a [`ByteLink`] in real time or faster.
//!
//! This is the only place in the simulator that reads a clock: every `tick` of wall time the
//! simulator is advanced by `tick * speedup` of simulated time, in fixed steps of at most
//! `max_step_s`, and whatever it produced is sent. Received bytes are handed to it as they
//! arrive, so they are in before the next step. A client that disconnects does not stop the
//! simulation; the link accepts the next one (as ArduSub SITL does).

use std::future::Future;
use std::io;
use std::time::Duration;

use tokio::time::{Instant, MissedTickBehavior};

use crate::link::{ByteLink, LinkEvent};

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
    mut link: ByteLink,
    config: &ServeConfig,
    shutdown: impl Future<Output = ()>,
) -> io::Result<()> {
    config
        .validate()
        .map_err(|e| io::Error::new(io::ErrorKind::InvalidInput, e.to_string()))?;
    tokio::pin!(shutdown);
    let mut ticker = tokio::time::interval(config.tick);
    ticker.set_missed_tick_behavior(MissedTickBehavior::Delay);
    let mut buf = vec![0u8; 8192];
    let mut clock = PacedClock::new(Instant::now(), config);
    let mut consecutive_errors = 0u32;
    loop {
        tokio::select! {
            biased;
            () = &mut shutdown => return Ok(()),
            received = link.recv(&mut buf) => match received {
                Ok(n) => {
                    consecutive_errors = 0;
                    sim.receive_bytes(&buf[..n]);
                }
                Err(e) => {
                    consecutive_errors += 1;
                    tracing::warn!("receive on {}: {e}", link.address());
                    if consecutive_errors >= 50 {
                        return Err(e);
                    }
                    tokio::time::sleep(Duration::from_millis(20)).await;
                }
            },
            _ = ticker.tick() => {
                for _ in 0..clock.steps_due(Instant::now()) {
                    sim.advance(config.max_step_s);
                }
                let out = sim.drain_output();
                if let Err(e) = link.send(&out).await {
                    tracing::warn!("send on {}: {e}", link.address());
                }
                log_events(&mut link);
            }
        }
    }
}

fn log_events(link: &mut ByteLink) {
    for event in link.take_events() {
        match event {
            LinkEvent::ConnectFailed { .. } => tracing::debug!("{event}"),
            _ => tracing::info!("{event}"),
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
        let wall = now.saturating_duration_since(self.last).min(self.max_catch_up);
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

    /// Echoes received bytes and counts steps.
    #[derive(Default)]
    struct Echo {
        time_s: f64,
        steps: u64,
        out: Vec<u8>,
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
        let link = ByteLink::open(&"tcpin:127.0.0.1:0".parse().unwrap())
            .await
            .unwrap();
        let port = link.local_addr().unwrap().port();
        let (stop_tx, stop_rx) = tokio::sync::oneshot::channel::<()>();
        let server = tokio::spawn(async move {
            let mut sim = Echo::default();
            let config = ServeConfig {
                speedup: 10.0,
                ..ServeConfig::default()
            };
            serve(&mut sim, link, &config, async {
                let _ = stop_rx.await;
            })
            .await
            .map(|()| sim)
        });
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
        let sim = server.await.unwrap().unwrap();
        assert!(sim.steps > 0);
        let quanta = sim.time_s / 0.005;
        assert!((quanta - quanta.round()).abs() < 1e-6);
    }
}

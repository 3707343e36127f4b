//! Run logs, written off the control path: a `.tlog` of what the ground stations saw, a
//! `.vehicle.tlog` of the vehicle link and a CSV of every control step.
//!
//! Both sides of depthpilot use the same system ids (the vehicle and depthpilot are both system 1
//! to their peers, depthpilot and the GCS both 255), so one file of both links would show two
//! vehicles' HEARTBEATs and positions as one when replayed: hence two tlogs. The control loop hands records to a bounded channel and never waits; a writer thread owns the
//! files, flushes them at least once a second and on shutdown. If the writer falls behind, records
//! are dropped and counted rather than stalling control. A tlog record is pymavlink's format: an
//! 8-byte big-endian timestamp in microseconds since the Unix epoch, then one raw MAVLink frame.

use std::fs::File;
use std::io::{self, BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::mpsc::{self, Receiver, RecvTimeoutError, SyncSender, TrySendError};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use crate::daemon::step_record::{StepRecord, STEP_CSV_HEADER};

/// Which tlog a frame goes to.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
enum Side {
    Gcs,
    Vehicle,
}

enum Record {
    Frame {
        side: Side,
        unix_us: u64,
        bytes: Vec<u8>,
    },
    Step(StepRecord),
}

/// Handle to the writer thread of one run's logs.
pub struct RunLog {
    sender: Option<SyncSender<Record>>,
    writer: Option<JoinHandle<io::Result<()>>>,
    dropped: Arc<AtomicU64>,
    /// Why the writer stopped (a full disk), until [`RunLog::take_failure`] reports it.
    failure: Arc<std::sync::Mutex<Option<String>>>,
    tlog_path: PathBuf,
    vehicle_tlog_path: PathBuf,
    csv_path: PathBuf,
}

/// Capacity of the channel between the control path and the writer.
const QUEUE_CAPACITY: usize = 16_384;
const FLUSH_INTERVAL: Duration = Duration::from_secs(1);

impl RunLog {
    /// Creates `<stem>.tlog`, `<stem>.vehicle.tlog` and `<stem>.csv` in `dir` (created if
    /// missing) and starts the writer. Existing logs are never overwritten: if the stem is taken
    /// (two runs started in the same second), `<stem>-1`, `<stem>-2`, ... is used. If the files
    /// cannot be written (a full disk), none is left behind.
    pub fn create(dir: &Path, stem: &str) -> io::Result<RunLog> {
        std::fs::create_dir_all(dir)?;
        let (tlog_path, tlog) = (0..1000)
            .find_map(|n| {
                let stem = if n == 0 {
                    stem.to_string()
                } else {
                    format!("{stem}-{n}")
                };
                let path = dir.join(format!("{stem}.tlog"));
                if path.with_extension("csv").exists()
                    || path.with_extension("vehicle.tlog").exists()
                {
                    return None;
                }
                match File::options().write(true).create_new(true).open(&path) {
                    Ok(file) => Some(Ok((path, file))),
                    Err(e) if e.kind() == io::ErrorKind::AlreadyExists => None,
                    Err(e) => Some(Err(e)),
                }
            })
            .unwrap_or_else(|| Err(io::Error::other("no free log file name")))?;
        let (vehicle_tlog_path, csv_path) = (
            tlog_path.with_extension("vehicle.tlog"),
            tlog_path.with_extension("csv"),
        );
        let opened = (|| {
            let vehicle = File::create(&vehicle_tlog_path)?;
            let mut csv = BufWriter::new(File::create(&csv_path)?);
            writeln!(csv, "{STEP_CSV_HEADER}")?;
            csv.flush()?;
            // A full disk takes the create and the buffered write; this is where it says no.
            csv.get_ref().sync_all()?;
            Ok::<_, io::Error>((vehicle, csv))
        })();
        let (vehicle, csv) = match opened {
            Ok(files) => files,
            Err(e) => {
                for path in [&tlog_path, &vehicle_tlog_path, &csv_path] {
                    let _ = std::fs::remove_file(path);
                }
                return Err(e);
            }
        };
        let tlogs = [BufWriter::new(tlog), BufWriter::new(vehicle)];
        let (sender, receiver) = mpsc::sync_channel(QUEUE_CAPACITY);
        let failure = Arc::new(std::sync::Mutex::new(None));
        let failed = Arc::clone(&failure);
        let writer = std::thread::Builder::new()
            .name("depthpilot-log".into())
            .spawn(move || {
                let result = write_loop(receiver, tlogs, csv);
                if let Err(e) = &result {
                    if let Ok(mut slot) = failed.lock() {
                        *slot = Some(e.to_string());
                    }
                }
                result
            })?;
        Ok(RunLog {
            sender: Some(sender),
            writer: Some(writer),
            dropped: Arc::new(AtomicU64::new(0)),
            failure,
            tlog_path,
            vehicle_tlog_path,
            csv_path,
        })
    }

    /// Queues one raw frame of a ground-station link, either way, for the tlog (never blocks).
    pub fn frame(&self, unix_us: u64, bytes: &[u8]) {
        self.offer(Record::Frame {
            side: Side::Gcs,
            unix_us,
            bytes: bytes.to_vec(),
        });
    }

    /// Queues one raw frame of the vehicle link, either way, for the vehicle tlog.
    pub fn vehicle_frame(&self, unix_us: u64, bytes: &[u8]) {
        self.offer(Record::Frame {
            side: Side::Vehicle,
            unix_us,
            bytes: bytes.to_vec(),
        });
    }

    /// Queues one control step for the CSV (never blocks).
    pub fn step(&self, record: StepRecord) {
        self.offer(Record::Step(record));
    }

    fn offer(&self, record: Record) {
        if let Some(sender) = &self.sender {
            if let Err(TrySendError::Full(_)) = sender.try_send(record) {
                self.dropped.fetch_add(1, Ordering::Relaxed);
            }
        }
    }

    /// Why the writer stopped writing (once: later calls return None until it fails again,
    /// which it cannot, as it has stopped).
    pub fn take_failure(&self) -> Option<String> {
        self.failure.lock().ok().and_then(|mut slot| slot.take())
    }

    /// Records dropped because the writer fell behind.
    pub fn dropped(&self) -> u64 {
        self.dropped.load(Ordering::Relaxed)
    }

    /// Path of the tlog (the ground stations' side).
    pub fn tlog_path(&self) -> &Path {
        &self.tlog_path
    }

    /// Path of the vehicle link's tlog.
    pub fn vehicle_tlog_path(&self) -> &Path {
        &self.vehicle_tlog_path
    }

    /// Path of the step CSV.
    pub fn csv_path(&self) -> &Path {
        &self.csv_path
    }

    /// Flushes everything queued and stops the writer.
    pub fn close(mut self) -> io::Result<()> {
        self.finish()
    }

    fn finish(&mut self) -> io::Result<()> {
        self.sender.take();
        match self.writer.take() {
            Some(writer) => writer
                .join()
                .unwrap_or_else(|_| Err(io::Error::other("log writer panicked"))),
            None => Ok(()),
        }
    }
}

impl Drop for RunLog {
    fn drop(&mut self) {
        let _ = self.finish();
    }
}

fn write_loop(
    receiver: Receiver<Record>,
    mut tlogs: [BufWriter<File>; 2],
    mut csv: BufWriter<File>,
) -> io::Result<()> {
    let mut last_flush = Instant::now();
    loop {
        match receiver.recv_timeout(FLUSH_INTERVAL) {
            Ok(Record::Frame {
                side,
                unix_us,
                bytes,
            }) => {
                let tlog = &mut tlogs[usize::from(side == Side::Vehicle)];
                tlog.write_all(&unix_us.to_be_bytes())?;
                tlog.write_all(&bytes)?;
            }
            Ok(Record::Step(step)) => step.write_csv(&mut csv)?,
            Err(RecvTimeoutError::Timeout) => {}
            Err(RecvTimeoutError::Disconnected) => break,
        }
        if last_flush.elapsed() >= FLUSH_INTERVAL {
            for tlog in &mut tlogs {
                tlog.flush()?;
            }
            csv.flush()?;
            last_flush = Instant::now();
        }
    }
    for tlog in &mut tlogs {
        tlog.flush()?;
        tlog.get_ref().sync_all()?;
    }
    csv.flush()?;
    csv.get_ref().sync_all()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn writes_tlog_records_and_step_csv() {
        let dir = std::env::temp_dir().join(format!("depthpilot-log-test-{}", std::process::id()));
        let log = RunLog::create(&dir, "run").unwrap();
        log.frame(0x0102_0304_0506_0708, &[0xFD, 1, 2]);
        log.vehicle_frame(9, &[0xFE, 3]);
        log.step(StepRecord {
            t: 1.5,
            depth: 1.0,
            speed: 0.01,
            z_d: 2.0,
            z_ref: 2.0,
            u: 30.0,
            alpha: 0.0,
            n: 30,
            solve_us: 1.25,
            mode: "AUTO",
        });
        let (tlog, vehicle, csv) = (
            log.tlog_path().to_owned(),
            log.vehicle_tlog_path().to_owned(),
            log.csv_path().to_owned(),
        );
        assert_eq!(vehicle, dir.join("run.vehicle.tlog"));
        log.close().unwrap();
        let bytes = std::fs::read(tlog).unwrap();
        assert_eq!(bytes, [1, 2, 3, 4, 5, 6, 7, 8, 0xFD, 1, 2]);
        let bytes = std::fs::read(vehicle).unwrap();
        assert_eq!(bytes, [0, 0, 0, 0, 0, 0, 0, 9, 0xFE, 3]);
        let text = std::fs::read_to_string(csv).unwrap();
        let mut lines = text.lines();
        assert_eq!(lines.next(), Some(STEP_CSV_HEADER));
        assert_eq!(
            lines.next(),
            Some("1.5000,1.00000,0.01000,2.00000,2.00000,30.0000,0.00000,30,1.25,AUTO")
        );
        std::fs::remove_dir_all(dir).unwrap();
    }

    #[test]
    fn a_second_run_with_the_same_stem_does_not_overwrite_the_first() {
        let dir = std::env::temp_dir().join(format!("depthpilot-log-stem-{}", std::process::id()));
        let first = RunLog::create(&dir, "run").unwrap();
        first.frame(1, &[0xFD]);
        let first_tlog = first.tlog_path().to_owned();
        first.close().unwrap();
        let second = RunLog::create(&dir, "run").unwrap();
        assert_eq!(second.tlog_path(), dir.join("run-1.tlog"));
        assert_eq!(second.csv_path(), dir.join("run-1.csv"));
        second.close().unwrap();
        assert_eq!(
            std::fs::read(first_tlog).unwrap().len(),
            9,
            "first log kept"
        );
        std::fs::remove_dir_all(dir).unwrap();
    }
}

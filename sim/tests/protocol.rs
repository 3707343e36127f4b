//! The real `depthpilot-sim` binary, black-box: pymavlink protocol checks
//! (tests/python/sim_protocol.py), every listen mode, client reconnects, exit codes.

mod common;
#[path = "../../tests/common/python.rs"]
mod venv;

use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::Duration;

use depthpilot_link::{ByteLink, FrameEncoder, FrameParser, FramedLink, LinkAddress};
use mavlink::dialects::ardupilotmega::{self as apm, MavMessage};
use tokio::time::timeout;

use common::gcs_heartbeat;

const BIN: &str = env!("CARGO_BIN_EXE_depthpilot-sim");
const WAIT: Duration = Duration::from_secs(10);

fn workspace() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .expect("workspace root")
        .to_path_buf()
}

/// The workspace's venv python, looked up as the root crate's tests do (panics rather than skip).
fn python() -> PathBuf {
    venv::venv_python(&workspace())
}

/// A running simulator; killed on drop.
struct Sim {
    child: Child,
    /// The address it printed: for `*in` modes the bound one (port 0 resolved).
    address: LinkAddress,
}

impl Sim {
    fn start(listen: &str, extra: &[&str]) -> Sim {
        let mut child = Command::new(BIN)
            .args(["--listen", listen, "--seed", "7"])
            .args(extra)
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .expect("spawn depthpilot-sim");
        let stdout = child.stdout.take().expect("stdout");
        let mut lines = BufReader::new(stdout).lines();
        let address = loop {
            let line = lines
                .next()
                .expect("depthpilot-sim exited before printing its address")
                .expect("read stdout");
            if let Some(rest) = line.split(" on ").nth(1) {
                let addr = rest.split_whitespace().next().unwrap_or_default();
                break addr.parse().expect("printed address parses");
            }
        };
        // Keep draining stdout so the child never blocks on a full pipe.
        std::thread::spawn(move || for _ in lines {});
        Sim { child, address }
    }

    fn port(&self) -> u16 {
        self.address.socket_addr().expect("network address").port()
    }

    fn terminate(mut self) -> std::process::ExitStatus {
        let pid = self.child.id().to_string();
        let sent = Command::new("kill").args(["-TERM", &pid]).status();
        assert!(sent.map(|s| s.success()).unwrap_or(false), "kill -TERM");
        let status = self.child.wait().expect("wait");
        std::mem::forget(self);
        status
    }
}

impl Drop for Sim {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn run_bin(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .output()
        .expect("run depthpilot-sim")
}

fn time_boot_ms(msg: &MavMessage) -> Option<u32> {
    match msg {
        MavMessage::GLOBAL_POSITION_INT(d) => Some(d.time_boot_ms),
        MavMessage::ATTITUDE(d) => Some(d.time_boot_ms),
        MavMessage::SCALED_PRESSURE2(d) => Some(d.time_boot_ms),
        MavMessage::LOCAL_POSITION_NED(d) => Some(d.time_boot_ms),
        MavMessage::NAMED_VALUE_FLOAT(d) => Some(d.time_boot_ms),
        _ => None,
    }
}

/// Reads frames until one with a HEARTBEAT from the vehicle and one with a sim timestamp arrive;
/// returns that timestamp.
async fn heartbeat_and_time(link: &mut FramedLink) -> u32 {
    let mut heartbeat = false;
    let mut time = None;
    while !(heartbeat && time.is_some()) {
        let frame = timeout(WAIT, link.recv())
            .await
            .expect("no telemetry from the simulator")
            .expect("recv");
        if let MavMessage::HEARTBEAT(hb) = &frame.message {
            assert_eq!(hb.mavtype, apm::MavType::MAV_TYPE_SUBMARINE);
            heartbeat = true;
        }
        time = time.or(time_boot_ms(&frame.message));
    }
    time.unwrap_or_default()
}

#[test]
fn pymavlink_protocol_checks_against_the_binary() {
    let python = python();
    let sim = Sim::start("tcpin:127.0.0.1:0", &["--speedup", "5"]);
    let url = format!("tcp:127.0.0.1:{}", sim.port());
    let out = Command::new(&python)
        .arg(workspace().join("tests/python/sim_protocol.py"))
        .args(["--url", &url, "--speedup", "5"])
        .output()
        .expect("run python");
    print!("{}", String::from_utf8_lossy(&out.stdout));
    eprint!("{}", String::from_utf8_lossy(&out.stderr));
    assert!(
        out.status.success(),
        "sim_protocol.py failed: {}",
        out.status
    );
    let status = sim.terminate();
    assert_eq!(status.code(), Some(0), "SIGTERM must exit 0");
}

#[tokio::test]
async fn tcpin_keeps_simulating_across_client_reconnects() {
    let sim = Sim::start("tcpin:127.0.0.1:0", &["--speedup", "10"]);
    let addr: LinkAddress = format!("tcpout:127.0.0.1:{}", sim.port()).parse().unwrap();
    let mut first = FramedLink::open(&addr, 255, 190).await.unwrap();
    let t1 = heartbeat_and_time(&mut first).await;
    drop(first);
    tokio::time::sleep(Duration::from_millis(300)).await;
    let mut second = FramedLink::open(&addr, 255, 190).await.unwrap();
    let t2 = heartbeat_and_time(&mut second).await;
    // 300 ms wall at 10x is 3 s of sim time that must have passed while nobody was connected.
    assert!(
        t2 > t1 + 1000,
        "sim time {t1} -> {t2} ms: it did not keep running"
    );
}

#[tokio::test]
async fn udpin_answers_the_client_that_speaks() {
    let sim = Sim::start("udpin:127.0.0.1:0", &["--speedup", "5"]);
    let addr = LinkAddress::UdpOut(sim.address.socket_addr().unwrap());
    let mut link = FramedLink::open(&addr, 255, 190).await.unwrap();
    link.send(&gcs_heartbeat()).await.unwrap();
    heartbeat_and_time(&mut link).await;
}

#[tokio::test]
async fn udpout_and_tcpout_reach_a_waiting_ground_station() {
    // udpout: the simulator sends to us unasked.
    let gcs = ByteLink::open(&"udpin:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let port = gcs.local_addr().unwrap().port();
    let _udp_sim = Sim::start(&format!("udpout:127.0.0.1:{port}"), &[]);
    let mut gcs = FramedLink::new(gcs, FrameEncoder::new(255, 190));
    heartbeat_and_time(&mut gcs).await;

    // tcpout: the simulator connects to us.
    let listener = ByteLink::open(&"tcpin:127.0.0.1:0".parse().unwrap())
        .await
        .unwrap();
    let port = listener.local_addr().unwrap().port();
    let _tcp_sim = Sim::start(&format!("tcpout:127.0.0.1:{port}"), &[]);
    let mut gcs = FramedLink::new(listener, FrameEncoder::new(255, 190));
    heartbeat_and_time(&mut gcs).await;
}

#[test]
fn bad_arguments_exit_2_with_one_line() {
    for args in [
        &["--listen", "bogus"][..],
        &["--listen", "tcpin:127.0.0.1:notaport"],
        &["--speedup", "0"],
        &["--speedup", "nan"],
        &["--speedup", "-3"],
        &["--param", "NOT_A_PARAM=1"],
        &["--param", "SIM_NO_EQUALS"],
        &["--param", "JS_GAIN=nan"],
        &["--listen", "sim:"],
        &["--frobnicate"],
    ] {
        let out = run_bin(args);
        let stderr = String::from_utf8_lossy(&out.stderr);
        assert_eq!(out.status.code(), Some(2), "{args:?}: {stderr}");
        let first = stderr.lines().next().unwrap_or_default();
        assert!(first.starts_with("error"), "{args:?}: {stderr}");
    }
}

#[test]
fn help_lists_every_sim_parameter_with_its_unit() {
    let out = run_bin(&["--help"]);
    assert_eq!(out.status.code(), Some(0));
    let help = String::from_utf8_lossy(&out.stdout);
    let table = depthpilot_sim::param_table();
    assert!(table.iter().any(|p| p.name.starts_with("SIM_")));
    for p in table.iter().filter(|p| p.name.starts_with("SIM_")) {
        let line = help
            .lines()
            .find(|l| l.split_whitespace().next() == Some(p.name))
            .unwrap_or_else(|| panic!("{} missing from --help", p.name));
        let unit = if p.unit.is_empty() { "-" } else { p.unit };
        assert!(line.contains(&format!("[{unit}]")), "{line}");
    }
}

#[test]
fn parser_reads_the_binary_output_without_errors() {
    // Raw bytes straight off a tcpin link: the simulator's framing must be clean.
    let rt = tokio::runtime::Runtime::new().unwrap();
    rt.block_on(async {
        let sim = Sim::start("tcpin:127.0.0.1:0", &["--speedup", "10"]);
        let addr: LinkAddress = format!("tcpout:127.0.0.1:{}", sim.port()).parse().unwrap();
        let mut link = ByteLink::open(&addr).await.unwrap();
        let mut parser = FrameParser::new();
        let mut buf = [0u8; 4096];
        while parser.stats().frames < 50 {
            let n = timeout(WAIT, link.recv(&mut buf)).await.unwrap().unwrap();
            parser.push(&buf[..n]);
            while parser.next_frame().is_some() {}
        }
        let stats = parser.stats();
        assert_eq!(
            (stats.crc_errors, stats.skipped_bytes, stats.decode_errors),
            (0, 0, 0)
        );
    });
}

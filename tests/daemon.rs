//! The daemon as a real process (`grassd run --config …`) on replay configs with injected
//! faults, observed from this test process through iceoryx2 (a separate subscriber process)
//! and through a `NOTIFY_SOCKET` the test owns.
//!
//! Frames are 160x120 (the fixtures scaled down by 4, written into a temp folder) so a debug
//! build keeps up; timeouts are generous for the same reason. Nothing here asserts speed: the
//! fail-safe checks are invariants over every message received ("no message shows a camera's
//! sector as known once its data is older than its timeout"), plus the transitions that must be
//! observed. Every wait has a watchdog so a hung daemon fails the test instead of hanging it.

use std::collections::HashMap;
use std::io::Read as _;
use std::os::unix::net::UnixDatagram;
use std::path::{Path, PathBuf};
use std::process::{Child, Command, ExitStatus, Stdio};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use grassd::frame::{load_rgb, save_rgb_png, RgbImage};
use grassd::msg::{self, bin_kind, flags, Freespace, Mask};
use grassd::publish::subscribe::{self, Subscription};
use iceoryx2::prelude::*;

static COUNTER: AtomicUsize = AtomicUsize::new(0);

/// A unique service prefix / node name per test daemon, so tests can run in parallel.
fn unique(tag: &str) -> String {
    format!(
        "t{}{}{}",
        std::process::id(),
        tag,
        COUNTER.fetch_add(1, Ordering::Relaxed)
    )
}

/// Writes the six fixtures scaled down to 160x120 (nearest neighbour) into `dir`.
fn small_fixtures(dir: &Path) -> Vec<PathBuf> {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay");
    (0..6)
        .map(|i| {
            let img = load_rgb(&src.join(format!("weed0{i}.jpg"))).expect("fixture");
            let mut small = RgbImage::new(160, 120);
            for y in 0..120 {
                for x in 0..160 {
                    small.put_pixel(x, y, img.pixel(x * 4, y * 4));
                }
            }
            let p = dir.join(format!("small{i}.png"));
            save_rgb_png(&p, &small).expect("write fixture");
            p
        })
        .collect()
}

struct Cam {
    id: &'static str,
    yaw: f64,
    faults: &'static str,
}

/// A replay config: every camera replays the small fixtures at `fps`, DFK 21AF04-like
/// intrinsics scaled to 160x120, 0.75 m high, 45° down, facing `yaw`.
/// One camera "front", facing forward, at 10 fps: its config in `dir`, and its prefix.
fn front_camera_config(dir: &Path, tag: &str) -> (PathBuf, String) {
    let prefix = unique(tag);
    let cams = [Cam {
        id: "front",
        yaw: 0.0,
        faults: "",
    }];
    (write_config(dir, &prefix, &cams, 10.0, TIMEOUT_MS), prefix)
}

fn write_config(dir: &Path, prefix: &str, cams: &[Cam], fps: f64, timeout_ms: u64) -> PathBuf {
    let images = small_fixtures(dir);
    let list = images
        .iter()
        .map(|p| format!("{:?}", p.display().to_string()))
        .collect::<Vec<_>>()
        .join(", ");
    let mut t = format!(
        "workers = 2\nnode-name = \"{prefix}\"\n\n[publish]\nservice-prefix = \"{prefix}\"\n\n[fail-safe]\ncamera-timeout-ms = {timeout_ms}\nready-timeout-ms = 10000\nreopen-backoff-initial-ms = 100\nreopen-backoff-max-ms = 400\n"
    );
    for c in cams {
        t.push_str(&format!(
            "\n[[camera]]\nid = \"{}\"\nwidth = 160\nheight = 120\n[camera.source]\nbackend = \"replay\"\nimages = [{list}]\nfps = {fps}\nfaults = [{}]\n[camera.calibration]\npose = {{ x = 0.0, y = 0.0, z = 0.75, yaw = {}, pitch = 45.0, roll = 0.0 }}\n[camera.calibration.intrinsics]\nwidth = 160\nheight = 120\nfx = 178.5\nfy = 178.5\ncx = 80.0\ncy = 60.0\n",
            c.id, c.faults, c.yaw
        ));
    }
    let path = dir.join("grassd.toml");
    std::fs::write(&path, t).expect("write config");
    path
}

/// The daemon child process; killed on drop if still running.
struct Daemon {
    child: Child,
    log: Arc<Mutex<String>>,
    /// The stderr reader: it ends at EOF, once the daemon has exited.
    reader: Option<std::thread::JoinHandle<()>>,
}

impl Daemon {
    fn spawn(config: &Path, env: &[(&str, &str)]) -> Daemon {
        let mut cmd = Command::new(env!("CARGO_BIN_EXE_grassd"));
        cmd.arg("run").arg("--config").arg(config);
        cmd.env("RUST_LOG", "grassd=info,iceoryx2=error")
            .env("NO_COLOR", "1")
            .env_remove("NOTIFY_SOCKET")
            .env_remove("WATCHDOG_USEC");
        for (k, v) in env {
            cmd.env(k, v);
        }
        cmd.stdout(Stdio::null()).stderr(Stdio::piped());
        let mut child = cmd.spawn().expect("spawn grassd");
        let mut stderr = child.stderr.take().expect("stderr");
        let log = Arc::new(Mutex::new(String::new()));
        let sink = Arc::clone(&log);
        let reader = std::thread::spawn(move || {
            let mut buf = [0u8; 4096];
            while let Ok(n) = stderr.read(&mut buf) {
                if n == 0 {
                    break;
                }
                sink.lock()
                    .unwrap()
                    .push_str(&String::from_utf8_lossy(&buf[..n]));
            }
        });
        Daemon {
            child,
            log,
            reader: Some(reader),
        }
    }

    fn pid(&self) -> i32 {
        self.child.id() as i32
    }

    fn signal(&self, sig: i32) {
        #[allow(unsafe_code)]
        // SAFETY: sending a signal to a pid we spawned and have not reaped yet.
        unsafe {
            libc::kill(self.pid(), sig);
        }
    }

    fn sigterm(&self) {
        #[allow(unsafe_code)]
        // SAFETY: sending a signal to a pid we spawned and have not reaped yet.
        unsafe {
            libc::kill(self.pid(), libc::SIGTERM);
        }
    }

    /// Waits for exit; panics (after killing it) when it takes longer than `watchdog`.
    fn wait(&mut self, watchdog: Duration) -> ExitStatus {
        self.wait_exited_at(watchdog).0
    }

    /// [`Daemon::wait`], also giving when the exit was seen (before the wait for the log).
    fn wait_exited_at(&mut self, watchdog: Duration) -> (ExitStatus, Instant) {
        let end = Instant::now() + watchdog;
        loop {
            if let Some(st) = self.child.try_wait().expect("try_wait") {
                let exited = Instant::now();
                // The whole log: the reader ends at the pipe's EOF (watchdog: 10 s).
                if let Some(r) = self.reader.take() {
                    let end = Instant::now() + Duration::from_secs(10);
                    while !r.is_finished() {
                        assert!(Instant::now() < end, "stderr reader still running");
                        std::thread::sleep(Duration::from_millis(5));
                    }
                    r.join().expect("stderr reader");
                }
                return (st, exited);
            }
            if Instant::now() > end {
                let _ = self.child.kill();
                panic!(
                    "grassd did not exit within {watchdog:?}; log:\n{}",
                    self.log()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn log(&self) -> String {
        self.log.lock().unwrap().clone()
    }

    /// `key=value` fields of the daemon's "final counters" line for `camera`.
    fn final_counters(&self, camera: &str) -> HashMap<String, String> {
        let log = self.log();
        let line = log
            .lines()
            .find(|l| l.contains("final counters") && l.contains(&format!("camera={camera} ")))
            .unwrap_or_else(|| panic!("no final counters for {camera} in log:\n{log}"));
        line.split_whitespace()
            .filter_map(|tok| tok.split_once('='))
            .map(|(k, v)| (strip_ansi(k), strip_ansi(v)))
            .collect()
    }
}

fn strip_ansi(s: &str) -> String {
    let mut out = String::new();
    let mut esc = false;
    for c in s.chars() {
        match (esc, c) {
            (false, '\u{1b}') => esc = true,
            (true, 'm') => esc = false,
            (true, _) => {}
            (false, c) => out.push(c),
        }
    }
    out
}

fn num(m: &HashMap<String, String>, k: &str) -> u64 {
    m.get(k)
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no numeric {k} in {m:?}"))
}

impl Drop for Daemon {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

/// What the subscriber keeps of one freespace message.
#[derive(Clone, Debug)]
struct FsRec {
    sequence: u64,
    flags: u32,
    camera_mask: u32,
    publish_ns: u64,
    capture_ns: u64,
    /// Per camera: bins of its own sector that are not UNKNOWN.
    sector_known: Vec<usize>,
    /// Per camera: newest capture time of an OK mask received by the time this was evaluated.
    mask_capture_ns: Vec<u64>,
}

#[derive(Clone, Debug)]
struct MaskRec {
    camera: usize,
    flags: u32,
    capture_ns: u64,
    publish_ns: u64,
    vote_threshold: u32,
}

/// Receives freespace and masks in a background thread until stopped.
struct Collector {
    fs: Arc<Mutex<Vec<FsRec>>>,
    masks: Arc<Mutex<Vec<MaskRec>>>,
    stop: Arc<std::sync::atomic::AtomicBool>,
    handle: Option<std::thread::JoinHandle<()>>,
}

/// Bins whose centre is within `half_width_deg` of `yaw_deg`.
fn sector_bins(f: &Freespace, yaw_deg: f64, half_width_deg: f64) -> Vec<usize> {
    (0..f.bin_count as usize)
        .filter(|&i| {
            let c = (f.angle_min as f64 + (i as f64 + 0.5) * f.angle_increment as f64).to_degrees();
            let d = (c - yaw_deg + 540.0).rem_euclid(360.0) - 180.0;
            d.abs() <= half_width_deg
        })
        .collect()
}

impl Collector {
    fn start(prefix: &str, cameras: &[(&'static str, f64)]) -> Collector {
        let fs = Arc::new(Mutex::new(Vec::new()));
        let masks = Arc::new(Mutex::new(Vec::new()));
        let stop = Arc::new(std::sync::atomic::AtomicBool::new(false));
        let (fs2, masks2, stop2) = (Arc::clone(&fs), Arc::clone(&masks), Arc::clone(&stop));
        let prefix = prefix.to_string();
        let cameras: Vec<(&'static str, f64)> = cameras.to_vec();
        let handle = std::thread::spawn(move || {
            let node =
                subscribe::node::<ipc::Service>(&format!("{prefix}sub")).expect("subscriber node");
            let mut fsub =
                Subscription::<ipc::Service, Freespace>::new(&msg::service::freespace_in(&prefix))
                    .unwrap();
            let mut msubs: Vec<Subscription<ipc::Service, Mask>> = cameras
                .iter()
                .map(|(id, _)| Subscription::new(&msg::service::mask_in(&prefix, id)).unwrap())
                .collect();
            let mut latest_capture = vec![0u64; cameras.len()];
            while !stop2.load(Ordering::Relaxed) {
                let _ = fsub.connect(&node);
                for m in msubs.iter_mut() {
                    let _ = m.connect(&node);
                }
                // Freespace first, then the masks published before it (see the module docs of
                // the sink: a mask is published before the freespace that uses it).
                let mut pending = Vec::new();
                while let Ok(Some(s)) = fsub.receive() {
                    let f: &Freespace = &s;
                    let sector_known = cameras
                        .iter()
                        .map(|&(_, yaw)| {
                            sector_bins(f, yaw, 10.0)
                                .into_iter()
                                .filter(|&b| f.kinds[b] != bin_kind::UNKNOWN)
                                .count()
                        })
                        .collect();
                    pending.push(FsRec {
                        sequence: f.header.sequence,
                        flags: f.header.flags,
                        camera_mask: f.header.camera_mask,
                        publish_ns: f.header.publish_monotonic_ns,
                        capture_ns: f.header.capture_monotonic_ns,
                        sector_known,
                        mask_capture_ns: Vec::new(),
                    });
                }
                for (i, sub) in msubs.iter_mut().enumerate() {
                    while let Ok(Some(s)) = sub.receive() {
                        let m: &Mask = &s;
                        if m.header.flags == flags::OK {
                            latest_capture[i] =
                                latest_capture[i].max(m.header.capture_monotonic_ns);
                        }
                        masks2.lock().unwrap().push(MaskRec {
                            camera: i,
                            flags: m.header.flags,
                            capture_ns: m.header.capture_monotonic_ns,
                            publish_ns: m.header.publish_monotonic_ns,
                            vote_threshold: m.vote_threshold,
                        });
                    }
                }
                for mut p in pending {
                    p.mask_capture_ns = latest_capture.clone();
                    fs2.lock().unwrap().push(p);
                }
                std::thread::sleep(Duration::from_millis(1));
            }
        });
        Collector {
            fs,
            masks,
            stop,
            handle: Some(handle),
        }
    }

    fn freespace(&self) -> Vec<FsRec> {
        self.fs.lock().unwrap().clone()
    }

    fn masks(&self) -> Vec<MaskRec> {
        self.masks.lock().unwrap().clone()
    }

    /// Waits until `pred` holds for the messages so far, or panics after `watchdog`.
    fn wait_until(
        &self,
        what: &str,
        watchdog: Duration,
        daemon: &Daemon,
        pred: impl Fn(&[FsRec], &[MaskRec]) -> bool,
    ) {
        let end = Instant::now() + watchdog;
        while !pred(&self.freespace(), &self.masks()) {
            if Instant::now() > end {
                panic!(
                    "timed out waiting for {what}; daemon log:\n{}",
                    daemon.log()
                );
            }
            std::thread::sleep(Duration::from_millis(10));
        }
    }

    fn finish(mut self) -> (Vec<FsRec>, Vec<MaskRec>) {
        // Give the last messages a moment to be read.
        std::thread::sleep(Duration::from_millis(200));
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.handle.take() {
            h.join().expect("collector thread");
        }
        (self.freespace(), self.masks())
    }
}

/// Asserts the fail-safe invariants over every freespace message for camera `i`.
fn assert_never_claims_stale_data(fs: &[FsRec], i: usize, timeout_ns: u64) {
    for f in fs {
        if f.flags & flags::STOPPING != 0 {
            continue;
        }
        let claimed = f.camera_mask & (1 << i) != 0;
        if f.sector_known[i] > 0 {
            assert!(claimed, "freespace #{} shows camera {i}'s sector as known without the camera being fresh: {f:?}", f.sequence);
        }
        if claimed {
            // Before the subscriber saw any mask of this camera it cannot judge the age (the
            // freespace service can be read before the mask that went out just ahead of it).
            if f.mask_capture_ns[i] != 0 {
                // The header's capture time is the oldest contributing camera's, so a
                // controller that judges the message by it never uses a sector older than that.
                assert!(
                    f.capture_ns <= f.mask_capture_ns[i],
                    "freespace #{} claims capture at {} ns, newer than camera {i}'s data ({} ns): {f:?}",
                    f.sequence,
                    f.capture_ns,
                    f.mask_capture_ns[i]
                );
                let age = f.publish_ns.saturating_sub(f.mask_capture_ns[i]);
                assert!(
                    age <= timeout_ns,
                    "freespace #{} used camera {i}'s data {} ms old (timeout {} ms): {f:?}",
                    f.sequence,
                    age / 1_000_000,
                    timeout_ns / 1_000_000
                );
            }
        } else {
            assert_eq!(
                f.flags & (flags::DEGRADED | flags::CAMERA_DOWN),
                flags::DEGRADED | flags::CAMERA_DOWN,
                "freespace #{} lacks DEGRADED|CAMERA_DOWN with camera {i} missing",
                f.sequence
            );
        }
    }
}

const TIMEOUT_MS: u64 = 400;

#[test]
fn a_stalled_cameras_sector_goes_unknown_within_its_timeout_and_comes_back_when_frames_resume() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("stall");
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "",
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: "{ at-frame = 25, kind = \"stall\", duration-ms = 2500 }",
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    let w = Duration::from_secs(60);
    let known = |f: &FsRec| f.sector_known[1] > 0 && f.camera_mask & 2 != 0;
    collector.wait_until("the rear sector known", w, &daemon, |fs, _| {
        fs.iter().any(known)
    });
    collector.wait_until(
        "the rear sector UNKNOWN during the stall",
        w,
        &daemon,
        |fs, _| {
            let first_known = fs.iter().position(known);
            first_known.is_some_and(|k| {
                fs[k..]
                    .iter()
                    .any(|f| f.sector_known[1] == 0 && f.camera_mask & 2 == 0)
            })
        },
    );
    collector.wait_until(
        "the rear sector known again after the stall",
        w,
        &daemon,
        |fs, _| {
            let Some(k) = fs.iter().position(known) else {
                return false;
            };
            let Some(u) = fs[k..]
                .iter()
                .position(|f| f.sector_known[1] == 0 && f.camera_mask & 2 == 0)
            else {
                return false;
            };
            fs[k + u..].iter().any(known)
        },
    );
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    let (fs, _masks) = collector.finish();
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
    assert_never_claims_stale_data(&fs, 1, TIMEOUT_MS * 1_000_000);
    assert_never_claims_stale_data(&fs, 0, TIMEOUT_MS * 1_000_000);
    // The front camera kept its sector while the rear one stalled.
    let stalled: Vec<&FsRec> = fs
        .iter()
        .filter(|f| f.camera_mask & 2 == 0 && f.flags & flags::STOPPING == 0)
        .collect();
    assert!(
        stalled.iter().any(|f| f.sector_known[0] > 0),
        "front sector lost during the rear stall"
    );
    // How late was the transition? (reported, not asserted: the invariant above is the rule)
    if let Some(first) = fs
        .iter()
        .skip_while(|f| !known(f))
        .find(|f| f.camera_mask & 2 == 0)
    {
        eprintln!(
            "rear went UNKNOWN {} ms after its last capture (timeout {TIMEOUT_MS} ms)",
            first.publish_ns.saturating_sub(first.mask_capture_ns[1]) / 1_000_000
        );
    }
}

#[test]
fn a_disconnected_camera_is_reopened_and_corrupt_frames_are_counted_not_published() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("disc");
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "{ at-frame = 5, kind = \"corrupt\" }, { at-frame = 8, kind = \"truncated\" }, { at-frame = 11, kind = \"wrong-size\", width = 8, height = 8 }, { at-frame = 20, kind = \"disconnect\", down-for-ms = 1200 }",
        },
        Cam { id: "rear", yaw: 180.0, faults: "" },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    let w = Duration::from_secs(60);
    // The daemon logged front's reconnection, and front masks resumed after a gap of at least
    // the disconnect. The log is what proves the reopen: a gap alone could be a stalled host.
    let reconnected = || {
        daemon
            .log()
            .lines()
            .any(|l| l.contains("camera reconnected") && l.contains("front"))
    };
    let reopened = |masks: &[MaskRec]| {
        let caps: Vec<u64> = masks
            .iter()
            .filter(|m| m.camera == 0 && m.flags == flags::OK)
            .map(|m| m.capture_ns)
            .collect();
        caps.windows(2)
            .position(|p| p[1].saturating_sub(p[0]) >= 1_000_000_000)
            .is_some_and(|g| caps.len() >= g + 5)
    };
    collector.wait_until(
        "front reconnected and its masks resuming after the disconnect",
        w,
        &daemon,
        |_, m| reopened(m) && reconnected(),
    );
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    let (fs, masks) = collector.finish();
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
    let front = daemon.final_counters("front");
    assert!(
        num(&front, "reconnects") >= 1,
        "front was not reopened: {front:?}"
    );
    assert_eq!(
        num(&front, "corrupt"),
        2,
        "corrupt + truncated frames counted as corrupt: {front:?}"
    );
    assert_eq!(num(&front, "wrong_size"), 1, "{front:?}");
    assert_eq!(front["accounted"], "true", "{front:?}");
    // ...by counting each frame where it was: no thread was left to count by difference.
    let stopped = strip_ansi(
        daemon
            .log()
            .lines()
            .find(|l| l.contains("unjoined_in_flight="))
            .expect("the daemon's stopped line"),
    );
    assert!(
        stopped
            .split_whitespace()
            .any(|t| t == "unjoined_in_flight=0"),
        "{stopped}"
    );
    let (cap, publ, drop) = (
        num(&front, "captured"),
        num(&front, "published"),
        num(&front, "dropped"),
    );
    assert_eq!(
        cap,
        publ + drop,
        "captured = published + dropped: {front:?}"
    );
    // The damaged frames are among the dropped ones, not published.
    assert!(
        drop >= 3,
        "corrupt and wrong-size frames dropped: {front:?}"
    );
    assert_never_claims_stale_data(&fs, 0, TIMEOUT_MS * 1_000_000);
    // While front was down its masks said so.
    assert!(
        masks
            .iter()
            .any(|m| m.camera == 0 && m.flags & flags::CAMERA_DOWN != 0),
        "no CAMERA_DOWN mask for the disconnected camera"
    );
}

#[test]
fn a_lost_cameras_sector_goes_unknown_when_it_is_lost_not_a_timeout_later() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("lost");
    // The longest timeout a config may set; the camera is down for less than that.
    const LONG_MS: u64 = 5000;
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "{ at-frame = 20, kind = \"disconnect\", down-for-ms = 3000 }",
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: "",
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, LONG_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    let w = Duration::from_secs(60);
    let known = |f: &FsRec| f.sector_known[0] > 0 && f.camera_mask & 1 != 0;
    // Front left out while its newest result is still younger than its timeout: only the
    // camera's state can have said so.
    let lost_early = |f: &FsRec| {
        f.flags & flags::STOPPING == 0
            && f.camera_mask & 1 == 0
            && f.mask_capture_ns[0] != 0
            && f.publish_ns.saturating_sub(f.mask_capture_ns[0]) < LONG_MS * 1_000_000 / 2
    };
    collector.wait_until(
        "the front sector UNKNOWN while the camera is down, well within its timeout",
        w,
        &daemon,
        |fs, _| {
            fs.iter()
                .position(known)
                .is_some_and(|k| fs[k..].iter().any(lost_early))
        },
    );
    collector.wait_until(
        "the front sector known again after the reconnect",
        w,
        &daemon,
        |fs, _| {
            fs.iter()
                .position(lost_early)
                .is_some_and(|u| fs[u..].iter().any(known))
        },
    );
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    let (fs, _) = collector.finish();
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
    let lost = fs.iter().find(|f| lost_early(f)).expect("seen above");
    assert_eq!(lost.sector_known[0], 0, "{lost:?}");
    assert_eq!(
        lost.flags & (flags::DEGRADED | flags::CAMERA_DOWN),
        flags::DEGRADED | flags::CAMERA_DOWN,
        "{lost:?}"
    );
    assert!(
        daemon
            .log()
            .contains("camera not streaming: its sector is UNKNOWN"),
        "log:\n{}",
        daemon.log()
    );
    assert_never_claims_stale_data(&fs, 0, LONG_MS * 1_000_000);
}

/// A camera with a `model` of its own (one `grassd calibrate` re-chose for it) runs that model,
/// and its masks carry its model's vote threshold; the other cameras keep the config's model.
#[test]
fn a_camera_with_its_own_model_publishes_that_models_vote_threshold() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("own");
    let cams = [
        Cam {
            id: "a",
            yaw: 0.0,
            faults: "",
        },
        Cam {
            id: "b",
            yaw: 180.0,
            faults: "",
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    // Camera a: the config's model, the thesis vote moved to 0.75 (as calibrate would move
    // it). Camera b: its own, the learned default with its grass envelope.
    let top = dir.path().join("top.json");
    let mut top_model = grassd::vision::Model::thesis_default();
    top_model.vote_threshold = 0.75;
    top_model.save(&top).unwrap();
    let own = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/models/default.json");
    let text = std::fs::read_to_string(&cfg)
        .unwrap()
        .replacen(
            "id = \"b\"\n",
            &format!("id = \"b\"\nmodel = {:?}\n", own.display().to_string()),
            1,
        )
        .replacen(
            "workers = 2\n",
            &format!("workers = 2\nmodel = {:?}\n", top.display().to_string()),
            1,
        );
    std::fs::write(&cfg, text).unwrap();
    let want_b = (grassd::vision::Model::load(&own)
        .unwrap()
        .published_vote_threshold()
        .clamp(0.0, 1.0)
        * 255.0)
        .round() as u32;
    let want_a = (top_model.published_vote_threshold() * 255.0).round() as u32;
    assert_ne!(want_a, want_b, "the test needs two different thresholds");
    let collector = Collector::start(&prefix, &[("a", 0.0), ("b", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    collector.wait_until(
        "masks of both cameras",
        Duration::from_secs(60),
        &daemon,
        |_, m| (0..2).all(|c| m.iter().any(|r| r.camera == c && r.flags == flags::OK)),
    );
    daemon.sigterm();
    assert_eq!(daemon.wait(Duration::from_secs(20)).code(), Some(0));
    let (_, masks) = collector.finish();
    for (camera, want) in [(0, want_a), (1, want_b)] {
        let got: Vec<u32> = masks
            .iter()
            .filter(|r| r.camera == camera)
            .map(|r| r.vote_threshold)
            .collect();
        assert!(
            !got.is_empty() && got.iter().all(|&t| t == want),
            "camera {camera}: {got:?}, want {want}"
        );
    }
    // Only b's model has a grass envelope: the cells it checked are b's alone (its grid's
    // cells per frame), not diluted by a's.
    let per_frame =
        grassd::vision::Segmenter::new(&grassd::vision::Model::load(&own).unwrap(), 160, 120)
            .unwrap()
            .grid()
            .len() as u64;
    let log = daemon.log();
    let stopped = log
        .lines()
        .find(|l| l.contains(" stopped ") && l.contains("cells="))
        .unwrap_or_else(|| panic!("no stopped line:\n{log}"));
    let field = |k: &str| -> u64 {
        stopped
            .split_whitespace()
            .find_map(|t| {
                strip_ansi(t)
                    .strip_prefix(&format!("{k}="))
                    .map(str::to_owned)
            })
            .and_then(|v| v.parse().ok())
            .unwrap_or_else(|| panic!("{k} in {stopped}"))
    };
    let (a, b) = (daemon.final_counters("a"), daemon.final_counters("b"));
    let cells = field("cells");
    assert!(
        cells % per_frame == 0
            && cells >= per_frame * num(&b, "published")
            && cells <= per_frame * num(&b, "captured")
            && num(&a, "published") > 0,
        "{stopped}"
    );
    // The vision step's mean per frame, wall and thread CPU: a thread's CPU time never
    // exceeds its wall time.
    let (wall, cpu) = (field("segment_us"), field("segment_cpu_us"));
    assert!(wall > 0 && cpu > 0 && cpu <= wall + 1, "{stopped}");
    // Where the learned models' step went, by step.
    let steps: Vec<(String, u64)> = stopped
        .split_whitespace()
        .find_map(|t| {
            strip_ansi(t)
                .strip_prefix("segment_steps_us=")
                .map(str::to_owned)
        })
        .unwrap_or_else(|| panic!("segment_steps_us in {stopped}"))
        .split(',')
        .map(|kv| {
            let (k, v) = kv
                .split_once(':')
                .unwrap_or_else(|| panic!("{kv} in {stopped}"));
            (
                k.to_owned(),
                v.parse().unwrap_or_else(|_| panic!("{kv} in {stopped}")),
            )
        })
        .collect();
    let names: Vec<&str> = steps.iter().map(|(k, _)| k.as_str()).collect();
    assert_eq!(
        names,
        ["features", "classifier", "networks", "decisions"],
        "{stopped}"
    );
    assert!(steps[0].1 > 0 && steps[1].1 > 0, "{stopped}");
}

/// `grassd snapshot`, the first step of labelling a mower's own frames: from another process,
/// it saves the daemon's frames exactly as captured, in the frame-folder layout `calibrate`
/// reads; a daemon without `[publish] frames = true` gets an error that says to set it.
#[test]
fn snapshot_saves_the_daemons_frames_as_captured_and_says_so_when_frames_are_off() {
    let dir = tempfile::tempdir().unwrap();
    let cams = [Cam {
        id: "front",
        yaw: 0.0,
        faults: "",
    }];
    let prefix = unique("snap");
    let cfg = write_config(dir.path(), &prefix, &cams, 20.0, TIMEOUT_MS);
    let text = std::fs::read_to_string(&cfg).unwrap();
    std::fs::write(
        &cfg,
        text.replacen("[publish]\n", "[publish]\nframes = true\n", 1),
    )
    .unwrap();
    let fixtures: Vec<RgbImage> = (0..6)
        .map(|i| load_rgb(&dir.path().join(format!("small{i}.png"))).unwrap())
        .collect();
    let mut daemon = Daemon::spawn(&cfg, &[]);
    let out = dir.path().join("to-label");
    let snapshot = |prefix: &str, wait: &str| {
        Command::new(env!("CARGO_BIN_EXE_grassd"))
            .args([
                "snapshot", "--prefix", prefix, "--count", "3", "--every", "0.3",
            ])
            .args(["--wait", wait, "--out"])
            .arg(&out)
            .output()
            .unwrap()
    };
    let o = snapshot(&prefix, "60");
    let said = String::from_utf8_lossy(&o.stdout).into_owned();
    assert!(
        o.status.success(),
        "{said}{}\nlog:\n{}",
        String::from_utf8_lossy(&o.stderr),
        daemon.log()
    );
    daemon.sigterm();
    assert_eq!(daemon.wait(Duration::from_secs(20)).code(), Some(0));
    let mut folders: Vec<PathBuf> = std::fs::read_dir(&out)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    folders.sort();
    assert_eq!(folders.len(), 3, "{said}");
    for f in &folders {
        let name = f.file_name().unwrap().to_str().unwrap();
        assert!(name.starts_with("front-"), "{name}");
        let saved = load_rgb(&f.join("rgb.png")).unwrap();
        assert!(
            fixtures.iter().any(|fx| fx.data == saved.data),
            "{name}: not one of the replayed frames, pixel for pixel"
        );
    }
    assert!(said.contains("grassd calibrate --data"), "{said}");

    // The same daemon without frames: the snapshot says which setting is missing.
    let prefix = unique("nosnap");
    let cfg = write_config(dir.path(), &prefix, &cams, 20.0, TIMEOUT_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    collector.wait_until(
        "the daemon publishing",
        Duration::from_secs(60),
        &daemon,
        |fs, _| !fs.is_empty(),
    );
    let o = snapshot(&prefix, "1");
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains(&format!("{prefix}/front/frame")) && err.contains("`[publish] frames = true`"),
        "{err}"
    );
    assert!(
        String::from_utf8_lossy(&o.stdout).contains("saved 0 frames"),
        "no summary: {}",
        String::from_utf8_lossy(&o.stdout)
    );
    // A camera id that is not the daemon's is not blamed on `frames`.
    let o = Command::new(env!("CARGO_BIN_EXE_grassd"))
        .args([
            "snapshot",
            "--prefix",
            &prefix,
            "--cameras",
            "nope",
            "--wait",
            "1",
            "--out",
        ])
        .arg(&out)
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert_eq!(o.status.code(), Some(1), "{err}");
    assert!(
        err.contains("no such camera") && err.contains("(found: front)"),
        "{err}"
    );
    daemon.sigterm();
    assert_eq!(daemon.wait(Duration::from_secs(20)).code(), Some(0));
    drop(collector.finish());
}

#[test]
fn a_second_daemon_on_the_same_services_refuses_to_start_and_the_first_carries_on() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, prefix) = front_camera_config(dir.path(), "twice");
    let collector = Collector::start(&prefix, &[("front", 0.0)]);
    let mut first = Daemon::spawn(&cfg, &[]);
    let w = Duration::from_secs(60);
    collector.wait_until("the first daemon publishing", w, &first, |fs, _| {
        !fs.is_empty()
    });
    let mut second = Daemon::spawn(&cfg, &[]);
    let status = second.wait(Duration::from_secs(30));
    assert_eq!(status.code(), Some(1), "log:\n{}", second.log());
    let log = second.log();
    assert!(
        log.contains("already has a publisher in a live process") && log.contains(&prefix),
        "log:\n{log}"
    );
    let before = collector.freespace().len();
    collector.wait_until("the first daemon still publishing", w, &first, |fs, _| {
        fs.len() > before + 10
    });
    first.sigterm();
    assert_eq!(
        first.wait(Duration::from_secs(20)).code(),
        Some(0),
        "log:\n{}",
        first.log()
    );
    let (fs, _) = collector.finish();
    // Only the first daemon's samples: one numbering, strictly increasing.
    assert!(
        fs.windows(2).all(|p| p[1].sequence > p[0].sequence),
        "interleaved sequences"
    );
}

#[test]
fn sigterm_publishes_a_last_message_flagged_stopping_and_exits_0_within_2_s() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("term");
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "",
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: "",
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[]);
    collector.wait_until(
        "freespace with both cameras",
        Duration::from_secs(60),
        &daemon,
        |fs, _| fs.iter().any(|f| f.camera_mask == 3),
    );
    let t0 = Instant::now();
    daemon.sigterm();
    let (status, exited) = daemon.wait_exited_at(Duration::from_secs(20));
    let wall = exited - t0;
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
    // Everything the daemon sent is read once its last messages are (they are the last).
    collector.wait_until(
        "the STOPPING freespace and masks read",
        Duration::from_secs(20),
        &daemon,
        |fs, masks| {
            fs.iter().any(|f| f.flags & flags::STOPPING != 0)
                && (0..2).all(|cam| {
                    masks
                        .iter()
                        .any(|m| m.camera == cam && m.flags & flags::STOPPING != 0)
                })
        },
    );
    let (fs, masks) = collector.finish();
    let last = fs.last().expect("freespace received");
    assert_ne!(
        last.flags & flags::STOPPING,
        0,
        "the last freespace is not flagged STOPPING: {last:?}"
    );
    assert_eq!(
        fs.iter().filter(|f| f.flags & flags::STOPPING != 0).count(),
        1,
        "exactly one STOPPING freespace"
    );
    for cam in 0..2 {
        let last_mask = masks
            .iter()
            .rfind(|m| m.camera == cam)
            .expect("masks received");
        assert_ne!(
            last_mask.flags & flags::STOPPING,
            0,
            "camera {cam}'s last mask is not flagged STOPPING"
        );
    }
    // The 2 s promise (systemd's TimeoutStopSec is 5 s), both as the daemon measures its
    // shutdown ladder and as seen from here, SIGTERM to exit (170 ms in a debug build here).
    let log = daemon.log();
    let ms: u64 = log
        .lines()
        .find(|l| l.contains("shutdown_ms="))
        .and_then(|l| {
            l.split_whitespace().find_map(|t| {
                strip_ansi(t)
                    .strip_prefix("shutdown_ms=")
                    .map(|v| v.to_string())
            })
        })
        .and_then(|v| v.parse().ok())
        .unwrap_or_else(|| panic!("no shutdown_ms in log:\n{log}"));
    eprintln!(
        "shutdown ladder {ms} ms, SIGTERM to exit {} ms",
        wall.as_millis()
    );
    assert!(ms <= 2000, "shutdown ladder took {ms} ms");
    assert!(
        wall <= Duration::from_secs(2),
        "SIGTERM to exit took {} ms",
        wall.as_millis()
    );
}

/// A camera that never delivers a frame does not hold the daemon back: after
/// `ready-timeout-ms` it is declared down (a warning names it), READY=1 goes out, and its
/// sector stays UNKNOWN with the freespace flagged CAMERA_DOWN while the other camera's is known.
/// Its mask subscribers hear it before that: a mask flagged STALE | CAMERA_DOWN with no data
/// once its own timeout passed, published before READY=1.
#[test]
fn a_camera_that_never_delivers_is_declared_down_at_startup_and_ready_still_goes_out() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("nodeliver");
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "",
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: "{ at-frame = 0, kind = \"stall\", duration-ms = 600000 }",
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    let text = std::fs::read_to_string(&cfg).unwrap();
    assert!(text.contains("ready-timeout-ms = 10000"));
    std::fs::write(
        &cfg,
        text.replace("ready-timeout-ms = 10000", "ready-timeout-ms = 1000"),
    )
    .unwrap();
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(&cfg, &[("NOTIFY_SOCKET", sock_path.to_str().unwrap())]);
    let end = Instant::now() + Duration::from_secs(60);
    let mut buf = [0u8; 4096];
    let mut ready = false;
    while !ready {
        assert!(Instant::now() < end, "no READY=1; log:\n{}", daemon.log());
        if let Ok(n) = sock.recv(&mut buf) {
            ready = String::from_utf8_lossy(&buf[..n])
                .lines()
                .any(|l| l == "READY=1");
        }
    }
    let ready_received_ns = msg::monotonic_ns();
    collector.wait_until(
        "a freespace with front known",
        Duration::from_secs(60),
        &daemon,
        |fs, _| fs.iter().any(|f| f.sector_known[0] > 0),
    );
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    let (fs, masks) = collector.finish();
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
    let log = daemon.log();
    assert!(
        log.lines()
            .any(|l| l.contains("camera declared down at startup") && l.contains("rear")),
        "no warning naming rear:\n{log}"
    );
    assert!(
        !log.lines()
            .any(|l| l.contains("camera declared down at startup") && l.contains("front")),
        "{log}"
    );
    // Never a known bin in rear's sector; every freespace says a camera is down.
    assert!(fs.iter().all(|f| f.sector_known[1] == 0), "{fs:?}");
    // (The daemon's last mask, flagged STOPPING, is left out: it says the daemon stopped.)
    let rear: Vec<&MaskRec> = masks
        .iter()
        .filter(|m| m.camera == 1 && m.flags & flags::STOPPING == 0)
        .collect();
    let down = flags::STALE | flags::CAMERA_DOWN;
    assert!(
        rear.iter()
            .all(|m| m.flags & down == down && m.capture_ns == 0),
        "{rear:?}"
    );
    // Due at the camera's own timeout (400 ms), READY at the ready timeout (1000 ms): well
    // before it, not a tick before it (which waiting for READY to declare it down would give).
    assert!(
        rear.first()
            .is_some_and(|m| m.publish_ns + 200_000_000 < ready_received_ns),
        "no down mask for rear well before READY=1: {rear:?}"
    );
    assert!(
        fs.iter().all(|f| f.flags & flags::CAMERA_DOWN != 0),
        "{fs:?}"
    );
}

/// A stop signal while the daemon is still starting (loading its config, models and ground
/// tables) ends it cleanly, exit 0, without finishing startup first; before, the signal came
/// before the handlers and killed it (exit 143), or waited for startup to end.
#[test]
fn a_stop_signal_during_startup_ends_it_cleanly() {
    let dir = tempfile::tempdir().unwrap();
    let (cfg, _prefix) = front_camera_config(dir.path(), "early");
    let mut daemon = Daemon::spawn(&cfg, &[]);
    // Long enough for the process to start, well before a debug build is through its startup.
    std::thread::sleep(Duration::from_millis(100));
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());
}

/// SIGHUP (a closed terminal or ssh session) and SIGINT stop the daemon as SIGTERM does: its
/// last messages flagged STOPPING, exit 0; SIGHUP at its default ended it at once. Signals
/// close together (a closed terminal sends SIGHUP twice; TERM, INT and HUP at once) are one
/// stop: they used to end it with 130 and no STOPPING message.
#[test]
fn sighup_and_sigint_stop_the_daemon_cleanly_with_its_stopping_message() {
    for (name, sigs) in [
        ("hup", &[libc::SIGHUP][..]),
        ("int", &[libc::SIGINT]),
        ("hup2", &[libc::SIGHUP, libc::SIGHUP]),
        ("all3", &[libc::SIGTERM, libc::SIGINT, libc::SIGHUP]),
    ] {
        let dir = tempfile::tempdir().unwrap();
        let (cfg, prefix) = front_camera_config(dir.path(), name);
        let collector = Collector::start(&prefix, &[("front", 0.0)]);
        let mut daemon = Daemon::spawn(&cfg, &[]);
        collector.wait_until(
            "a freespace with the camera",
            Duration::from_secs(60),
            &daemon,
            |fs, _| fs.iter().any(|f| f.camera_mask == 1),
        );
        for &sig in sigs {
            daemon.signal(sig);
        }
        let status = daemon.wait(Duration::from_secs(20));
        assert_eq!(status.code(), Some(0), "{name}: log:\n{}", daemon.log());
        collector.wait_until(
            "the STOPPING freespace",
            Duration::from_secs(20),
            &daemon,
            |fs, _| fs.iter().any(|f| f.flags & flags::STOPPING != 0),
        );
        drop(collector.finish());
    }
}

#[test]
fn sd_notify_sends_ready_after_first_frames_and_watchdog_only_while_frames_flow() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("notify");
    let sock_path = dir.path().join("notify.sock");
    let sock = UnixDatagram::bind(&sock_path).unwrap();
    sock.set_read_timeout(Some(Duration::from_millis(50)))
        .unwrap();
    // Both cameras stall at the same frame for 3 s: results stop flowing altogether.
    let stall = "{ at-frame = 30, kind = \"stall\", duration-ms = 3000 }";
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: stall,
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: stall,
        },
    ];
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, TIMEOUT_MS);
    let collector = Collector::start(&prefix, &[("front", 0.0), ("rear", 180.0)]);
    let mut daemon = Daemon::spawn(
        &cfg,
        &[
            ("NOTIFY_SOCKET", sock_path.to_str().unwrap()),
            ("WATCHDOG_USEC", "400000"),
        ],
    );

    // Each datagram with its arrival on CLOCK_MONOTONIC, the clock of the messages' stamps.
    let mut events: Vec<(u64, String)> = Vec::new();
    let end = Instant::now() + Duration::from_secs(60);
    let mut buf = [0u8; 4096];
    // Collect until watchdog pings came back after a silence of more than a second.
    let pings_of = |ev: &[(u64, String)]| -> Vec<u64> {
        ev.iter()
            .filter(|(_, m)| m == "WATCHDOG=1")
            .map(|(t, _)| *t)
            .collect()
    };
    let silence_of = |pings: &[u64]| pings.windows(2).position(|p| p[1] - p[0] > 1_500_000_000);
    let resumed = |ev: &[(u64, String)]| {
        let pings = pings_of(ev);
        silence_of(&pings).is_some_and(|g| pings.len() > g + 3)
    };
    while !resumed(&events) {
        assert!(
            Instant::now() < end,
            "watchdog pings never stopped and resumed; got {:?}\nlog:\n{}",
            events.iter().map(|e| &e.1).collect::<Vec<_>>(),
            daemon.log()
        );
        if let Ok(n) = sock.recv(&mut buf) {
            let now = msg::monotonic_ns();
            for line in String::from_utf8_lossy(&buf[..n]).lines() {
                events.push((now, line.to_string()));
            }
        }
    }
    daemon.sigterm();
    let status = daemon.wait(Duration::from_secs(20));
    while let Ok(n) = sock.recv(&mut buf) {
        for line in String::from_utf8_lossy(&buf[..n]).lines() {
            events.push((msg::monotonic_ns(), line.to_string()));
        }
    }
    let (fs, masks) = collector.finish();
    assert_eq!(status.code(), Some(0), "log:\n{}", daemon.log());

    let ready = events
        .iter()
        .position(|(_, m)| m == "READY=1")
        .expect("READY=1 sent");
    assert_eq!(
        events.iter().filter(|(_, m)| m == "READY=1").count(),
        1,
        "READY=1 exactly once"
    );
    let first_ping = events
        .iter()
        .position(|(_, m)| m == "WATCHDOG=1")
        .expect("WATCHDOG=1 sent");
    assert!(
        ready < first_ping,
        "READY=1 comes before the first WATCHDOG=1"
    );
    // READY=1 after the first frames: by then every camera had published a result captured
    // before it (neither camera is declared down in this run).
    let ready_ns = events[ready].0;
    for (i, id) in ["front", "rear"].iter().enumerate() {
        assert!(
            masks
                .iter()
                .any(|m| m.camera == i && m.flags == flags::OK && m.capture_ns < ready_ns),
            "READY=1 came before any result of camera {id}"
        );
    }
    assert!(
        events.iter().any(|(_, m)| m.starts_with("STATUS=")),
        "STATUS= sent"
    );
    let stopping = events
        .iter()
        .position(|(_, m)| m == "STOPPING=1")
        .expect("STOPPING=1 sent on SIGTERM");
    assert!(
        events[stopping..]
            .iter()
            .all(|(_, m)| m != "WATCHDOG=1" && m != "READY=1"),
        "READY=1 or WATCHDOG=1 after STOPPING=1: {:?}",
        &events[stopping..]
    );
    // The silence is the stall: while it lasts, no fresh result is published. Every freespace
    // from the last ping + one ping period (a result may follow a ping unpinged) + the
    // camera timeout + slack, up to the next ping - one period (the first fresh result after
    // the stall may precede its ping by that much), shows both cameras missing.
    let pings = pings_of(&events);
    let g = silence_of(&pings).unwrap();
    assert!(
        g >= 2,
        "pings arrived repeatedly while frames flowed (got {} before the silence)",
        g + 1
    );
    const PERIOD_NS: u64 = 200_000_000; // half of WATCHDOG_USEC
    let from = pings[g] + PERIOD_NS + TIMEOUT_MS * 1_000_000 + 100_000_000;
    let to = pings[g + 1] - PERIOD_NS - 50_000_000;
    let during: Vec<&FsRec> = fs
        .iter()
        .filter(|f| (from..to).contains(&f.publish_ns))
        .collect();
    assert!(
        during.len() >= 10,
        "only {} freespace messages during the silence",
        during.len()
    );
    for f in during {
        assert_eq!(
            f.camera_mask, 0,
            "freespace #{} during the stall: {f:?}",
            f.sequence
        );
        assert_ne!(
            f.flags & flags::STALE,
            0,
            "freespace #{} during the stall: {f:?}",
            f.sequence
        );
    }
}

// ---- zero allocation per frame -------------------------------------------------------------

/// Counts heap allocations while `COUNTING` is on (all threads), and attributes each one by
/// its backtrace: inside iceoryx2's sample loan (`SampleMutUninit`; stock iceoryx2 0.10
/// allocates one shared-state `Arc` there per sample, which the daemon's `PooledIpc` service
/// recycles) or anywhere else. Both must stay at zero.
struct CountingAlloc;
static COUNTING: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(false);
static OURS: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static ICEORYX: std::sync::atomic::AtomicU64 = std::sync::atomic::AtomicU64::new(0);
static FIRST_OURS: Mutex<Vec<String>> = Mutex::new(Vec::new());
thread_local!(static IN_HOOK: std::cell::Cell<bool> = const { std::cell::Cell::new(false) });

fn attribute() {
    if !COUNTING.load(Ordering::Relaxed) || IN_HOOK.with(|c| c.replace(true)) {
        return;
    }
    let bt = format!("{}", std::backtrace::Backtrace::force_capture());
    if bt.contains("SampleMutUninit") {
        ICEORYX.fetch_add(1, Ordering::Relaxed);
    } else {
        OURS.fetch_add(1, Ordering::Relaxed);
        if let Ok(mut v) = FIRST_OURS.lock() {
            if v.len() < 3 {
                v.push(bt);
            }
        }
    }
    IN_HOOK.with(|c| c.set(false));
}

#[allow(unsafe_code)]
// SAFETY: forwards every call unchanged to the system allocator; only counts (re-entrant
// allocations made by the counting itself are excluded by `IN_HOOK`).
unsafe impl std::alloc::GlobalAlloc for CountingAlloc {
    unsafe fn alloc(&self, layout: std::alloc::Layout) -> *mut u8 {
        attribute();
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.alloc(layout) }
    }
    unsafe fn dealloc(&self, ptr: *mut u8, layout: std::alloc::Layout) {
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.dealloc(ptr, layout) }
    }
    unsafe fn realloc(&self, ptr: *mut u8, layout: std::alloc::Layout, new_size: usize) -> *mut u8 {
        attribute();
        // SAFETY: same contract as the caller's.
        unsafe { std::alloc::System.realloc(ptr, layout, new_size) }
    }
}

#[global_allocator]
static GLOBAL: CountingAlloc = CountingAlloc;

/// The measurement itself; runs only in a child process started by the test below, so no
/// other test's allocations are counted (ignored otherwise, so it never passes empty).
#[test]
#[ignore = "the allocation measurement: run in its own process by the_whole_frame_path_allocates_nothing_per_frame_in_steady_state"]
fn allocation_measurement_runs_in_its_own_child_process() {
    assert!(
        std::env::var_os("GRASSD_ALLOC_CHILD").is_some(),
        "run by the_whole_frame_path_allocates_nothing_per_frame_in_steady_state, which sets GRASSD_ALLOC_CHILD"
    );
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique("alloc");
    let cams = [
        Cam {
            id: "front",
            yaw: 0.0,
            faults: "",
        },
        Cam {
            id: "rear",
            yaw: 180.0,
            faults: "",
        },
    ];
    // Generous timeout so no camera flips between fresh and stale (those transitions log).
    let cfg = write_config(dir.path(), &prefix, &cams, 10.0, 3000);
    // The shipped learned model, each frame split over two bands: the whole production path.
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/models/default.json");
    let text = std::fs::read_to_string(&cfg).unwrap().replacen(
        "workers = 2\n",
        &format!(
            "workers = 2\nbands-per-frame = 2\nmodel = {:?}\n",
            model.display().to_string()
        ),
        1,
    );
    std::fs::write(&cfg, text).unwrap();
    let cfg = grassd::config::Config::load(&cfg).unwrap();
    assert_eq!(cfg.bands_per_frame, 2);
    assert!(cfg.model.classifier.is_some(), "the learned default model");
    let shutdown = grassd::daemon::signals::Shutdown::manual();
    let ready = std::sync::Arc::new(std::sync::atomic::AtomicBool::new(false));
    let opts = grassd::daemon::RunOptions {
        shutdown: Some(shutdown.clone()),
        ready: Some(ready.clone()),
        ..Default::default()
    };
    let run = std::thread::spawn(move || grassd::daemon::run_with_report(cfg, opts).unwrap());
    // Warm-up, every pool and service used once: counted from READY (each camera's first
    // result), not from the start. On a loaded machine, building the segmenters and decoding
    // the replay images took longer than a fixed 4 s, and the window caught them.
    let started = std::time::Instant::now();
    while !ready.load(Ordering::Relaxed) {
        assert!(
            started.elapsed() < Duration::from_secs(120),
            "not ready in 120 s"
        );
        std::thread::sleep(Duration::from_millis(20));
    }
    std::thread::sleep(Duration::from_secs(3));
    // The counter counts: one known allocation while it is on (a broken hook would read as 0
    // below), then a fresh start.
    COUNTING.store(true, Ordering::SeqCst);
    drop(std::hint::black_box(Box::new([0u64; 4])));
    COUNTING.store(false, Ordering::SeqCst);
    let selfcheck = OURS.swap(0, Ordering::SeqCst);
    FIRST_OURS.lock().unwrap().clear();
    let loans_before = grassd::publish::pooled::loans();
    COUNTING.store(true, Ordering::SeqCst);
    std::thread::sleep(Duration::from_secs(4));
    COUNTING.store(false, Ordering::SeqCst);
    let loans = grassd::publish::pooled::loans() - loans_before;
    let (ours, iox) = (OURS.load(Ordering::SeqCst), ICEORYX.load(Ordering::SeqCst));
    shutdown.request();
    let report = run.join().unwrap();
    let published: u64 = report.stats.iter().map(|s| s.published).sum();
    for bt in FIRST_OURS.lock().unwrap().iter() {
        println!("ALLOC_BACKTRACE\n{bt}");
    }
    println!(
        "ALLOC_RESULT ours={ours} iceoryx2={iox} loans={loans} published={published} selfcheck={selfcheck} freespace={}",
        report.freespace_published
    );
}

#[test]
fn the_whole_frame_path_allocates_nothing_per_frame_in_steady_state() {
    let out = Command::new(std::env::current_exe().unwrap())
        .args([
            "--exact",
            "allocation_measurement_runs_in_its_own_child_process",
            "--ignored",
            "--nocapture",
            "--test-threads",
            "1",
        ])
        .env("GRASSD_ALLOC_CHILD", "1")
        .env("RUST_LOG", "grassd=warn,iceoryx2=error")
        .output()
        .unwrap();
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "child failed:\n{stdout}\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = stdout
        .lines()
        .find(|l| l.contains("ALLOC_RESULT"))
        .unwrap_or_else(|| panic!("no result in:\n{stdout}"));
    let field = |k: &str| -> u64 {
        line.split_whitespace()
            .find_map(|t| t.strip_prefix(&format!("{k}=")))
            .and_then(|v| v.parse().ok())
            .unwrap()
    };
    let (ours, iox, loans, published) = (
        field("ours"),
        field("iceoryx2"),
        field("loans"),
        field("published"),
    );
    eprintln!("steady-state window: {ours} allocations on grassd's path, {iox} inside iceoryx2's sample loan, {loans} samples loaned; {published} frames published in the run");
    assert!(
        field("selfcheck") >= 1,
        "the counting allocator missed a known allocation: {line}"
    );
    assert!(published > 20, "frames flowed ({published})");
    // 2 cameras at 10 fps for 4 s, each frame a mask and (at the fusion rate) freespace.
    assert!(loans > 40, "the window saw publishing ({loans} loans)");
    assert_eq!(
        (ours, iox),
        (0, 0),
        "heap allocations on capture -> vision -> geometry -> publish (grassd, iceoryx2):\n{stdout}"
    );
}

//! Transport tests of issue 4, each against real processes where the issue asks for them:
//! `examples/fake_publisher.rs` (the real `grassd::publish::Publisher` with deterministic
//! content and a `--dump` of what it sent), `grassd listen` and the Python subscriber.
//! Every test uses its own service prefix so they run in parallel. Anything that could hang
//! runs under a watchdog (a generous deadline that only catches deadlocks, never a speed
//! assertion).
#![cfg(feature = "daemon")]

use std::collections::{BTreeMap, HashMap};
use std::io::{BufRead, BufReader};
use std::path::{Path, PathBuf};
use std::process::{Child, Command, Stdio};
use std::sync::atomic::{AtomicU32, Ordering};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use serde_json::Value;

#[path = "common/skip.rs"]
mod skip;

/// Deadline for things that should take a few seconds (catches hangs, not slowness).
const WATCHDOG: Duration = Duration::from_secs(120);

fn grassd() -> &'static str {
    env!("CARGO_BIN_EXE_grassd")
}

fn example(name: &str) -> PathBuf {
    let p = Path::new(grassd())
        .parent()
        .expect("binary has a directory")
        .join("examples")
        .join(name);
    assert!(
        p.exists(),
        "{} is missing: build the examples first (cargo build --all-targets)",
        p.display()
    );
    p
}

fn unique_prefix(tag: &str) -> String {
    static N: AtomicU32 = AtomicU32::new(0);
    format!(
        "gt-{tag}-{}-{}",
        std::process::id(),
        N.fetch_add(1, Ordering::Relaxed)
    )
}

/// A child whose stdout lines arrive on a channel; killed on drop.
struct Proc {
    child: Child,
    lines: mpsc::Receiver<String>,
    seen: Vec<String>,
    what: String,
}

impl Proc {
    fn spawn(what: &str, cmd: &mut Command) -> Proc {
        let mut child = cmd
            .stdout(Stdio::piped())
            .stderr(Stdio::inherit())
            .spawn()
            .unwrap_or_else(|e| panic!("cannot start {what}: {e}"));
        let out = child.stdout.take().expect("piped stdout");
        let (tx, lines) = mpsc::channel();
        std::thread::spawn(move || {
            for line in BufReader::new(out).lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
        });
        Proc {
            child,
            lines,
            seen: Vec::new(),
            what: what.to_owned(),
        }
    }

    /// Waits until a stdout line starting with each of `prefixes` has appeared, in any order:
    /// lines about different services come from independent events and may interleave.
    fn expect_all(&mut self, desc: &str, prefixes: &[String]) {
        let mut pending: Vec<&String> = prefixes.iter().collect();
        while !pending.is_empty() {
            let line = self.expect(desc, |l| pending.iter().any(|p| l.starts_with(p.as_str())));
            pending.retain(|p| !line.starts_with(p.as_str()));
        }
    }

    /// Waits for a stdout line matching `pred`; returns it.
    fn expect(&mut self, desc: &str, pred: impl Fn(&str) -> bool) -> String {
        let deadline = Instant::now() + WATCHDOG;
        loop {
            let left = deadline.saturating_duration_since(Instant::now());
            match self.lines.recv_timeout(left) {
                Ok(line) => {
                    self.seen.push(line.clone());
                    if pred(&line) {
                        return line;
                    }
                }
                Err(_) => panic!(
                    "{}: no line {desc} (watchdog or exit); output so far:\n{}",
                    self.what,
                    self.seen.join("\n")
                ),
            }
        }
    }

    /// Waits for exit (watchdog), collects the rest of stdout, returns (success, all lines).
    fn finish(mut self) -> (bool, Vec<String>) {
        let deadline = Instant::now() + WATCHDOG;
        let status = loop {
            if let Some(s) = self.child.try_wait().expect("try_wait") {
                break s;
            }
            if Instant::now() > deadline {
                let _ = self.child.kill();
                panic!("{}: still running after the watchdog", self.what);
            }
            std::thread::sleep(Duration::from_millis(20));
        };
        while let Ok(l) = self.lines.recv_timeout(Duration::from_secs(5)) {
            self.seen.push(l);
        }
        (status.success(), std::mem::take(&mut self.seen))
    }

    fn signal(&self, sig: i32) {
        // SAFETY: kill(2) on our own child's pid; no memory is involved.
        #[allow(unsafe_code)]
        let rc = unsafe { libc::kill(self.child.id() as i32, sig) };
        assert_eq!(rc, 0, "kill({}, {sig})", self.child.id());
    }
}

impl Drop for Proc {
    fn drop(&mut self) {
        if let Ok(None) = self.child.try_wait() {
            let _ = self.child.kill();
            let _ = self.child.wait();
        }
    }
}

fn fake_publisher(prefix: &str, cameras: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(example("fake_publisher"));
    cmd.args(["--prefix", prefix, "--cameras", cameras])
        .args(extra);
    let mut p = Proc::spawn("fake_publisher", &mut cmd);
    p.expect("\"ready\"", |l| l == "ready");
    p
}

fn listen(prefix: &str, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(grassd());
    cmd.args(["listen", "--prefix", prefix]).args(extra);
    Proc::spawn("grassd listen", &mut cmd)
}

fn read_jsonl(path: &Path) -> Vec<Value> {
    let text = std::fs::read_to_string(path)
        .unwrap_or_else(|e| panic!("cannot read {}: {e}", path.display()));
    text.lines()
        .map(|l| serde_json::from_str(l).unwrap_or_else(|e| panic!("bad JSON line {l:?}: {e}")))
        .collect()
}

fn key(r: &Value) -> (String, u64) {
    (
        r["service"].as_str().expect("service").to_owned(),
        r["sequence"].as_u64().expect("sequence"),
    )
}

fn by_key(records: &[Value]) -> HashMap<(String, u64), &Value> {
    records.iter().map(|r| (key(r), r)).collect()
}

/// `summary: <service> received N gaps G restarts R deaths D silences S` -> field map.
fn summaries(lines: &[String]) -> BTreeMap<String, BTreeMap<String, u64>> {
    let mut out = BTreeMap::new();
    for l in lines {
        let Some(rest) = l.strip_prefix("summary: ") else {
            continue;
        };
        let mut it = rest.split_whitespace();
        let service = it.next().expect("service").to_owned();
        let words: Vec<&str> = it.collect();
        let fields = words
            .chunks(2)
            .map(|c| (c[0].to_owned(), c[1].parse().expect("number")))
            .collect();
        out.insert(service, fields);
    }
    out
}

/// Asserts that every field the publisher wrote arrived unchanged.
fn assert_same_as_published(received: &Value, published: &Value) {
    let got = received.as_object().expect("object");
    for (k, v) in published.as_object().expect("object") {
        assert_eq!(
            got.get(k),
            Some(v),
            "field {k} of {:?} differs from what was published",
            key(received)
        );
    }
}

/// Header invariants every received record must satisfy.
fn assert_header_sane(r: &Value, cameras: &[&str]) {
    assert_eq!(r["version"], grassd::msg::FORMAT_VERSION, "{r}");
    let cap = r["capture_monotonic_ns"].as_u64().unwrap();
    let publ = r["publish_monotonic_ns"].as_u64().unwrap();
    let recv = r["receive_monotonic_ns"].as_u64().unwrap();
    assert!(cap <= publ && publ <= recv, "times out of order: {r}");
    // CLOCK_REALTIME after 2020-01-01.
    assert!(r["publish_realtime_ns"].as_u64().unwrap() > 1_577_836_800_000_000_000);
    let service = r["service"].as_str().unwrap();
    match r["type"].as_str().unwrap() {
        "mask" => {
            let idx = r["camera_index"].as_u64().unwrap() as usize;
            let cam = r["camera_id"].as_str().unwrap();
            assert_eq!(cameras.get(idx), Some(&cam), "{r}");
            assert!(service.ends_with(&format!("/{cam}/mask")), "{r}");
            // The source camera's bit; a stale or stopping blank mask has none.
            let cm = r["camera_mask"].as_u64().unwrap();
            let stale = r["flags"].as_u64().unwrap() & u64::from(grassd::msg::flags::STALE) != 0;
            assert!(cm == 1 << idx || (cm == 0 && stale), "{r}");
        }
        "freespace" => {
            assert_eq!(r["camera_index"], u32::MAX);
            assert_eq!(r["camera_count"], cameras.len());
            let all = (1u64 << cameras.len()) - 1;
            assert_eq!(r["camera_mask"].as_u64().unwrap() & !all, 0, "{r}");
            assert!(service.ends_with("/freespace"));
        }
        t => panic!("unknown record type {t}"),
    }
}

/// Sequences per service in arrival order.
fn sequences(records: &[Value]) -> BTreeMap<String, Vec<u64>> {
    let mut m: BTreeMap<String, Vec<u64>> = BTreeMap::new();
    for r in records {
        let (s, q) = key(r);
        m.entry(s).or_default().push(q);
    }
    m
}

#[test]
fn a_listener_process_receives_masks_and_freespace_from_a_publisher_process_in_order_and_intact() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("e2e");
    let pub_dump = dir.path().join("published.jsonl");
    let sub_dump = dir.path().join("received.jsonl");
    let publisher = fake_publisher(
        &prefix,
        "front,rear",
        &[
            "--rate-hz",
            "100",
            "--count",
            "500",
            // Not before the listener is connected: 150 of 500 samples must reach it.
            "--wait-subscribers",
            "1",
            "--dump",
            pub_dump.to_str().unwrap(),
        ],
    );
    let listener = listen(
        &prefix,
        &[
            "--cameras",
            "front,rear",
            "--count",
            "150",
            "--duration",
            "100",
            "--dump",
            sub_dump.to_str().unwrap(),
        ],
    );
    let (ok, lines) = listener.finish();
    assert!(ok, "listen failed:\n{}", lines.join("\n"));
    let (ok, _) = publisher.finish();
    assert!(ok, "fake_publisher failed");

    let published = read_jsonl(&pub_dump);
    let received = read_jsonl(&sub_dump);
    let published_by_key = by_key(&published);

    // The publisher numbers each service 0, 1, 2, … without holes.
    for (service, seqs) in sequences(&published) {
        let want: Vec<u64> = (0..seqs.len() as u64).collect();
        assert_eq!(seqs, want, "{service}: publisher sequence not continuous");
    }

    let cameras = ["front", "rear"];
    let seqs = sequences(&received);
    assert_eq!(seqs.len(), 3, "services received: {:?}", seqs.keys());
    let sums = summaries(&lines);
    for (service, s) in &seqs {
        assert!(s.len() >= 150, "{service}: only {} samples", s.len());
        // Strictly increasing; the holes (samples overwritten while the listener was not
        // scheduled, latest wins) are exactly what listen reports as gaps.
        let mut holes = 0;
        for w in s.windows(2) {
            assert!(
                w[1] > w[0],
                "{service}: sequence went from {} to {}",
                w[0],
                w[1]
            );
            holes += w[1] - w[0] - 1;
        }
        let sum = &sums[service];
        assert_eq!(sum["gaps"], holes, "{service}: listen's gap count");
        assert_eq!(sum["received"], s.len() as u64);
        assert_eq!(sum["restarts"], 0);
    }
    for r in &received {
        assert_header_sane(r, &cameras);
        let p = published_by_key
            .get(&key(r))
            .unwrap_or_else(|| panic!("{:?} was received but never published", key(r)));
        assert_same_as_published(r, p);
    }
}

#[test]
fn a_subscriber_that_never_reads_does_not_block_the_publisher_and_then_gets_the_latest_sample() {
    use grassd::msg::Freespace;
    use grassd::publish::{PublishConfig, Publisher, SUBSCRIBER_BUFFER};
    use iceoryx2::prelude::*;

    const SAMPLES: u64 = 5_000;
    let prefix = unique_prefix("stuck");
    let cfg = PublishConfig {
        service_prefix: prefix.clone(),
        ..PublishConfig::default()
    };
    let cams = vec!["front".to_string()];
    let service = grassd::msg::service::freespace_in(&prefix);

    // The publisher runs in its own thread under a watchdog: if it ever blocked on the
    // stuck subscribers, the join below would time out.
    let (ready_tx, ready_rx) = mpsc::channel::<()>();
    let (go_tx, go_rx) = mpsc::channel::<()>();
    let (done_tx, done_rx) = mpsc::channel::<Result<u64, String>>();
    let (stop_tx, stop_rx) = mpsc::channel::<()>();
    let publisher = std::thread::spawn(move || {
        let mut p = Publisher::new("stuck-pub", &cams, &cfg).map_err(|e| e.to_string())?;
        ready_tx.send(()).unwrap();
        go_rx.recv().unwrap();
        let mut last = 0;
        for i in 0..SAMPLES {
            last = p
                .publish_freespace(|f| f.bin_count = i as u32)
                .map_err(|e| e.to_string())?;
            p.publish_mask(0, |m| m.cols = i as u32)
                .map_err(|e| e.to_string())?;
        }
        done_tx.send(Ok(last)).unwrap();
        // Idle like a daemon whose cameras are down: no new samples, but connections are
        // kept up to date so late subscribers get their history.
        while stop_rx.try_recv().is_err() {
            p.update_connections().map_err(|e| e.to_string())?;
            std::thread::sleep(Duration::from_millis(5));
        }
        Ok::<_, String>(())
    });
    ready_rx
        .recv_timeout(WATCHDOG)
        .expect("publisher did not start");

    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc::Service>()
        .unwrap();
    let factory = node
        .service_builder(&ServiceName::new(&service).unwrap())
        .publish_subscribe::<Freespace>()
        .open()
        .unwrap();
    // One subscriber never calls receive; another takes the two samples it may borrow and
    // sits on them for the whole run.
    let never_reads = factory.subscriber_builder().create().unwrap();
    let hoarder = factory.subscriber_builder().create().unwrap();
    go_tx.send(()).unwrap();
    let mut held = Vec::new();
    let end = Instant::now() + WATCHDOG;
    while held.len() < 2 {
        assert!(
            Instant::now() < end,
            "watchdog: the hoarder got {} samples",
            held.len()
        );
        match hoarder.receive().unwrap() {
            Some(s) => held.push(s),
            None => std::thread::sleep(Duration::from_micros(200)),
        }
    }

    let last = done_rx
        .recv_timeout(WATCHDOG)
        .expect("publisher blocked (watchdog)")
        .unwrap();
    assert_eq!(last, SAMPLES - 1);

    // The stuck subscriber's queue holds the newest samples only, ending with the latest.
    let mut got = Vec::new();
    while let Some(s) = never_reads.receive().unwrap() {
        got.push(s.payload().header.sequence);
    }
    assert_eq!(got.len(), SUBSCRIBER_BUFFER);
    assert_eq!(got.last(), Some(&last));
    assert!(got.windows(2).all(|w| w[1] == w[0] + 1), "{got:?}");

    // A subscriber connecting now gets the latest sample (history 1) without any new
    // publication.
    let late = factory.subscriber_builder().create().unwrap();
    let deadline = Instant::now() + WATCHDOG;
    let first = loop {
        if let Some(s) = late.receive().unwrap() {
            break s;
        }
        assert!(
            Instant::now() < deadline,
            "history never arrived (watchdog)"
        );
        std::thread::sleep(Duration::from_millis(1));
    };
    assert_eq!(first.payload().header.sequence, last);
    assert_eq!(first.payload().bin_count, (SAMPLES - 1) as u32);
    assert!(
        late.receive().unwrap().is_none(),
        "only the latest sample is history"
    );
    drop((first, held));
    stop_tx.send(()).unwrap();
    publisher.join().unwrap().unwrap();
}

/// The Python interpreter with `iceoryx2` installed: `$GRASSD_PYTHON`, else `python3`.
fn python() -> String {
    std::env::var("GRASSD_PYTHON").unwrap_or_else(|_| "python3".into())
}

fn python_subscriber() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("examples/python_subscriber.py")
}

/// `None` (with the reason printed) when `python3` cannot import `iceoryx2`.
fn python_with_iceoryx2() -> Option<()> {
    match Command::new(python())
        .args(["-c", "import iceoryx2"])
        .output()
    {
        Ok(o) if o.status.success() => Some(()),
        Ok(o) => {
            skip::skip_unless_ci(&format!(
                "{} cannot import iceoryx2 (pip install iceoryx2==0.10.0, or set \
                 GRASSD_PYTHON): {}",
                python(),
                String::from_utf8_lossy(&o.stderr).trim()
            ));
            None
        }
        Err(e) => {
            skip::skip_unless_ci(&format!("python3 not found: {e}"));
            None
        }
    }
}

#[test]
fn the_python_subscriber_decodes_the_same_values_as_the_rust_listener_for_each_sequence() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("py");
    let pub_dump = dir.path().join("published.jsonl");
    let rust_dump = dir.path().join("rust.jsonl");
    let py_dump = dir.path().join("python.jsonl");
    let publisher = fake_publisher(
        &prefix,
        "front,rear",
        &[
            "--rate-hz",
            "100",
            "--count",
            "600",
            "--wait-subscribers",
            "2",
            "--dump",
            pub_dump.to_str().unwrap(),
        ],
    );
    // Twice Python's count, so Rust's window covers Python's whole run even when Python
    // starts late or misses samples (a buffer of 2, latest wins).
    let rust = listen(
        &prefix,
        &[
            "--cameras",
            "front,rear",
            "--count",
            "400",
            "--duration",
            "100",
            "--dump",
            rust_dump.to_str().unwrap(),
        ],
    );
    let mut cmd = Command::new(python());
    cmd.arg(python_subscriber()).args([
        "--prefix",
        &prefix,
        "--cameras",
        "front,rear",
        "--count",
        "200",
        "--timeout",
        "100",
        "--dump",
        py_dump.to_str().unwrap(),
    ]);
    let python = Proc::spawn("python_subscriber.py", &mut cmd);
    let (ok, lines) = python.finish();
    assert!(ok, "python subscriber failed:\n{}", lines.join("\n"));
    let (ok, lines) = rust.finish();
    assert!(ok, "listen failed:\n{}", lines.join("\n"));
    let (ok, _) = publisher.finish();
    assert!(ok);

    let published = read_jsonl(&pub_dump);
    let published = by_key(&published);
    let rust = read_jsonl(&rust_dump);
    let rust = by_key(&rust);
    let py = read_jsonl(&py_dump);
    let mut common = 0;
    for r in &py {
        assert_header_sane(r, &["front", "rear"]);
        assert_same_as_published(r, published[&key(r)]);
        if let Some(rr) = rust.get(&key(r)) {
            let mut a = r.as_object().unwrap().clone();
            let mut b = rr.as_object().unwrap().clone();
            a.remove("receive_monotonic_ns");
            b.remove("receive_monotonic_ns");
            assert_eq!(a, b, "Python and Rust decoded {:?} differently", key(r));
            common += 1;
        }
    }
    assert!(
        common >= 300,
        "only {common} samples seen by both subscribers"
    );
}

#[test]
fn the_python_subscriber_refuses_to_run_when_its_ctypes_mirror_drifts_from_the_rust_layout() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    // Break the mirror the way a careless edit would (two fields swapped in the ctypes
    // class; the expected layout, Rust's, stays), then run main().
    let script = format!(
        "import sys, ctypes; sys.argv=['x','--prefix','{}','--timeout','1']; \
         sys.path.insert(0, {:?}); import python_subscriber as p; \
         f = list(p.Mask._fields_); i = [n for n, _ in f].index('stride'); \
         f[i - 1], f[i] = f[i], f[i - 1]; \
         drifted = type('Mask', (ctypes.Structure,), {{'_fields_': f}}); \
         p.EXPECTED_LAYOUT[drifted] = p.EXPECTED_LAYOUT.pop(p.Mask); sys.exit(p.main())",
        unique_prefix("pylayout"),
        python_subscriber().parent().unwrap().to_str().unwrap()
    );
    let out = Command::new(python())
        .args(["-c", &script])
        .output()
        .unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(3), "stderr: {err}");
    assert!(
        err.contains("Mask.block: offset 100, Rust has 96"),
        "stderr: {err}"
    );
}

/// The Python subscriber says when the publisher's process dies (SIGKILL: no goodbye), from
/// iceoryx2's node liveness, not only that the samples stopped.
#[test]
fn the_python_subscriber_says_when_the_publisher_dies() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    let prefix = unique_prefix("pydead");
    let mut cmd = Command::new(python());
    cmd.arg(python_subscriber())
        .args(["--prefix", &prefix, "--timeout", "60"]);
    let mut py = Proc::spawn("python_subscriber.py", &mut cmd);
    let mut publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50"]);
    let fs = format!("{prefix}/freespace");
    py.expect("connected", |l| l == format!("connected: {fs}"));
    py.expect("a report with samples", |l| {
        l.starts_with(&format!("{fs}  "))
    });
    publisher.child.kill().unwrap(); // SIGKILL
    publisher.child.wait().unwrap();
    // `gone:` when another process (any iceoryx2 node being created) cleaned it up first.
    let line = py.expect("the death", |l| {
        l.starts_with(&format!("dead: {fs} ")) || l.starts_with(&format!("gone: {fs} "))
    });
    assert!(line.contains("died"), "{line}");
    py.signal(libc::SIGINT);
    let (ok, lines) = py.finish();
    assert!(ok, "{}", lines.join("\n"));
}

/// The Python subscriber's rules for a kept freespace, checked on samples made by hand: one
/// captured in the future or flagged STOPPING gives no free range; a fresh one does.
#[test]
fn the_python_subscriber_takes_no_free_range_from_a_future_or_stopping_freespace() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    let script = format!(
        "import sys; sys.path.insert(0, {:?}); import python_subscriber as p\n\
         f = p.Freespace(); f.bin_count = 2; now = 10_000_000_000\n\
         for i in range(2):\n    f.kinds[i] = p.KIND_VIEW_LIMIT; f.ranges[i] = 1.5; f.near_limits[i] = 0.4\n\
         f.header.capture_monotonic_ns = now - 50_000_000\n\
         print('fresh', p.free_summary(p.FreeView(f), now, 200))\n\
         f.header.capture_monotonic_ns = now + 5_000_000_000\n\
         print('future', p.free_summary(p.FreeView(f), now, 200))\n\
         f.header.capture_monotonic_ns = now - 50_000_000; f.header.flags = p.FLAG_STOPPING\n\
         print('stopping', p.free_summary(p.FreeView(f), now, 200))\n",
        python_subscriber().parent().unwrap().to_str().unwrap()
    );
    let out = Command::new(python())
        .args(["-c", &script])
        .output()
        .unwrap();
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let line = |tag: &str| {
        text.lines()
            .find_map(|l| l.strip_prefix(&format!("{tag} ")))
            .unwrap_or_else(|| panic!("no {tag} line in {text}"))
            .to_owned()
    };
    assert!(
        line("fresh").starts_with("1.50 m (unseen nearer than 0.40 m)"),
        "{text}"
    );
    assert_eq!(line("future"), "none: captured in the future");
    assert_eq!(line("stopping"), "none: grassd is stopping");
}

#[test]
fn listen_reports_a_sigkilled_publisher_dead_and_picks_up_its_restart_without_restarting() {
    let prefix = unique_prefix("kill");
    let fs = grassd::msg::service::freespace_in(&prefix);
    let mask = grassd::msg::service::mask_in(&prefix, "front");
    let mut first = fake_publisher(&prefix, "front", &["--rate-hz", "100"]);
    let mut listener = listen(
        &prefix,
        &[
            "--cameras",
            "front",
            "--timeout-ms",
            "300",
            "--interval",
            "0.5",
        ],
    );
    listener.expect_all(
        "first publisher seen on both services",
        &[format!("publisher: {fs} "), format!("publisher: {mask} ")],
    );

    first.child.kill().unwrap(); // SIGKILL: no cleanup, its iceoryx2 node is left dead.
    first.child.wait().unwrap();
    // Each service may first go `silent:`; both must then be reported `dead:`.
    listener.expect_all(
        "both publishers dead after SIGKILL",
        &[format!("dead: {fs} "), format!("dead: {mask} ")],
    );

    let second = fake_publisher(
        &prefix,
        "front",
        &[
            "--rate-hz",
            "100",
            "--count",
            "200",
            "--first-frame",
            "1000",
        ],
    );
    listener.expect("back", |l| l.starts_with(&format!("back: {fs} ")));
    listener.expect("restart noticed", |l| {
        l.starts_with(&format!("restart: {fs} "))
    });
    let (ok, _) = second.finish();
    assert!(ok);
    listener.signal(libc::SIGTERM);
    let (ok, lines) = listener.finish();
    assert!(
        ok,
        "listen did not exit cleanly on SIGTERM:\n{}",
        lines.join("\n")
    );
    let sums = summaries(&lines);
    for service in [&fs, &mask] {
        let s = &sums[service.as_str()];
        assert!(s["deaths"] >= 1, "{service}: {s:?}");
        assert!(s["restarts"] >= 1, "{service}: {s:?}");
        assert!(s["received"] >= 2, "{service}: {s:?}");
    }
}

/// The Python subscriber's summary follows the controller's rules: a fresh freespace gives a
/// free range with its near limit (or "?" when a bin is unknown), one captured 500 ms before
/// it arrives gives none.
#[test]
fn the_python_subscriber_takes_no_free_range_from_a_late_freespace() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    for (age_ms, late) in [("0", false), ("500", true)] {
        let prefix = unique_prefix("pylate");
        let mut cmd = Command::new(python());
        cmd.arg(python_subscriber()).args([
            "--prefix",
            &prefix,
            "--count",
            "100",
            "--timeout",
            "60",
            "--deadline-ms",
            "200",
        ]);
        // Started first: it waits until the publisher creates the service.
        let python = Proc::spawn("python_subscriber.py", &mut cmd);
        let publisher = fake_publisher(
            &prefix,
            "front",
            &[
                "--rate-hz",
                "50",
                "--count",
                "250",
                "--freespace-age-ms",
                age_ms,
            ],
        );
        let (ok, lines) = python.finish();
        assert!(ok, "python subscriber failed:\n{}", lines.join("\n"));
        let (ok, _) = publisher.finish();
        assert!(ok, "fake_publisher failed");
        let summaries: Vec<&String> = lines
            .iter()
            .filter(|l| l.starts_with(&format!("{prefix}/freespace ")) && l.contains(" free "))
            .collect();
        assert!(
            !summaries.is_empty(),
            "no freespace summary:\n{}",
            lines.join("\n")
        );
        for l in summaries {
            if late {
                assert!(
                    l.contains("free none: captured") && l.contains("past the 200 ms deadline"),
                    "{l}"
                );
            } else {
                assert!(
                    l.contains("unseen nearer than") || l.contains("bins unknown"),
                    "{l}"
                );
            }
        }
    }
}

/// The Python subscriber judges its latest freespace again at every report: once the
/// publisher is gone, the free range it reported while samples flowed turns to none.
#[test]
fn the_python_subscriber_takes_no_free_range_once_its_latest_freespace_ages_past_the_deadline() {
    if python_with_iceoryx2().is_none() {
        return;
    }
    let prefix = unique_prefix("pyage");
    let mut cmd = Command::new(python());
    cmd.arg(python_subscriber()).args([
        "--prefix",
        &prefix,
        "--timeout",
        "9",
        "--deadline-ms",
        "200",
    ]);
    let python = Proc::spawn("python_subscriber.py", &mut cmd);
    let publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50", "--count", "150"]);
    let (ok, _) = publisher.finish();
    assert!(ok, "fake_publisher failed");
    // A second publisher numbers from 0 again: a restart, said as one.
    let publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50", "--count", "25"]);
    let (ok, _) = publisher.finish();
    assert!(ok, "the second fake_publisher failed");
    let (ok, lines) = python.finish();
    assert!(
        lines
            .iter()
            .any(|l| l.starts_with(&format!("restart: {prefix}/freespace sequence "))),
        "no restart reported:\n{}",
        lines.join("\n")
    );
    assert!(ok, "python subscriber failed:\n{}", lines.join("\n"));
    let reports: Vec<&String> = lines
        .iter()
        .filter(|l| l.starts_with(&format!("{prefix}/freespace ")) && l.contains(" free "))
        .collect();
    assert!(
        reports
            .iter()
            .any(|l| l.contains("unseen nearer than") || l.contains("bins unknown")),
        "no free range while samples flowed:\n{}",
        lines.join("\n")
    );
    let last = reports.last().expect("a freespace report");
    assert!(
        last.contains("free none: captured") && last.contains("past the 200 ms deadline"),
        "the last report, seconds after the publisher ended: {last}"
    );
}

/// A report line can come seconds after the interval's last sample: `listen` then shows no
/// free range from it, only how old it is.
#[test]
fn listen_shows_no_free_range_from_a_sample_older_than_its_timeout() {
    let prefix = unique_prefix("lstale");
    let listener = listen(
        &prefix,
        &[
            "--no-masks",
            "--timeout-ms",
            "300",
            "--interval",
            "3",
            "--duration",
            "4",
        ],
    );
    // One second of samples, then nothing until the report at 3 s.
    let publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50", "--count", "50"]);
    let (ok, _) = publisher.finish();
    assert!(ok, "fake_publisher failed");
    let (ok, lines) = listener.finish();
    assert!(ok, "listen failed:\n{}", lines.join("\n"));
    let free: Vec<&String> = lines
        .iter()
        .filter(|l| l.trim_start().starts_with("free:"))
        .collect();
    assert!(
        free.iter()
            .any(|l| l.contains("free: none, the newest sample was captured")),
        "no stale report:\n{}",
        lines.join("\n")
    );
}

#[test]
fn the_reference_controller_acts_on_fresh_freespace_and_stops_when_it_goes_stale() {
    let prefix = unique_prefix("ctl");
    let mut cmd = Command::new(example("controller"));
    cmd.args([prefix.as_str(), "200"]);
    // Started first: it waits for the service (on stderr) until the publisher creates it.
    let mut controller = Proc::spawn("controller", &mut cmd);
    let publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50", "--count", "100"]);
    controller.expect("connected", |l| l.starts_with("controller: following"));
    let line = controller.expect("a fresh sample used", |l| l.contains(" free ahead "));
    assert!(
        line.contains("unknown: stop") || line.contains("unseen nearer than"),
        "{line}"
    );
    let (ok, _) = publisher.finish();
    assert!(ok, "fake_publisher failed");
    // No new capture within the deadline once the publisher is gone: the blades stop.
    controller.expect("stop once nothing fresh arrives", |l| {
        l.starts_with("stale: no freespace captured within 200 ms")
    });
    // A publisher that is behind: samples keep arriving, each captured 500 ms before. None is
    // used, none counts as a heartbeat.
    let before = controller.seen.len();
    let behind = fake_publisher(
        &prefix,
        "front",
        &[
            "--rate-hz",
            "50",
            "--count",
            "100",
            "--freespace-age-ms",
            "500",
            "--first-frame",
            "1000",
        ],
    );
    // A new publisher numbering from 0 again: said as a restart.
    controller.expect("the restart noticed", |l| l.starts_with("grassd restarted"));
    let line = controller.expect("a late sample", |l| l.starts_with("seq "));
    assert!(line.contains("older than the deadline, ignored"), "{line}");
    let (ok, _) = behind.finish();
    assert!(ok, "fake_publisher failed");
    controller.signal(libc::SIGKILL);
    let (_, lines) = controller.finish();
    let used: Vec<&String> = lines[before..]
        .iter()
        .filter(|l| l.contains(" free ahead "))
        .collect();
    assert!(used.is_empty(), "late samples used: {used:?}");
}

/// The daemon's last message, flagged STOPPING, stops the reference controller at once: it
/// is fresh, but nothing will follow it.
#[test]
fn the_reference_controller_stops_at_the_daemons_last_message_not_a_deadline_later() {
    let prefix = unique_prefix("ctlstop");
    let mut cmd = Command::new(example("controller"));
    cmd.args([prefix.as_str(), "200"]);
    let mut controller = Proc::spawn("controller", &mut cmd);
    let publisher = fake_publisher(
        &prefix,
        "front",
        &["--rate-hz", "50", "--count", "30", "--stop-flagged"],
    );
    controller.expect("connected", |l| l.starts_with("controller: following"));
    let line = controller.expect("the last message", |l| l.contains("(daemon stopping)"));
    assert!(line.ends_with("free ahead unknown: stop"), "{line}");
    let (ok, _) = publisher.finish();
    assert!(ok, "fake_publisher failed");
    controller.signal(libc::SIGKILL);
    let (_, lines) = controller.finish();
    let used = lines
        .iter()
        .filter(|l| l.contains(" flags 0x0 free ahead "))
        .count();
    assert!(
        used >= 1,
        "no fresh sample was used before the stop:\n{}",
        lines.join("\n")
    );
}

/// Arguments no listener can run with are bad input (exit 2) that names the flag, before any
/// iceoryx2 resource is made: a prefix longer than iceoryx2's names allow (the node
/// `<prefix>-listen` would be refused deep inside), and a count of 0 samples to wait for.
#[test]
fn listen_refuses_a_prefix_too_long_for_iceoryx2_and_a_count_of_zero_naming_the_flag() {
    let long = "p".repeat(grassd::publish::MAX_PREFIX_LEN + 1);
    let cases: [(&[&str], &str); 2] = [
        (
            &["--prefix", &long, "--count", "1"],
            "--prefix: invalid service prefix",
        ),
        (
            &["--count", "0", "--prefix", "gt-count-zero"],
            "--count must be at least 1",
        ),
    ];
    for (args, says) in cases {
        let o = Command::new(grassd())
            .arg("listen")
            .args(args)
            .args(["--duration", "1"])
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&o.stderr);
        assert_eq!(o.status.code(), Some(2), "{args:?}: {err}");
        assert!(err.contains(says), "{args:?}: {err}");
    }
    // The longest allowed prefix still makes a node and follows its services.
    let mut longest = unique_prefix("long");
    longest.extend(std::iter::repeat_n(
        'q',
        grassd::publish::MAX_PREFIX_LEN - longest.len(),
    ));
    let o = Command::new(grassd())
        .args([
            "listen",
            "--prefix",
            &longest,
            "--duration",
            "0.2",
            "--no-masks",
        ])
        .output()
        .unwrap();
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
}

#[test]
fn a_listener_started_before_the_publisher_finds_its_masks_without_waiting_a_report_interval() {
    let prefix = unique_prefix("discover");
    // Started first, with no --cameras and a report interval longer than the watchdog: the mask
    // services do not exist yet, so they must be looked for again soon, not once per report.
    let mut listener = listen(&prefix, &["--interval", "600"]);
    listener.expect("waiting for freespace", |l| l.starts_with("waiting: "));
    // Another waits for more samples than it will get: a signal ends it as a failure.
    let mut counting = listen(&prefix, &["--count", "1000000000", "--no-masks"]);
    counting.expect("waiting for freespace", |l| l.starts_with("waiting: "));
    let publisher = fake_publisher(&prefix, "front,rear", &["--rate-hz", "100"]);
    let masks = ["front", "rear"].map(|c| grassd::msg::service::mask_in(&prefix, c));
    listener.expect_all(
        "both mask publishers seen",
        &masks
            .iter()
            .map(|m| format!("publisher: {m} "))
            .collect::<Vec<_>>(),
    );
    listener.signal(libc::SIGTERM);
    let (ok, lines) = listener.finish();
    assert!(ok, "listen did not exit cleanly:\n{}", lines.join("\n"));
    counting.expect("freespace received", |l| l.starts_with("publisher: "));
    counting.signal(libc::SIGTERM);
    let (counting_ok, counting_lines) = counting.finish();
    assert!(
        !counting_ok,
        "listen --count succeeded when a signal stopped it short:\n{}",
        counting_lines.join("\n")
    );
    assert!(
        counting_lines.iter().any(|l| l.starts_with("summary: ")),
        "{counting_lines:?}"
    );
    drop(publisher);
    let sums = summaries(&lines);
    for m in &masks {
        assert!(
            sums[m.as_str()]["received"] >= 1,
            "{m}: {:?}",
            sums[m.as_str()]
        );
    }
}

#[test]
fn a_controller_without_default_features_pulls_in_no_camera_vision_or_image_crates() {
    // The controller's view: grassd as a dependency with default-features = false.
    let dir = tempfile::tempdir().unwrap();
    let manifest = format!(
        "[package]\nname = \"controller\"\nversion = \"0.0.0\"\nedition = \"2021\"\n\n\
         [dependencies]\ngrassd = {{ path = {:?}, default-features = false }}\n\n\
         [workspace]\n",
        env!("CARGO_MANIFEST_DIR")
    );
    std::fs::write(dir.path().join("Cargo.toml"), manifest).unwrap();
    std::fs::create_dir(dir.path().join("src")).unwrap();
    std::fs::write(
        dir.path().join("src/main.rs"),
        "fn main() { let _ = grassd::msg::FORMAT_VERSION; }\n",
    )
    .unwrap();
    // Reuse grassd's lock file so resolution needs no network and matches what CI built.
    std::fs::copy(
        Path::new(env!("CARGO_MANIFEST_DIR")).join("Cargo.lock"),
        dir.path().join("Cargo.lock"),
    )
    .unwrap();
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let out = Command::new(&cargo)
        .args(["tree", "-e", "normal", "--prefix", "none", "--offline"])
        .current_dir(dir.path())
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "cargo tree failed: {stderr}");
    let tree = String::from_utf8_lossy(&out.stdout);
    let crates: Vec<&str> = tree
        .lines()
        .filter_map(|l| l.split_whitespace().next())
        .collect();
    assert!(
        crates.contains(&"grassd") && crates.contains(&"iceoryx2"),
        "{tree}"
    );
    // (toml and serde are fine: iceoryx2 reads its own config file with them.)
    let forbidden = [
        "image",
        "v4l",
        "v4l2-sys-mit",
        "aravis",
        "aravis-sys",
        "libdc1394-sys",
        "nalgebra",
        "crossbeam-channel",
        "crossbeam",
        "clap",
        "serde_yaml",
        "sd-notify",
        "glib",
    ];
    for c in forbidden {
        assert!(
            !crates.contains(&c),
            "{c} is in the controller's tree:\n{tree}"
        );
    }
}

#[test]
fn a_listener_running_as_another_user_gets_a_clear_permission_error_not_silence() {
    // Needs root (to drop to `nobody`) and setpriv; a publisher as root owns /tmp/iceoryx2.
    // SAFETY: geteuid(2) has no preconditions.
    #[allow(unsafe_code)]
    let euid = unsafe { libc::geteuid() };
    let as_nobody = |args: &[&str]| {
        Command::new("setpriv")
            .args(["--reuid=65534", "--regid=65534", "--clear-groups"])
            .args(args)
            .output()
    };
    if euid != 0 {
        skip::skip_unless_ci(&format!(
            "needs root to run a subscriber as another user (euid {euid})"
        ));
        return;
    }
    match as_nobody(&["test", "-x", grassd()]) {
        Ok(o) if o.status.success() => {}
        Ok(_) => {
            skip::skip_unless_ci(&format!(
                "user nobody cannot execute {} (directory permissions)",
                grassd()
            ));
            return;
        }
        Err(e) => {
            skip::skip_unless_ci(&format!("setpriv not available: {e}"));
            return;
        }
    }
    let prefix = unique_prefix("perm");
    let publisher = fake_publisher(&prefix, "front", &["--rate-hz", "50", "--count", "100"]);
    let out = as_nobody(&[grassd(), "listen", "--prefix", &prefix, "--duration", "2"]).unwrap();
    let err = String::from_utf8_lossy(&out.stderr);
    assert_eq!(out.status.code(), Some(1), "stderr: {err}");
    assert!(err.contains("permission denied"), "stderr: {err}");
    assert!(err.contains("same user"), "stderr: {err}");
    assert!(err.contains("uid 65534"), "stderr: {err}");
    let (ok, _) = publisher.finish();
    assert!(ok);
}

/// Counts heap allocations made by the current thread (other test threads don't disturb it).
mod alloc_count {
    use std::alloc::{GlobalAlloc, Layout, System};
    use std::cell::Cell;

    thread_local! {
        static COUNT: Cell<u64> = const { Cell::new(0) };
    }

    pub struct Counting;

    // SAFETY: forwards to the system allocator unchanged; only bumps a thread-local counter
    // (a const-initialised Cell, which never allocates).
    #[allow(unsafe_code)]
    unsafe impl GlobalAlloc for Counting {
        unsafe fn alloc(&self, layout: Layout) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            // SAFETY: same contract as the caller's.
            unsafe { System.alloc(layout) }
        }
        unsafe fn dealloc(&self, ptr: *mut u8, layout: Layout) {
            // SAFETY: same contract as the caller's.
            unsafe { System.dealloc(ptr, layout) }
        }
        unsafe fn realloc(&self, ptr: *mut u8, layout: Layout, new_size: usize) -> *mut u8 {
            let _ = COUNT.try_with(|c| c.set(c.get() + 1));
            // SAFETY: same contract as the caller's.
            unsafe { System.realloc(ptr, layout, new_size) }
        }
    }

    pub fn on_this_thread() -> u64 {
        COUNT.with(|c| c.get())
    }
}

#[global_allocator]
static ALLOC: alloc_count::Counting = alloc_count::Counting;

/// Stock iceoryx2 0.10 allocates once per loan (the per-sample shared state is an `Arc`,
/// `ChunkMutSharedState::new`); the daemon's `PooledIpc` service recycles that object. So a
/// `publish_*` call allocates nothing at all in steady state, while a bare `ipc_threadsafe`
/// `loan_uninit` + `send` of the same type (the baseline, measured alongside) allocates once,
/// and receiving allocates nothing.
#[test]
fn publishing_allocates_nothing_where_a_bare_iceoryx2_loan_allocates_once_and_receiving_nothing() {
    use grassd::msg::{Freespace, Mask};
    use grassd::publish::{PublishConfig, Publisher};
    use iceoryx2::prelude::*;

    let prefix = unique_prefix("alloc");
    let cfg = PublishConfig {
        service_prefix: prefix.clone(),
        ..PublishConfig::default()
    };
    let mut p = Publisher::new("alloc-pub", &["front".to_string()], &cfg).unwrap();
    let node = NodeBuilder::new()
        .signal_handling_mode(SignalHandlingMode::Disabled)
        .create::<ipc_threadsafe::Service>()
        .unwrap();
    let fs = node
        .service_builder(&ServiceName::new(&grassd::msg::service::freespace_in(&prefix)).unwrap())
        .publish_subscribe::<Freespace>()
        .open()
        .unwrap();
    let sub = fs.subscriber_builder().create().unwrap();
    // The baseline: the same message type on a bare iceoryx2 service of the same backend.
    let bare = node
        .service_builder(&ServiceName::new(&format!("{prefix}/bare")).unwrap())
        .publish_subscribe::<Mask>()
        .history_size(1)
        .subscriber_max_buffer_size(2)
        .open_or_create()
        .unwrap();
    let bare_pub = bare
        .publisher_builder()
        .max_loaned_samples(1)
        .create()
        .unwrap();
    let _bare_sub = bare.subscriber_builder().create().unwrap();
    let bare_send = || {
        let mut s = bare_pub.loan_uninit().unwrap();
        // SAFETY: Mask is plain integers; all-zero bytes are a valid value.
        #[allow(unsafe_code)]
        let s = unsafe {
            s.payload_mut().as_mut_ptr().write_bytes(0, 1);
            s.assume_init()
        };
        s.send().unwrap();
    };
    for i in 0..100 {
        // Connections, first loans.
        p.publish_mask(0, |m| m.cols = i).unwrap();
        p.publish_freespace(|f| f.bin_count = i % 720).unwrap();
        bare_send();
        while sub.receive().unwrap().is_some() {}
    }
    let count = |f: &mut dyn FnMut()| {
        let before = alloc_count::on_this_thread();
        f();
        alloc_count::on_this_thread() - before
    };
    const N: u64 = 1000;
    let baseline = count(&mut || (0..N).for_each(|_| bare_send()));
    let masks = count(&mut || {
        for i in 0..N as u32 {
            p.publish_mask(0, |m| m.cols = i).unwrap();
        }
    });
    let freespace = count(&mut || {
        for i in 0..N as u32 {
            p.publish_freespace(|f| f.bin_count = i % 720).unwrap();
        }
    });
    let publish_and_receive = count(&mut || {
        for i in 0..N as u32 {
            p.publish_freespace(|f| f.bin_count = i % 720).unwrap();
            let _ = sub.receive().unwrap().expect("a sample");
        }
    });
    assert_eq!(
        baseline, N,
        "stock iceoryx2 0.10 allocates once per loan; if that changed, PooledIpc may be unneeded"
    );
    assert_eq!(masks, 0, "publish_mask allocated");
    assert_eq!(freespace, 0, "publish_freespace allocated");
    assert_eq!(publish_and_receive, 0, "publish + receive allocated");
}

// ---- The same must-shows against the real daemon (`grassd run` on a replay config). ----

/// The two-camera replay config of `fixtures/configs/replay-two.toml` (the bundled 640x480
/// fixtures, DFK 21AF04 profile, front and rear) under a unique node name and service prefix.
fn daemon_config(dir: &Path, prefix: &str) -> PathBuf {
    let replay = Path::new(env!("CARGO_MANIFEST_DIR")).join("fixtures/replay");
    let mut t = format!(
        "workers = 2\nnode-name = \"{prefix}\"\n\n[publish]\nservice-prefix = \"{prefix}\"\n\n\
         [fail-safe]\ncamera-timeout-ms = 500\n"
    );
    for (id, yaw) in [("front", 0.0), ("rear", 180.0)] {
        t.push_str(&format!(
            "\n[[camera]]\nid = \"{id}\"\n[camera.source]\nbackend = \"replay\"\ndir = {:?}\n\
             fps = 15\n[camera.calibration]\nprofile = \"dfk21af04\"\n\
             pose = {{ x = 0.0, y = 0.0, z = 0.75, yaw = {yaw}, pitch = 45.0, roll = 0.0 }}\n",
            replay.display().to_string()
        ));
    }
    let path = dir.join("grassd.toml");
    std::fs::write(&path, t).unwrap();
    path
}

fn daemon(config: &Path, extra: &[&str]) -> Proc {
    let mut cmd = Command::new(grassd());
    cmd.arg("run")
        .arg("--config")
        .arg(config)
        .args(extra)
        .env("RUST_LOG", "grassd=warn,iceoryx2=error")
        .env("NO_COLOR", "1")
        .env_remove("NOTIFY_SOCKET")
        .env_remove("WATCHDOG_USEC");
    Proc::spawn("grassd run", &mut cmd)
}

#[test]
fn the_daemon_process_feeds_listen_and_python_the_same_masks_and_freespace_in_order() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("daemon");
    // The config names another prefix: `--service-prefix` overrides it (as a demo or a check
    // beside a running service does), and every subscriber below follows the flag's.
    let config = daemon_config(dir.path(), &format!("{prefix}-cfg"));
    let rust_dump = dir.path().join("rust.jsonl");
    let py_dump = dir.path().join("python.jsonl");
    let grassd_run = daemon(&config, &["--service-prefix", &prefix]);
    // Twice Python's count: Rust's window covers Python's run even when Python starts late.
    let rust = listen(
        &prefix,
        &[
            "--cameras",
            "front,rear",
            "--count",
            "80",
            "--duration",
            "110",
            "--dump",
            rust_dump.to_str().unwrap(),
        ],
    );
    let python = python_with_iceoryx2().map(|()| {
        let mut cmd = Command::new(python());
        cmd.arg(python_subscriber()).args([
            "--prefix",
            &prefix,
            "--cameras",
            "front,rear",
            "--count",
            "40",
            "--timeout",
            "110",
            "--dump",
            py_dump.to_str().unwrap(),
        ]);
        Proc::spawn("python_subscriber.py", &mut cmd)
    });
    let (ok, lines) = rust.finish();
    assert!(ok, "listen failed:\n{}", lines.join("\n"));
    if let Some(p) = python {
        let (ok, lines) = p.finish();
        assert!(ok, "python subscriber failed:\n{}", lines.join("\n"));
    }
    grassd_run.signal(libc::SIGTERM);
    let (ok, _) = grassd_run.finish();
    assert!(ok, "grassd run did not exit 0 on SIGTERM");

    let received = read_jsonl(&rust_dump);
    let seqs = sequences(&received);
    assert_eq!(seqs.len(), 3, "services received: {:?}", seqs.keys());
    let sums = summaries(&lines);
    for (service, s) in &seqs {
        assert!(s.len() >= 40, "{service}: only {} samples", s.len());
        let mut holes = 0;
        for w in s.windows(2) {
            assert!(
                w[1] > w[0],
                "{service}: sequence went from {} to {}",
                w[0],
                w[1]
            );
            holes += w[1] - w[0] - 1;
        }
        assert_eq!(
            sums[service]["gaps"], holes,
            "{service}: listen's gap count"
        );
        assert_eq!(sums[service]["restarts"], 0);
    }
    for r in &received {
        assert_header_sane(r, &["front", "rear"]);
        if r["type"] == "mask" {
            assert_eq!(
                (r["image_width"].as_u64(), r["image_height"].as_u64()),
                (Some(640), Some(480))
            );
            let cells = r["cols"].as_u64().unwrap() * r["rows"].as_u64().unwrap();
            assert!(cells > 0 && cells <= grassd::msg::MAX_CELLS as u64, "{r}");
        } else {
            assert_eq!(r["bin_count"], 720, "{r}");
        }
    }
    if py_dump.exists() {
        let rust = by_key(&received);
        let py = read_jsonl(&py_dump);
        let mut common = 0;
        for r in &py {
            if let Some(rr) = rust.get(&key(r)) {
                let mut a = r.as_object().unwrap().clone();
                let mut b = rr.as_object().unwrap().clone();
                a.remove("receive_monotonic_ns");
                b.remove("receive_monotonic_ns");
                assert_eq!(a, b, "Python and Rust decoded {:?} differently", key(r));
                common += 1;
            }
        }
        assert!(
            common >= 40,
            "only {common} daemon samples seen by both subscribers"
        );
    }
}

#[test]
fn listen_reports_a_sigkilled_daemon_dead_and_picks_up_the_restarted_daemon() {
    let dir = tempfile::tempdir().unwrap();
    let prefix = unique_prefix("daemonkill");
    let config = daemon_config(dir.path(), &prefix);
    let fs = grassd::msg::service::freespace_in(&prefix);
    let mut first = daemon(&config, &[]);
    let mut listener = listen(
        &prefix,
        &[
            "--cameras",
            "front,rear",
            "--timeout-ms",
            "500",
            "--interval",
            "1",
        ],
    );
    listener.expect("daemon's freespace seen", |l| {
        l.starts_with(&format!("publisher: {fs} "))
    });
    first.child.kill().unwrap(); // SIGKILL
    first.child.wait().unwrap();
    let line = listener.expect("dead or silent after SIGKILL", |l| {
        l.starts_with(&format!("dead: {fs} ")) || l.starts_with(&format!("silent: {fs} "))
    });
    if line.starts_with("silent") {
        listener.expect("dead after silent", |l| {
            l.starts_with(&format!("dead: {fs} "))
        });
    }
    let second = daemon(&config, &[]);
    listener.expect("back", |l| l.starts_with(&format!("back: {fs} ")));
    listener.expect("restart noticed", |l| {
        l.starts_with(&format!("restart: {fs} "))
    });
    second.signal(libc::SIGTERM);
    let (ok, _) = second.finish();
    assert!(ok, "restarted daemon did not exit 0 on SIGTERM");
    listener.signal(libc::SIGTERM);
    let (ok, lines) = listener.finish();
    assert!(ok, "listen did not exit cleanly:\n{}", lines.join("\n"));
    let s = &summaries(&lines)[&fs];
    assert!(s["deaths"] >= 1 && s["restarts"] >= 1, "{s:?}");
}

/// `examples/grassd_msg.h`, the C/C++ mirror of `grassd::msg`, compiled as C and as C++: every
/// field's offset and size and every struct's size and alignment equal Rust's `offset_of!` /
/// `size_of` (not numbers copied into this test), and the C++ wrappers carry the type names
/// the Rust types publish under. iceoryx2 compares only name, size and alignment, so a field
/// moved in one language would otherwise go unnoticed.
#[test]
fn the_c_header_mirrors_the_rust_message_layout() {
    use core::mem::{align_of, offset_of, size_of};
    use grassd::msg::{FrameHeader, Freespace, Header, Mask};
    use iceoryx2::prelude::ZeroCopySend;

    macro_rules! field {
        ($out:ident, $t:ty, $c:literal, $f:ident) => {{
            let size = {
                let v = core::mem::MaybeUninit::<$t>::uninit();
                // SAFETY: only the address of a field of an uninitialised value is taken
                // (`addr_of!` reads nothing), to learn the field's size.
                #[allow(unsafe_code)]
                let p = unsafe { core::ptr::addr_of!((*v.as_ptr()).$f) };
                fn size_of_pointee<T>(_: *const T) -> usize {
                    size_of::<T>()
                }
                size_of_pointee(p)
            };
            $out.push(format!(
                "{}.{} {} {}",
                $c,
                stringify!($f),
                offset_of!($t, $f),
                size
            ));
        }};
    }
    let mut expected = Vec::new();
    for (c, size, align) in [
        ("grassd_header", size_of::<Header>(), align_of::<Header>()),
        ("grassd_mask", size_of::<Mask>(), align_of::<Mask>()),
        (
            "grassd_freespace",
            size_of::<Freespace>(),
            align_of::<Freespace>(),
        ),
        (
            "grassd_frame_header",
            size_of::<FrameHeader>(),
            align_of::<FrameHeader>(),
        ),
    ] {
        expected.push(format!("{c} {size} {align}"));
    }
    field!(expected, Header, "grassd_header", version);
    field!(expected, Header, "grassd_header", flags);
    field!(expected, Header, "grassd_header", sequence);
    field!(expected, Header, "grassd_header", capture_monotonic_ns);
    field!(expected, Header, "grassd_header", capture_realtime_ns);
    field!(expected, Header, "grassd_header", publish_monotonic_ns);
    field!(expected, Header, "grassd_header", publish_realtime_ns);
    field!(expected, Header, "grassd_header", camera_mask);
    field!(expected, Header, "grassd_header", camera_index);
    field!(expected, Mask, "grassd_mask", header);
    field!(expected, Mask, "grassd_mask", camera_id);
    field!(expected, Mask, "grassd_mask", image_width);
    field!(expected, Mask, "grassd_mask", image_height);
    field!(expected, Mask, "grassd_mask", block);
    field!(expected, Mask, "grassd_mask", stride);
    field!(expected, Mask, "grassd_mask", cols);
    field!(expected, Mask, "grassd_mask", rows);
    field!(expected, Mask, "grassd_mask", vote_threshold);
    field!(expected, Mask, "grassd_mask", reserved);
    field!(expected, Mask, "grassd_mask", votes);
    field!(expected, Mask, "grassd_mask", grass);
    field!(expected, Freespace, "grassd_freespace", header);
    field!(expected, Freespace, "grassd_freespace", angle_min);
    field!(expected, Freespace, "grassd_freespace", angle_increment);
    field!(expected, Freespace, "grassd_freespace", bin_count);
    field!(expected, Freespace, "grassd_freespace", camera_count);
    field!(expected, Freespace, "grassd_freespace", ranges);
    field!(expected, Freespace, "grassd_freespace", near_limits);
    field!(expected, Freespace, "grassd_freespace", kinds);
    field!(expected, FrameHeader, "grassd_frame_header", header);
    field!(expected, FrameHeader, "grassd_frame_header", camera_id);
    field!(expected, FrameHeader, "grassd_frame_header", width);
    field!(expected, FrameHeader, "grassd_frame_header", height);
    field!(expected, FrameHeader, "grassd_frame_header", stride);
    field!(expected, FrameHeader, "grassd_frame_header", format);
    let consts = [
        ("GRASSD_FORMAT_VERSION", grassd::msg::FORMAT_VERSION as u64),
        ("GRASSD_MAX_CAMERAS", grassd::msg::MAX_CAMERAS as u64),
        ("GRASSD_CAMERA_ID_LEN", grassd::msg::CAMERA_ID_LEN as u64),
        ("GRASSD_MAX_CELLS", grassd::msg::MAX_CELLS as u64),
        ("GRASSD_MAX_BINS", grassd::msg::MAX_BINS as u64),
        ("GRASSD_FLAG_DEGRADED", grassd::msg::flags::DEGRADED as u64),
        ("GRASSD_FLAG_STALE", grassd::msg::flags::STALE as u64),
        (
            "GRASSD_FLAG_CAMERA_DOWN",
            grassd::msg::flags::CAMERA_DOWN as u64,
        ),
        ("GRASSD_FLAG_STOPPING", grassd::msg::flags::STOPPING as u64),
        ("GRASSD_BIN_UNKNOWN", grassd::msg::bin_kind::UNKNOWN as u64),
        (
            "GRASSD_BIN_OBSTACLE",
            grassd::msg::bin_kind::OBSTACLE as u64,
        ),
        (
            "GRASSD_BIN_VIEW_LIMIT",
            grassd::msg::bin_kind::VIEW_LIMIT as u64,
        ),
        ("GRASSD_PIXEL_RGB8", grassd::msg::pixel_format::RGB8 as u64),
    ];
    for (name, value) in consts {
        expected.push(format!("{name} {value}"));
    }
    // The header's seen test agrees with the crate's, on every defined kind and on undefined ones.
    for kind in [0u8, 1, 2, 3, 255] {
        let seen = grassd::msg::bin_kind::is_seen(kind) as u64;
        expected.push(format!("GRASSD_BIN_IS_SEEN({kind}) {seen}"));
    }
    // SAFETY: `type_name` only returns a static string; its `unsafe` is the promise that every
    // language's definition has the same layout, which this test checks.
    #[allow(unsafe_code)]
    let names = unsafe {
        [
            ("Mask", <Mask as ZeroCopySend>::type_name()),
            ("Freespace", <Freespace as ZeroCopySend>::type_name()),
            ("FrameHeader", <FrameHeader as ZeroCopySend>::type_name()),
        ]
    };

    // The program prints the same lines from the header's point of view.
    let mut program = String::from(
        "#include <stdio.h>\n#include \"grassd_msg.h\"\n\
         #define S(t) printf(#t \" %zu %zu\\n\", sizeof(t), (size_t)GRASSD_ALIGNOF(t));\n\
         #define F(t, f) printf(#t \".\" #f \" %zu %zu\\n\", offsetof(t, f), sizeof(((t *)0)->f));\n\
         #define C(c) printf(#c \" %llu\\n\", (unsigned long long)(c));\n\
         int main(void) {\n",
    );
    for line in &expected {
        let mut words = line.split(' ');
        let what = words.next().unwrap();
        let stmt = match what.split_once('.') {
            Some((t, f)) => format!("F({t}, {f})"),
            None if what.starts_with("GRASSD_") => format!("C({what})"),
            None => format!("S({what})"),
        };
        program.push_str(&format!("    {stmt}\n"));
    }
    program.push_str("#ifdef __cplusplus\n");
    for (cpp, _) in names {
        program.push_str(&format!(
            "    printf(\"grassd::{cpp} %s\\n\", grassd::{cpp}::IOX2_TYPE_NAME);\n"
        ));
    }
    program.push_str("#endif\n    return 0;\n}\n");
    let mut cpp_expected = expected.clone();
    for (cpp, name) in names {
        cpp_expected.push(format!("grassd::{cpp} {name}"));
    }

    let dir = tempfile::tempdir().unwrap();
    let source = dir.path().join("layout.c");
    std::fs::write(&source, &program).unwrap();
    let include = Path::new(env!("CARGO_MANIFEST_DIR")).join("examples");
    for (compiler, flags, want) in [
        ("cc", &["-std=c11"][..], &expected),
        ("c++", &["-x", "c++", "-std=c++17"][..], &cpp_expected),
    ] {
        let exe = dir.path().join(format!("layout-{compiler}"));
        let out = Command::new(compiler)
            .args(flags)
            .args(["-Wall", "-Wextra", "-Werror", "-I"])
            .arg(&include)
            .arg(&source)
            .arg("-o")
            .arg(&exe)
            .output();
        let out = match out {
            Ok(out) => out,
            Err(e) => {
                skip::skip_unless_ci(&format!(
                    "{compiler} did not run (scripts/setup-system installs it): {e}"
                ));
                continue;
            }
        };
        assert!(
            out.status.success(),
            "{compiler} failed on examples/grassd_msg.h:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
        let run = Command::new(&exe).output().unwrap();
        assert!(run.status.success());
        let got: Vec<String> = String::from_utf8(run.stdout)
            .unwrap()
            .lines()
            .map(str::to_string)
            .collect();
        assert_eq!(
            &got, want,
            "{compiler}: the C header differs from grassd::msg"
        );
    }
}

//! The replay backend: stored frames played back as a camera, with faults injected from config.
//!
//! It stands in for every real camera (demo mode, tests, benches), so it behaves like one:
//! frames are paced at `fps` on the host monotonic clock (or delivered as fast as the pipeline
//! pulls them when `fps` is absent or 0), it keeps going after a slow consumer by skipping ahead
//! instead of bursting, and it can misbehave on cue. Everything is decoded or read into memory
//! in [`ReplaySource::open`], so `next_frame` only copies bytes (no decoding, no allocation).
//!
//! Sources (exactly one of):
//! - `path = "..."`: a folder, one image file, or a raw capture (`*.rgb`/`*.raw`), whichever it
//!   is on disk;
//! - `dir = "path"`: every `*.png`, `*.jpg`, `*.jpeg` in the folder, sorted by file name;
//! - `images = ["a.png", "b.jpg"]`: those files in that order;
//! - `raw = "capture.rgb"`: a recorded raw capture. Format: a plain concatenation of packed
//!   RGB8 frames of the camera's configured `width x height` (`width*height*3` bytes each, rows
//!   top to bottom, no header, no padding). The file length must be a non-zero multiple of the
//!   frame size. Record one with e.g. `ffmpeg -i in.mp4 -f rawvideo -pix_fmt rgb24 -s 640x480 out.rgb`.
//!
//! Relative paths resolve against the process's working directory (the config layer makes them
//! relative to the config file before building the source).
//!
//! An image file of another size than the camera's is a config mistake, refused by `open`
//! naming the file and both sizes (the `wrong-size` fault makes such frames on purpose). So is
//! a source that would hold more than [`MAX_REPLAY_BYTES`] of frames in memory, or more than
//! the memory the process can still get when it opens (see [`memory_headroom`]): refused
//! naming the camera and both sizes, where an allocation that failed half-way would abort.
//!
//! Synthetic timestamps: `device_timestamp_ns` is `frame_index * 1e9 / fps` (the frame's slot in
//! an ideal stream; with no fps, the host time since `start`), host times are taken at emission.
//!
//! Faults (`faults = [...]`, each fires once, at emitted frame index `at-frame` or at `at-ms`
//! after the first `start`):
//! - `stall { duration-ms }`: no frame for that long (`next_frame` returns timeouts);
//! - `disconnect { down-for-ms }`: `next_frame` fails with device lost; `start` fails with
//!   "unavailable" until `down-for-ms` after the disconnect, then streaming resumes;
//! - `corrupt`: the frame arrives damaged (`Corrupt` error, counted, no data);
//! - `truncated`: the frame arrives short (half its bytes) as `Ok`, so the pipeline's own size
//!   check must catch it;
//! - `wrong-size { width, height }`: one frame of another size (grey pattern);
//! - `burst { count }`: the next `count` frames come back to back, ignoring pacing;
//! - `backlog { frames }`: `frames` frames waited in the "driver queue" behind the next one:
//!   the source skips them and delivers the newest, reporting them as superseded, as the
//!   hardware backends do when their capture thread falls behind;
//! - `panic { reopen }`: `next_frame` panics, as a backend bug would (the pipeline must contain
//!   it); the source goes on from the same frame, or with `reopen = true` is opened anew and
//!   starts over, panicking there again.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::{Duration, Instant};

use serde::Deserialize;

use super::{CaptureError, CaptureErrorKind, FrameBuf, FrameMeta, FrameSource};

/// Paced replay rates a config may ask for (frames per second): one frame in ~17 minutes up
/// to far beyond any camera.
const MIN_FPS: f64 = 0.001;
const MAX_FPS: f64 = 10_000.0;
/// The most frame bytes one replay camera holds in memory (what the largest raw capture
/// holds): 8 GiB is ~9 000 frames of 640x480, 5 minutes at 30 fps.
pub const MAX_REPLAY_BYTES: u64 = crate::frame::MAX_RAW_FILE;
/// The largest side of a `wrong-size` fault's frame.
const MAX_FAULT_SIDE: usize = crate::frame::MAX_IMAGE_SIDE;

/// `backend = "replay"` source config.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "kebab-case", deny_unknown_fields)]
pub struct ReplayConfig {
    /// A folder of images, one image file, or a raw capture (`.rgb`/`.raw`), told apart by
    /// what it is on disk.
    #[serde(default)]
    pub path: Option<PathBuf>,
    #[serde(default)]
    pub dir: Option<PathBuf>,
    #[serde(default)]
    pub images: Option<Vec<PathBuf>>,
    #[serde(default)]
    pub raw: Option<PathBuf>,
    /// Frames per second; absent or 0 = as fast as the consumer pulls.
    #[serde(default)]
    pub fps: Option<f64>,
    /// Start over after the last frame (default true); false = one pass, then end of stream.
    #[serde(default = "yes", rename = "loop")]
    pub looping: bool,
    /// Stop after this many emitted frames (end of stream), looping or not.
    #[serde(default)]
    pub max_frames: Option<u64>,
    #[serde(default)]
    pub faults: Vec<Fault>,
}

fn yes() -> bool {
    true
}

impl Default for ReplayConfig {
    /// No source chosen yet, unpaced, looping (as a config file that omits `loop`), no faults.
    fn default() -> Self {
        Self {
            path: None,
            dir: None,
            images: None,
            raw: None,
            fps: None,
            looping: true,
            max_frames: None,
            faults: Vec::new(),
        }
    }
}

/// One injected fault: when and what.
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(rename_all = "kebab-case")]
pub struct Fault {
    #[serde(default)]
    pub at_frame: Option<u64>,
    #[serde(default)]
    pub at_ms: Option<u64>,
    #[serde(flatten)]
    pub kind: FaultKind,
}

/// What an injected fault does (`kind = "..."`).
#[derive(Deserialize, Clone, Debug, PartialEq)]
#[serde(tag = "kind", rename_all = "kebab-case", deny_unknown_fields)]
pub enum FaultKind {
    #[serde(rename_all = "kebab-case")]
    Stall {
        duration_ms: u64,
    },
    #[serde(rename_all = "kebab-case")]
    Disconnect {
        down_for_ms: u64,
    },
    Corrupt {},
    Truncated {},
    WrongSize {
        width: usize,
        height: usize,
    },
    Burst {
        count: u64,
    },
    /// The capture thread fell behind while `frames` more frames arrived: like the hardware
    /// backends, the source skips to the newest and reports the skipped ones as
    /// superseded (the pipeline counts them dropped `superseded`).
    Backlog {
        frames: u32,
    },
    /// `next_frame` panics. The source keeps its place and faults (each fires once), unless
    /// `reopen`: then the capture thread opens it anew from its config, as it does a hardware
    /// backend after a panic, and it starts over from its first frame with its faults armed
    /// again (the panic comes back at the same frame: a backend that panics for good).
    Panic {
        #[serde(default)]
        reopen: bool,
    },
}

/// The longest stall or unplugging a fault may ask for: 10 minutes, like the config's other
/// durations (longer would stall `--once` for as good as ever).
const MAX_FAULT_MS: u64 = 600_000;

/// A replay camera (see the module docs).
pub struct ReplaySource {
    camera: String,
    width: usize,
    height: usize,
    frames: Vec<Frame>,
    period: Option<Duration>,
    looping: bool,
    max_frames: Option<u64>,
    faults: Vec<(Fault, bool)>,
    /// Next frame index to emit (counts every emitted frame, faulty ones included).
    index: u64,
    started: Option<Instant>,
    /// Pacing origin: frame `index` is due at `base + (index - base_index) * period`.
    base: Instant,
    base_index: u64,
    streaming: bool,
    stall_until: Option<Instant>,
    down_until: Option<Instant>,
    burst_left: u64,
    /// Frames a `backlog` fault skipped, reported with the next frame or error emitted (the
    /// pacing wait in between may time out first).
    pending_superseded: u32,
    /// The last injected panic asked to be reopened from the config.
    reopen_after_panic: bool,
}

struct Frame {
    width: usize,
    height: usize,
    rgb: Vec<u8>,
}

impl ReplaySource {
    /// Loads every frame into memory and checks the config.
    ///
    /// # Errors
    /// `Config` for a missing/ambiguous source, bad fps or a fault without a trigger; `Io` or
    /// `Image` for unreadable files; `Config` for a raw file that is not whole frames.
    pub fn open(
        camera: &str,
        width: usize,
        height: usize,
        cfg: &ReplayConfig,
    ) -> Result<Self, CaptureError> {
        let err = |kind| CaptureError::new(camera, kind);
        let cfg_err = |field, reason: String| err(CaptureErrorKind::Config { field, reason });
        let n_sources = cfg.path.is_some() as u8
            + cfg.dir.is_some() as u8
            + cfg.images.is_some() as u8
            + cfg.raw.is_some() as u8;
        if n_sources != 1 {
            return Err(cfg_err(
                "path/dir/images/raw",
                "give exactly one of `path`, `dir`, `images` or `raw`".into(),
            ));
        }
        // `path`: decide what it is from the file system.
        let mut cfg = cfg.clone();
        if let Some(p) = cfg.path.take() {
            let is_raw = p
                .extension()
                .and_then(|e| e.to_str())
                .is_some_and(|e| e.eq_ignore_ascii_case("rgb") || e.eq_ignore_ascii_case("raw"));
            if p.is_dir() {
                cfg.dir = Some(p);
            } else if is_raw {
                cfg.raw = Some(p);
            } else {
                cfg.images = Some(vec![p]);
            }
        }
        let cfg = &cfg;
        let period = match cfg.fps {
            None => None,
            Some(0.0) => None,
            Some(f) if (MIN_FPS..=MAX_FPS).contains(&f) => Some(Duration::from_secs_f64(1.0 / f)),
            Some(f) => {
                return Err(cfg_err(
                    "fps",
                    format!("{f} is not in [{MIN_FPS}, {MAX_FPS}] (or 0: as fast as taken)"),
                ))
            }
        };
        if cfg.max_frames == Some(0) {
            return Err(cfg_err(
                "max-frames",
                "0 would end the camera before its first frame (leave it out for no limit)".into(),
            ));
        }
        for (i, f) in cfg.faults.iter().enumerate() {
            if f.at_frame.is_some() == f.at_ms.is_some() {
                return Err(cfg_err(
                    "faults",
                    format!("fault #{i} needs exactly one of `at-frame` or `at-ms`"),
                ));
            }
            if let FaultKind::Stall { duration_ms: ms }
            | FaultKind::Disconnect { down_for_ms: ms } = f.kind
            {
                if ms > MAX_FAULT_MS {
                    return Err(cfg_err(
                        "faults",
                        format!("fault #{i}: {ms} ms is more than the {MAX_FAULT_MS} (10 minutes) a stall or an unplugging may last"),
                    ));
                }
            }
            if let FaultKind::WrongSize { width, height } = f.kind {
                // The frame is really made: its size must fit a frame buffer.
                if !(1..=MAX_FAULT_SIDE).contains(&width) || !(1..=MAX_FAULT_SIDE).contains(&height)
                {
                    return Err(cfg_err(
                        "faults",
                        format!(
                            "fault #{i}: wrong-size {width}x{height}: each side must be 1..={MAX_FAULT_SIDE}"
                        ),
                    ));
                }
            }
        }
        let frames = if let Some(raw) = &cfg.raw {
            load_raw(raw, width, height).map_err(err)?
        } else {
            let paths = match (&cfg.dir, &cfg.images) {
                (Some(dir), _) => list_dir(dir).map_err(err)?,
                (_, Some(list)) => list.clone(),
                _ => unreachable!("checked above"),
            };
            if paths.is_empty() {
                let reason = match &cfg.dir {
                    Some(dir) => format!("no PNG or JPEG images found in {}", dir.display()),
                    None => "the image list is empty".to_string(),
                };
                return Err(cfg_err("dir/images", reason));
            }
            let frame_bytes = (width * height * 3) as u64;
            let total = paths.len() as u64 * frame_bytes;
            if total > MAX_REPLAY_BYTES {
                return Err(cfg_err(
                    "dir/images",
                    format!(
                        "{} images of {width}x{height} are {} MiB decoded, more than the {} MiB a replay camera holds in memory; replay fewer",
                        paths.len(),
                        total >> 20,
                        MAX_REPLAY_BYTES >> 20
                    ),
                ));
            }
            let _claim = fits_in_memory(
                "dir/images",
                total,
                &format!("{} images of {width}x{height}", paths.len()),
            )
            .map_err(err)?;
            let mut frames = Vec::with_capacity(paths.len());
            for p in &paths {
                let bytes =
                    crate::frame::read_input(p, crate::frame::MAX_DATA_FILE).map_err(|source| {
                        err(CaptureErrorKind::Io {
                            path: p.clone(),
                            source,
                        })
                    })?;
                // The size from the header first: a small file may claim a huge image.
                let (w, h) = crate::frame::image_size(p, &bytes)
                    .map_err(|source| err(CaptureErrorKind::Image { source }))?;
                if (w, h) != (width, height) {
                    return Err(cfg_err(
                        "dir/images",
                        format!(
                            "{} is {w}x{h}, the camera's frames are {width}x{height}",
                            p.display(),
                        ),
                    ));
                }
                let img = crate::frame::decode_rgb(p, &bytes)
                    .map_err(|source| err(CaptureErrorKind::Image { source }))?;
                frames.push(Frame {
                    width: img.width,
                    height: img.height,
                    rgb: img.data,
                });
            }
            frames
        };
        let now = Instant::now();
        Ok(Self {
            camera: camera.to_owned(),
            width,
            height,
            frames,
            period,
            looping: cfg.looping,
            max_frames: cfg.max_frames,
            faults: cfg.faults.iter().cloned().map(|f| (f, false)).collect(),
            index: 0,
            started: None,
            base: now,
            base_index: 0,
            streaming: false,
            stall_until: None,
            down_until: None,
            burst_left: 0,
            reopen_after_panic: false,
            pending_superseded: 0,
        })
    }

    /// Number of distinct stored frames.
    pub fn len(&self) -> usize {
        self.frames.len()
    }

    pub fn is_empty(&self) -> bool {
        self.frames.is_empty()
    }

    fn error(&self, kind: CaptureErrorKind) -> CaptureError {
        CaptureError::new(&self.camera, kind)
    }

    /// The first not-yet-fired fault due now (by frame index or elapsed time).
    fn due_fault(&mut self, now: Instant) -> Option<FaultKind> {
        let elapsed = self.started.map(|s| now - s).unwrap_or_default();
        let index = self.index;
        for (f, fired) in &mut self.faults {
            if *fired {
                continue;
            }
            let due = match (f.at_frame, f.at_ms) {
                (Some(i), _) => index >= i,
                (_, Some(ms)) => elapsed >= Duration::from_millis(ms),
                _ => false,
            };
            if due {
                *fired = true;
                return Some(f.kind.clone());
            }
        }
        None
    }

    fn stamp(&self, now: Instant) -> FrameMeta {
        let (mono, real) = crate::frame::now_ns();
        let device = match self.period {
            Some(p) => self.index.saturating_mul(p.as_nanos() as u64),
            None => self
                .started
                .map(|s| (now - s).as_nanos() as u64)
                .unwrap_or(0),
        };
        FrameMeta {
            sequence: self.index,
            capture_monotonic_ns: mono,
            capture_realtime_ns: real,
            device_timestamp_ns: Some(device),
            superseded: 0,
            stream: 0, // set by the pipeline's capture thread
        }
    }

    /// Sleeps until `until` or for `timeout`, whichever is sooner; true when `until` was reached.
    fn wait_until(until: Instant, timeout: Duration) -> bool {
        let now = Instant::now();
        if until <= now {
            return true;
        }
        if until - now > timeout {
            std::thread::sleep(timeout);
            return false;
        }
        std::thread::sleep(until - now);
        true
    }
}

fn list_dir(dir: &Path) -> Result<Vec<PathBuf>, CaptureErrorKind> {
    let io = |source| CaptureErrorKind::Io {
        path: dir.to_owned(),
        source,
    };
    let mut out = Vec::new();
    for entry in std::fs::read_dir(dir).map_err(io)? {
        let p = entry.map_err(io)?.path();
        let ext = p
            .extension()
            .and_then(|e| e.to_str())
            .map(|e| e.to_ascii_lowercase());
        if matches!(ext.as_deref(), Some("png" | "jpg" | "jpeg")) {
            out.push(p);
        }
    }
    out.sort();
    Ok(out)
}

/// Replay frame bytes claimed by sources still loading them: the pipeline opens every camera
/// at once, and each must be judged against what the others are about to take too (once
/// loaded, the frames show in the kernel's figures instead).
static LOADING_REPLAY_BYTES: AtomicU64 = AtomicU64::new(0);

/// A claim on [`LOADING_REPLAY_BYTES`], given back when the source is loaded (or failed to).
#[must_use]
struct LoadingClaim(u64);

impl Drop for LoadingClaim {
    fn drop(&mut self) {
        LOADING_REPLAY_BYTES.fetch_sub(self.0, Ordering::SeqCst);
    }
}

/// `bytes` of frames (`what`) fit in the memory this process can still get, beside what the
/// other replay sources loading now claimed, with a margin for everything else: a replay that
/// does not is refused before its first allocation (an allocation that fails aborts the
/// process, whichever thread makes it). Hold the claim while loading.
fn fits_in_memory(
    field: &'static str,
    bytes: u64,
    what: &str,
) -> Result<LoadingClaim, CaptureErrorKind> {
    let others = LOADING_REPLAY_BYTES.fetch_add(bytes, Ordering::SeqCst);
    let claim = LoadingClaim(bytes);
    let Some(headroom) = memory_headroom() else {
        return Ok(claim);
    };
    // Three quarters: the workers, the publisher and the page cache need the rest.
    let usable = (headroom / 4 * 3).saturating_sub(others);
    if bytes > usable {
        let loading = if others > 0 {
            format!(
                ", less the {} MiB other replay cameras are loading",
                others >> 20
            )
        } else {
            String::new()
        };
        return Err(CaptureErrorKind::Config {
            field,
            reason: format!(
                "{what}: {} MiB of frames to hold in memory, more than the {} MiB this process can use now (3/4 of the {} MiB it can still get: MemAvailable, its cgroup's memory limit or its address-space limit{loading}); replay fewer frames",
                bytes >> 20,
                usable >> 20,
                headroom >> 20
            ),
        });
    }
    Ok(claim)
}

/// The bytes this process can still allocate: the least of the system's `MemAvailable`, what
/// its cgroup's memory limit leaves (a container's or a service's `MemoryMax=`), and what its
/// address-space limit (`ulimit -v`) leaves. `None` when none is known. Read from `/proc` and
/// `/sys/fs/cgroup`, as the kernel reports them.
fn memory_headroom() -> Option<u64> {
    let proc_field = |file: &str, key: &str, nth: usize| -> Option<String> {
        let text = std::fs::read_to_string(file).ok()?;
        let line = text.lines().find(|l| l.starts_with(key))?;
        line[key.len()..]
            .split_whitespace()
            .nth(nth)
            .map(str::to_owned)
    };
    let kib = |file, key| -> Option<u64> {
        proc_field(file, key, 0)?
            .parse::<u64>()
            .ok()
            .map(|k| k.saturating_mul(1024))
    };
    let available = kib("/proc/meminfo", "MemAvailable:");
    // "Max address space   <soft>   <hard>   bytes"; "unlimited" parses as no limit.
    let address_space_left = proc_field("/proc/self/limits", "Max address space", 0)
        .and_then(|soft| soft.parse::<u64>().ok())
        .map(|limit| limit.saturating_sub(kib("/proc/self/status", "VmSize:").unwrap_or(0)));
    [available, address_space_left, cgroup_headroom()]
        .into_iter()
        .flatten()
        .min()
}

/// What this process's memory cgroup leaves under its limit: the limit less what it holds,
/// its page cache counted free (the kernel reclaims it first). v2 (`memory.max`,
/// `memory.current`, `file` in `memory.stat`) or v1 (`memory.limit_in_bytes`,
/// `memory.usage_in_bytes`, `cache`); the group's own folder, or the mount's root inside a
/// container that sees only its own. `None` without a limit ("max", or v1's huge number).
fn cgroup_headroom() -> Option<u64> {
    let groups = std::fs::read_to_string("/proc/self/cgroup").ok()?;
    groups.lines().find_map(|line| {
        let mut parts = line.splitn(3, ':');
        let (_, controllers, path) = (parts.next()?, parts.next()?, parts.next()?);
        let (mount, limit, usage, cache) = if controllers.is_empty() {
            ("/sys/fs/cgroup", "memory.max", "memory.current", "file")
        } else if controllers.split(',').any(|c| c == "memory") {
            (
                "/sys/fs/cgroup/memory",
                "memory.limit_in_bytes",
                "memory.usage_in_bytes",
                "cache",
            )
        } else {
            return None;
        };
        [format!("{mount}{path}"), mount.to_string()]
            .iter()
            .find_map(|dir| {
                let number = |file: &str| -> Option<u64> {
                    std::fs::read_to_string(format!("{dir}/{file}"))
                        .ok()?
                        .trim()
                        .parse()
                        .ok()
                };
                let (limit, usage) = (number(limit)?, number(usage)?);
                // v1 says "no limit" with a number near 2^63.
                if limit >= 1 << 60 {
                    return None;
                }
                let stat = std::fs::read_to_string(format!("{dir}/memory.stat")).ok();
                let cached = stat
                    .as_deref()
                    .and_then(|t| {
                        t.lines().find_map(|l| {
                            l.strip_prefix(cache)?
                                .strip_prefix(' ')?
                                .trim()
                                .parse::<u64>()
                                .ok()
                        })
                    })
                    .unwrap_or(0);
                Some(limit.saturating_sub(usage.saturating_sub(cached)))
            })
    })
}

/// Reads a raw capture frame by frame into one buffer each, so that it never takes twice its
/// size in memory (a whole-file buffer beside the frames cut from it), up to the
/// [`MAX_RAW_FILE`](crate::frame::MAX_RAW_FILE) it may have.
fn load_raw(path: &Path, width: usize, height: usize) -> Result<Vec<Frame>, CaptureErrorKind> {
    use std::io::Read;
    let io = |source| CaptureErrorKind::Io {
        path: path.to_owned(),
        source,
    };
    let max = crate::frame::MAX_RAW_FILE;
    let (file, len) = crate::frame::open_input(path, max).map_err(io)?;
    let size = width * height * 3;
    if len == 0 {
        return Err(CaptureErrorKind::Config {
            field: "raw",
            reason: format!("{} is empty", path.display()),
        });
    }
    let not_whole = |bytes: u64| {
        CaptureErrorKind::Config {
        field: "raw",
        reason: format!(
            "{} is {bytes} bytes, not a whole number of {width}x{height} RGB8 frames ({size} bytes each)",
            path.display(),
        ),
    }
    };
    if len % size as u64 != 0 {
        return Err(not_whole(len));
    }
    let _claim = fits_in_memory(
        "raw",
        len,
        &format!("{} ({} frames)", path.display(), len / size as u64),
    )?;
    let count = (len / size as u64) as usize;
    let mut frames = Vec::with_capacity(count);
    // `take`: a file that grows while it is read still stops at the length checked.
    let mut reader = std::io::BufReader::new(file).take(len);
    for _ in 0..count {
        let mut rgb = vec![0u8; size];
        reader.read_exact(&mut rgb).map_err(|e| {
            if e.kind() == std::io::ErrorKind::UnexpectedEof {
                // Shrunk while it was read: what it holds is not what was checked.
                io(std::io::Error::new(
                    e.kind(),
                    format!("shrank below the {len} bytes it had while being read"),
                ))
            } else {
                io(e)
            }
        })?;
        frames.push(Frame { width, height, rgb });
    }
    Ok(frames)
}

impl FrameSource for ReplaySource {
    fn start(&mut self) -> Result<(), CaptureError> {
        if let Some(until) = self.down_until {
            let now = Instant::now();
            if now < until {
                return Err(self.error(CaptureErrorKind::Unavailable {
                    reason: format!(
                        "replay camera unplugged for another {} ms",
                        (until - now).as_millis()
                    ),
                }));
            }
            self.down_until = None;
        }
        let now = Instant::now();
        self.started.get_or_insert(now);
        self.base = now;
        self.base_index = self.index;
        self.streaming = true;
        Ok(())
    }

    fn next_frame(
        &mut self,
        timeout: Duration,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        if !self.streaming {
            return Err(self.error(CaptureErrorKind::DeviceLost {
                reason: "not streaming (start not called)".into(),
            }));
        }
        if self.max_frames.is_some_and(|m| self.index >= m)
            || (!self.looping && self.index >= self.frames.len() as u64)
        {
            std::thread::sleep(timeout.min(Duration::from_millis(1)));
            return Err(self.error(CaptureErrorKind::EndOfStream));
        }
        if let Some(until) = self.stall_until {
            if !Self::wait_until(until, timeout) {
                return Ok(None);
            }
            self.stall_until = None;
            // A stalled camera resumes with a fresh schedule rather than a burst of late frames.
            self.base = Instant::now();
            self.base_index = self.index;
        }
        let now = Instant::now();
        match self.due_fault(now) {
            Some(FaultKind::Stall { duration_ms }) => {
                self.stall_until = Some(now + Duration::from_millis(duration_ms));
                return Ok(None);
            }
            Some(FaultKind::Disconnect { down_for_ms }) => {
                self.streaming = false;
                self.down_until = Some(now + Duration::from_millis(down_for_ms));
                return Err(self.error(CaptureErrorKind::DeviceLost {
                    reason: format!("injected disconnect at frame {}", self.index),
                }));
            }
            Some(FaultKind::Burst { count }) => self.burst_left += count,
            Some(FaultKind::Backlog { frames }) => {
                // Frames index .. index + frames were received and are skipped; the schedule
                // moves with them, so the newest is due now. A finite replay skips no further
                // than its last frame.
                let mut last = self.max_frames.unwrap_or(u64::MAX);
                if !self.looping {
                    last = last.min(self.frames.len() as u64);
                }
                let skip = (frames as u64).min(last.saturating_sub(self.index + 1));
                self.index += skip;
                self.base_index += skip;
                self.pending_superseded += skip as u32;
            }
            Some(FaultKind::Panic { reopen }) => {
                self.reopen_after_panic = reopen;
                panic!(
                    "injected panic in camera {} at frame {}",
                    self.camera, self.index
                )
            }
            Some(kind) => return self.emit_faulty(kind, now, into),
            None => {}
        }
        if self.burst_left > 0 {
            self.burst_left -= 1;
            if self.burst_left == 0 {
                // The pace resumes from the burst's last frame: the schedule counted the
                // burst's frames as due, which left a stall of as many periods after it.
                self.base = Instant::now();
                self.base_index = self.index;
            }
        } else if let Some(p) = self.period {
            let due = self.base
                + Duration::from_nanos(
                    (p.as_nanos() as u64).saturating_mul(self.index - self.base_index),
                );
            let now = Instant::now();
            if now > due + p {
                // Fell behind by more than a frame (slow consumer): re-anchor, like a live
                // camera that simply keeps producing.
                self.base = now;
                self.base_index = self.index;
            } else if !Self::wait_until(due, timeout) {
                return Ok(None);
            }
        }
        let now = Instant::now();
        let meta = FrameMeta {
            superseded: std::mem::take(&mut self.pending_superseded),
            ..self.stamp(now)
        };
        let f = &self.frames[(self.index % self.frames.len() as u64) as usize];
        into.prepare(f.width, f.height).copy_from_slice(&f.rgb);
        into.meta = meta;
        self.index += 1;
        Ok(Some(meta))
    }

    fn stop(&mut self) -> Result<(), CaptureError> {
        self.streaming = false;
        Ok(())
    }

    /// Its only panic is the injected one, raised before any state but the fault's own mark
    /// changes: reopened from its config it would start over and panic again at the same
    /// frame, for ever (`--once` never ended).
    fn survives_panic(&self) -> bool {
        !self.reopen_after_panic
    }
}

impl ReplaySource {
    fn emit_faulty(
        &mut self,
        kind: FaultKind,
        now: Instant,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        let meta = FrameMeta {
            superseded: std::mem::take(&mut self.pending_superseded),
            ..self.stamp(now)
        };
        let at = self.index;
        self.index += 1;
        match kind {
            FaultKind::Corrupt {} => Err(self
                .error(CaptureErrorKind::Corrupt {
                    reason: format!("injected corrupt frame {at}"),
                })
                .with_superseded(meta.superseded)),
            FaultKind::Truncated {} => {
                let f = &self.frames[(at % self.frames.len() as u64) as usize];
                let d = into.prepare(f.width, f.height);
                d.copy_from_slice(&f.rgb);
                let half = d.len() / 2;
                into.data.truncate(half);
                into.meta = meta;
                Ok(Some(meta))
            }
            FaultKind::WrongSize { width, height } => {
                into.prepare(width, height).fill(128);
                into.meta = meta;
                Ok(Some(meta))
            }
            _ => unreachable!("only frame faults reach emit_faulty"),
        }
    }

    /// The configured camera size (frames are checked against it by the pipeline).
    pub fn size(&self) -> (usize, usize) {
        (self.width, self.height)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn fixtures() -> PathBuf {
        PathBuf::from(concat!(env!("CARGO_MANIFEST_DIR"), "/fixtures/replay"))
    }

    fn raw_file(w: usize, h: usize, n: usize) -> tempfile::NamedTempFile {
        let f = tempfile::NamedTempFile::new().unwrap();
        let bytes: Vec<u8> = (0..w * h * 3 * n)
            .map(|i| (i / (w * h * 3)) as u8)
            .collect();
        std::fs::write(f.path(), bytes).unwrap();
        f
    }

    fn cfg_raw(path: &Path) -> ReplayConfig {
        ReplayConfig {
            raw: Some(path.to_owned()),
            ..Default::default()
        }
    }

    #[test]
    fn a_folder_of_images_is_decoded_in_name_order() {
        let cfg = ReplayConfig {
            dir: Some(fixtures()),
            looping: false,
            ..Default::default()
        };
        let mut s = ReplaySource::open("c", 640, 480, &cfg).unwrap();
        assert_eq!(s.len(), 12); // weed0N.jpg + weed0N_rumex.png
        s.start().unwrap();
        let mut names: Vec<PathBuf> = std::fs::read_dir(fixtures())
            .unwrap()
            .flatten()
            .map(|e| e.path())
            .filter(|p| p.extension().is_some_and(|x| x == "jpg" || x == "png"))
            .collect();
        names.sort();
        assert_eq!(names.len(), 12);
        let mut b = FrameBuf::new(640, 480);
        for (i, name) in names.iter().enumerate() {
            let m = s
                .next_frame(Duration::from_secs(1), &mut b)
                .unwrap()
                .unwrap();
            let want = crate::frame::load_rgb(name).unwrap();
            assert_eq!(b.data, want.data, "frame {i} is not {}", name.display());
            assert_eq!(m.sequence, i as u64);
        }
    }

    #[test]
    fn path_means_a_folder_an_image_or_a_raw_capture_by_what_it_is() {
        let open = |p: PathBuf, w, h| {
            let cfg = ReplayConfig {
                path: Some(p),
                ..Default::default()
            };
            ReplaySource::open("c", w, h, &cfg).unwrap().len()
        };
        assert_eq!(open(fixtures(), 640, 480), 12);
        assert_eq!(open(fixtures().join("weed03.jpg"), 640, 480), 1);
        let dir = tempfile::tempdir().unwrap();
        let raw = dir.path().join("cap.rgb");
        std::fs::write(&raw, vec![7u8; 4 * 2 * 3 * 5]).unwrap();
        assert_eq!(open(raw, 4, 2), 5);
    }

    #[test]
    fn a_raw_capture_plays_its_frames_once_then_ends() {
        let f = raw_file(4, 2, 3);
        let mut cfg = cfg_raw(f.path());
        cfg.looping = false;
        let mut s = ReplaySource::open("c", 4, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(4, 2);
        for i in 0..3u8 {
            s.next_frame(Duration::from_secs(1), &mut b)
                .unwrap()
                .unwrap();
            assert!(b.data.iter().all(|&v| v == i));
        }
        let e = s.next_frame(Duration::from_millis(1), &mut b).unwrap_err();
        assert!(matches!(e.kind, CaptureErrorKind::EndOfStream));
    }

    #[test]
    fn a_burst_is_followed_by_the_next_frame_one_period_later_not_by_a_stall() {
        let f = raw_file(4, 2, 3);
        let mut cfg = cfg_raw(f.path());
        cfg.fps = Some(20.0);
        cfg.faults = vec![Fault {
            at_frame: Some(2),
            at_ms: None,
            kind: FaultKind::Burst { count: 20 },
        }];
        let mut s = ReplaySource::open("c", 4, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(4, 2);
        let mut next = || {
            s.next_frame(Duration::from_secs(5), &mut b)
                .unwrap()
                .unwrap();
            Instant::now()
        };
        // Frames 0 and 1 paced, 2..=21 the burst.
        for _ in 0..21 {
            next();
        }
        // The burst's 20 frames were counted due at 50 ms each: the frame after them came
        // 20 periods (1 s) later before. One period now (with room for a loaded host).
        let last_of_burst = next();
        let gap = next() - last_of_burst;
        assert!(gap < Duration::from_millis(500), "{gap:?}");
    }

    #[test]
    fn an_injected_panic_fires_once_and_the_source_goes_on_from_that_frame() {
        let f = raw_file(4, 2, 3);
        let mut cfg = cfg_raw(f.path());
        cfg.looping = false;
        cfg.faults = vec![Fault {
            at_frame: Some(1),
            at_ms: None,
            kind: FaultKind::Panic { reopen: false },
        }];
        let mut s = ReplaySource::open("c", 4, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(4, 2);
        s.next_frame(Duration::from_secs(1), &mut b)
            .unwrap()
            .unwrap();
        let panicked = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| {
            let _ = s.next_frame(Duration::from_secs(1), &mut b);
        }));
        assert!(panicked.is_err());
        // What the capture thread then does: stop and start the same source.
        assert!(s.survives_panic());
        s.stop().unwrap();
        s.start().unwrap();
        for i in 1..3u8 {
            s.next_frame(Duration::from_secs(1), &mut b)
                .unwrap()
                .unwrap();
            assert!(b.data.iter().all(|&v| v == i));
        }
        let e = s.next_frame(Duration::from_millis(1), &mut b).unwrap_err();
        assert!(matches!(e.kind, CaptureErrorKind::EndOfStream));
    }

    #[test]
    fn a_raw_file_that_is_not_whole_frames_is_refused_with_its_size() {
        let f = raw_file(4, 2, 3);
        let e = ReplaySource::open("cam7", 5, 2, &cfg_raw(f.path()))
            .err()
            .unwrap();
        assert_eq!(e.camera, "cam7");
        let msg = e.kind.to_string();
        assert!(msg.contains("72 bytes") && msg.contains("5x2"), "{msg}");
        // An empty one is said to be empty, not "0 bytes, not a whole number of frames".
        let empty = tempfile::NamedTempFile::new().unwrap();
        let e = ReplaySource::open("cam7", 4, 2, &cfg_raw(empty.path()))
            .err()
            .unwrap();
        assert!(e.kind.to_string().ends_with(" is empty"), "{}", e.kind);
    }

    #[test]
    fn rates_and_fault_sizes_that_cannot_be_made_are_refused_naming_the_field() {
        let refused = |cfg: &ReplayConfig, field: &str| {
            let e = ReplaySource::open("c", 4, 2, cfg).map(|_| ()).unwrap_err();
            let msg = e.kind.to_string();
            assert!(
                matches!(&e.kind, CaptureErrorKind::Config { field: f, .. } if *f == field),
                "{msg}"
            );
            msg
        };
        let f = raw_file(4, 2, 1);
        for fps in [1e-300, -1.0, f64::NAN, f64::INFINITY, 1e9] {
            let mut cfg = cfg_raw(f.path());
            cfg.fps = Some(fps);
            let msg = refused(&cfg, "fps");
            assert!(msg.contains("[0.001, 10000]"), "{msg}");
        }
        for (w, h) in [(100_000_000, 100_000), (0, 2), (2, 20_000)] {
            let mut cfg = cfg_raw(f.path());
            cfg.faults = vec![Fault {
                at_frame: Some(1),
                at_ms: None,
                kind: FaultKind::WrongSize {
                    width: w,
                    height: h,
                },
            }];
            let msg = refused(&cfg, "faults");
            assert!(msg.contains(&format!("wrong-size {w}x{h}")), "{msg}");
        }
        let mut cfg = cfg_raw(f.path());
        cfg.max_frames = Some(0);
        assert!(refused(&cfg, "max-frames").contains("before its first frame"));
    }

    #[test]
    fn a_config_with_two_sources_or_a_triggerless_fault_is_refused() {
        let mut cfg = ReplayConfig {
            dir: Some(fixtures()),
            raw: Some("x".into()),
            ..Default::default()
        };
        assert!(ReplaySource::open("c", 1, 1, &cfg).is_err());
        cfg.raw = None;
        cfg.faults = vec![Fault {
            at_frame: None,
            at_ms: None,
            kind: FaultKind::Corrupt {},
        }];
        let e = ReplaySource::open("c", 1, 1, &cfg).err().unwrap();
        assert!(e.kind.to_string().contains("at-frame"));
    }

    #[test]
    fn faults_parse_from_toml() {
        let c: ReplayConfig = toml::from_str(
            r#"
            raw = "x.rgb"
            fps = 30
            loop = false
            faults = [
              { at-frame = 3, kind = "stall", duration-ms = 200 },
              { at-ms = 500, kind = "disconnect", down-for-ms = 300 },
              { at-frame = 7, kind = "corrupt" },
              { at-frame = 8, kind = "truncated" },
              { at-frame = 9, kind = "wrong-size", width = 2, height = 2 },
              { at-frame = 10, kind = "burst", count = 5 },
              { at-frame = 11, kind = "backlog", frames = 3 },
            ]
            "#,
        )
        .unwrap();
        assert_eq!(c.faults.len(), 7);
        assert_eq!(c.faults[6].kind, FaultKind::Backlog { frames: 3 });
        assert_eq!(c.faults[1].kind, FaultKind::Disconnect { down_for_ms: 300 });
        assert!(!c.looping);
        assert!(toml::from_str::<ReplayConfig>(
            "raw = \"x\"\nfaults = [{ at-frame = 1, kind = \"melt\" }]"
        )
        .is_err());
        let typo = "raw = \"x\"\nfaults = [{ at-frame = 1, kind = \"stall\", duration-msec = 5 }]";
        assert!(toml::from_str::<ReplayConfig>(typo).is_err());
        let typo = "raw = \"x\"\nfaults = [{ at-frames = 1, kind = \"corrupt\" }]";
        assert!(toml::from_str::<ReplayConfig>(typo).is_err());
    }

    #[test]
    fn frame_faults_show_up_as_errors_or_malformed_frames() {
        let f = raw_file(4, 2, 2);
        let mut cfg = cfg_raw(f.path());
        cfg.faults = vec![
            Fault {
                at_frame: Some(1),
                at_ms: None,
                kind: FaultKind::Corrupt {},
            },
            Fault {
                at_frame: Some(2),
                at_ms: None,
                kind: FaultKind::Truncated {},
            },
            Fault {
                at_frame: Some(3),
                at_ms: None,
                kind: FaultKind::WrongSize {
                    width: 3,
                    height: 3,
                },
            },
        ];
        let mut s = ReplaySource::open("c", 4, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(4, 2);
        let t = Duration::from_secs(1);
        assert!(s.next_frame(t, &mut b).unwrap().is_some());
        assert!(b.is_well_formed());
        let e = s.next_frame(t, &mut b).unwrap_err();
        assert_eq!(
            e.kind.drop_reason(),
            Some(super::super::DropReason::Corrupt)
        );
        s.next_frame(t, &mut b).unwrap().unwrap();
        assert!(!b.is_well_formed() && b.data.len() == 12);
        s.next_frame(t, &mut b).unwrap().unwrap();
        assert_eq!((b.width, b.height, b.data.len()), (3, 3, 27));
        let m = s.next_frame(t, &mut b).unwrap().unwrap();
        assert!(b.is_well_formed());
        assert_eq!(m.sequence, 4);
    }

    /// Cameras are opened at once: each is judged with what the others are loading, which
    /// the kernel's figures do not show yet. Two loads of 0.6 of what may be used: the first
    /// fits, the second not while the first loads, and again once it is done.
    #[test]
    fn replays_loading_at_once_are_judged_together_against_the_memory_left() {
        let Some(headroom) = memory_headroom() else {
            panic!("no memory figures in /proc on Linux");
        };
        let share = headroom / 4 * 3 / 10 * 6;
        let first = fits_in_memory("raw", share, "a").expect("0.6 of the usable memory fits");
        let e = fits_in_memory("raw", share, "b")
            .err()
            .expect("1.2 of it does not");
        let msg = e.to_string();
        assert!(msg.contains("other replay cameras are loading"), "{msg}");
        drop(first);
        assert_eq!(LOADING_REPLAY_BYTES.load(Ordering::SeqCst), 0);
        drop(fits_in_memory("raw", share, "b").expect("fits once the first is loaded"));
    }

    #[test]
    fn faults_that_cannot_be_made_are_refused_at_open_naming_the_fault() {
        let f = raw_file(2, 2, 1);
        let open_with = |at_frame, at_ms, kind| {
            let mut cfg = cfg_raw(f.path());
            cfg.faults = vec![
                Fault {
                    at_frame: Some(0),
                    at_ms: None,
                    kind: FaultKind::Corrupt {},
                },
                Fault {
                    at_frame,
                    at_ms,
                    kind,
                },
            ];
            ReplaySource::open("c", 2, 2, &cfg)
                .err()
                .map(|e| crate::error_with_causes(&e))
        };
        let stall = |ms| FaultKind::Stall { duration_ms: ms };
        let cases = [
            (
                None,
                None,
                stall(10),
                "fault #1 needs exactly one of `at-frame` or `at-ms`",
            ),
            (Some(1), Some(1), stall(10), "fault #1 needs exactly one of"),
            (
                Some(1),
                None,
                stall(600_001),
                "fault #1: 600001 ms is more than the 600000",
            ),
            (
                Some(1),
                None,
                FaultKind::Disconnect {
                    down_for_ms: u64::MAX,
                },
                "(10 minutes) a stall or an unplugging may last",
            ),
            (
                Some(1),
                None,
                FaultKind::WrongSize {
                    width: 0,
                    height: 2,
                },
                "fault #1: wrong-size 0x2: each side must be",
            ),
        ];
        for (at_frame, at_ms, kind, says) in cases {
            let e = open_with(at_frame, at_ms, kind.clone())
                .unwrap_or_else(|| panic!("{kind:?} opened"));
            assert!(e.contains(says) && e.contains("faults"), "{kind:?}: {e}");
        }
        // The longest allowed, and an instant reconnect, open.
        assert_eq!(open_with(Some(1), None, stall(600_000)), None);
        let instant = FaultKind::Disconnect { down_for_ms: 0 };
        assert_eq!(open_with(Some(1), None, instant), None);
    }

    #[test]
    fn a_disconnected_replay_camera_refuses_to_start_until_its_down_time_is_over() {
        let f = raw_file(2, 2, 1);
        let mut cfg = cfg_raw(f.path());
        cfg.faults = vec![Fault {
            at_frame: Some(1),
            at_ms: None,
            // Long enough that a loaded machine cannot use it all up before the refused start.
            kind: FaultKind::Disconnect { down_for_ms: 500 },
        }];
        let mut s = ReplaySource::open("c", 2, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(2, 2);
        let t = Duration::from_secs(1);
        s.next_frame(t, &mut b).unwrap().unwrap();
        let e = s.next_frame(t, &mut b).unwrap_err();
        assert!(e.kind.is_device_lost());
        s.stop().unwrap();
        let e = s.start().unwrap_err();
        assert!(matches!(e.kind, CaptureErrorKind::Unavailable { .. }));
        std::thread::sleep(Duration::from_millis(600));
        s.start().unwrap();
        let m = s.next_frame(t, &mut b).unwrap().unwrap();
        assert_eq!(m.sequence, 1);
    }

    #[test]
    fn a_stall_returns_timeouts_and_then_frames_again() {
        let f = raw_file(2, 2, 1);
        let mut cfg = cfg_raw(f.path());
        cfg.faults = vec![Fault {
            at_frame: Some(0),
            at_ms: None,
            // 60 polls of 5 ms: one preemption of a loaded machine cannot swallow them all.
            kind: FaultKind::Stall { duration_ms: 300 },
        }];
        let mut s = ReplaySource::open("c", 2, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(2, 2);
        let mut timeouts = 0;
        while s
            .next_frame(Duration::from_millis(5), &mut b)
            .unwrap()
            .is_none()
        {
            timeouts += 1;
        }
        assert!(timeouts >= 2, "{timeouts}");
    }

    #[test]
    fn paced_replay_stamps_synthetic_device_times_at_the_frame_period() {
        let f = raw_file(2, 2, 1);
        let mut cfg = cfg_raw(f.path());
        cfg.fps = Some(1000.0);
        let mut s = ReplaySource::open("c", 2, 2, &cfg).unwrap();
        s.start().unwrap();
        let mut b = FrameBuf::new(2, 2);
        let mut last = None;
        for i in 0..5u64 {
            let m = loop {
                if let Some(m) = s.next_frame(Duration::from_millis(5), &mut b).unwrap() {
                    break m;
                }
            };
            assert_eq!(m.device_timestamp_ns, Some(i * 1_000_000));
            if let Some(l) = last {
                assert!(m.capture_monotonic_ns >= l);
            }
            last = Some(m.capture_monotonic_ns);
        }
    }
}

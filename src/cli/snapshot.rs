//! `grassd snapshot`: saves frames of a running daemon's cameras for labelling, the first step
//! of fitting a model to a mower's cameras (issue 7): snapshot → paint a `grass_mask.png`
//! beside each frame → `grassd calibrate` (or `grassd train`).
//!
//! It subscribes to `<prefix>/<camera>/frame`, which the daemon publishes only with
//! `[publish] frames = true`, and every `--every` seconds writes the newest frame of each
//! camera as `<out>/<camera>-<capture ms>/rgb.png`: the frame-folder layout that `train`,
//! `eval` and `calibrate` read. Frames spread in time cover more of the places and light the
//! mower sees than consecutive ones, which are near-duplicates; the calibration study in the
//! README says 10-20 varied frames per camera. It never overwrites a folder (labels may be
//! in it already: a frame saved before is skipped) and checks each frame's header against its
//! payload before writing it. A camera that sends nothing for `--wait` seconds ends the run
//! with an error; what was saved is said either way.
//!
//! It polls every [`POLL`] (grassd publishes no wake-up events); SIGINT and SIGTERM stop it
//! after the frame being written, with the summary printed (a further signal a second or more
//! later ends it at once).

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::time::{Duration, Instant};

use anyhow::Context;
use iceoryx2::prelude::ipc;

use crate::cli::BadInput;
use crate::frame::{save_rgb_png, RgbImage};
use crate::msg::{self, pixel_format, FrameHeader};
use crate::publish::subscribe::{self, FrameSubscription};

/// Poll period of the receive loop: a frame service delivers at most 60 frames a second.
const POLL: Duration = Duration::from_millis(5);

#[derive(Debug, clap::Args)]
pub struct SnapshotArgs {
    /// Folder to write the frame folders into (created if missing).
    #[arg(long)]
    pub out: PathBuf,
    /// Camera ids, comma-separated (default: every camera whose `<prefix>/<camera>/mask`
    /// service exists).
    #[arg(long, value_delimiter = ',')]
    pub cameras: Vec<String>,
    /// Frames to save per camera.
    #[arg(long, default_value_t = 10)]
    pub count: u64,
    /// Seconds between two saved frames of one camera.
    #[arg(long, default_value_t = 2.0)]
    pub every: f64,
    /// Seconds to wait for the cameras and their first frames, and the longest a camera may
    /// then send nothing, before giving up.
    #[arg(long, default_value_t = 10.0)]
    pub wait: f64,
    /// Service prefix (the daemon's `publish.service-prefix`).
    #[arg(long, default_value = msg::service::DEFAULT_PREFIX)]
    pub prefix: String,
}

/// One camera's newest frame, copied out of shared memory.
struct Frame {
    header: FrameHeader,
    bytes: Vec<u8>,
}

/// The image of a frame sample, its header checked against its payload; the error names the
/// camera and the field.
fn frame_image(camera: &str, h: &FrameHeader, payload: &[u8]) -> Result<RgbImage, String> {
    let at = format!("camera {camera:?}, frame {}", h.header.sequence);
    if h.header.version != msg::FORMAT_VERSION {
        return Err(format!(
            "{at}: message format version {} (this grassd reads {})",
            h.header.version,
            msg::FORMAT_VERSION
        ));
    }
    // Saved under the camera whose service it came on: a frame that says it is another's
    // would land in the wrong camera's folder.
    let named = msg::decode_camera_id(&h.camera_id);
    if named != camera {
        return Err(format!("{at}: the frame's header names camera {named:?}"));
    }
    if h.format != pixel_format::RGB8 {
        return Err(format!(
            "{at}: pixel format {} (only RGB8 = {} is known)",
            h.format,
            pixel_format::RGB8
        ));
    }
    let (w, ht, stride) = (h.width as usize, h.height as usize, h.stride as usize);
    if w == 0 || ht == 0 {
        return Err(format!("{at}: size {w}x{ht}"));
    }
    if stride < w * 3 {
        return Err(format!(
            "{at}: stride {stride} bytes is less than width {w} x 3"
        ));
    }
    let need = stride
        .checked_mul(ht)
        .ok_or_else(|| format!("{at}: size overflows"))?;
    if payload.len() < need {
        return Err(format!(
            "{at}: {} bytes for height {ht} x stride {stride} = {need}",
            payload.len()
        ));
    }
    let data: Vec<u8> = payload[..need]
        .chunks_exact(stride)
        .flat_map(|row| &row[..w * 3])
        .copied()
        .collect();
    RgbImage::from_raw(w, ht, data).map_err(|e| format!("{at}: {e}"))
}

/// Writes `image` as `<out>/<camera>-<capture ms>/rgb.png`. A folder that holds that file is
/// this frame, saved before (it may hold labels by now): left alone, `None`. A folder without
/// it is a save a stop cut short (the file is written whole or not at all), so it is written.
fn save(
    out: &Path,
    camera: &str,
    h: &FrameHeader,
    image: &RgbImage,
) -> anyhow::Result<Option<PathBuf>> {
    let dir = out.join(format!(
        "{camera}-{}",
        h.header.capture_realtime_ns / 1_000_000
    ));
    match std::fs::create_dir(&dir) {
        Ok(()) => {}
        Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists && dir.is_dir() => {
            if dir.join("rgb.png").exists() {
                return Ok(None);
            }
        }
        Err(e) => return Err(anyhow::Error::new(e).context(format!("creating {}", dir.display()))),
    }
    let path = dir.join("rgb.png");
    save_rgb_png(&path, image).with_context(|| format!("writing {}", path.display()))?;
    Ok(Some(path))
}

pub fn run(args: SnapshotArgs) -> anyhow::Result<()> {
    crate::publish::validate_prefix(&args.prefix)
        .map_err(|e| BadInput(format!("--prefix: {e}")))?;
    if let Some(id) = args.cameras.iter().find(|id| !msg::is_valid_camera_id(id)) {
        return Err(BadInput(format!(
            "--cameras: {id:?} is not a camera id (1..={} characters of [A-Za-z0-9_-])",
            msg::CAMERA_ID_LEN
        ))
        .into());
    }
    if args.count == 0 {
        return Err(BadInput("--count must be at least 1".into()).into());
    }
    let every = if args.every == 0.0 {
        Duration::ZERO
    } else if args.every > 0.0 {
        crate::cli::seconds_flag("--every", args.every)?
    } else {
        return Err(BadInput(format!("--every {}: must be 0 or more seconds", args.every)).into());
    };
    let wait = crate::cli::seconds_flag("--wait", args.wait)?;
    if args.out.exists() && !args.out.is_dir() {
        return Err(BadInput(format!("--out {}: not a folder", args.out.display())).into());
    }
    std::fs::create_dir_all(&args.out)
        .with_context(|| format!("creating --out {}", args.out.display()))?;

    let stop = crate::daemon::signals::Shutdown::install()
        .context("installing the SIGINT/SIGTERM handler")?;
    let node = subscribe::node::<ipc::Service>(&format!("{}-snapshot", args.prefix))
        .context("starting the snapshot's iceoryx2 node")?;

    let start = Instant::now();
    let mut cameras: Vec<String> = Vec::new();
    for c in &args.cameras {
        if !cameras.contains(c) {
            cameras.push(c.clone());
        }
    }
    while cameras.is_empty() {
        cameras = subscribe::discover_mask_cameras::<ipc::Service>(&args.prefix)
            .into_iter()
            .filter(|c| msg::is_valid_camera_id(c))
            .collect();
        if cameras.is_empty() {
            if start.elapsed() >= wait || stop.requested() {
                anyhow::bail!(
                    "no camera found under prefix {:?} within {:.1} s (no `{}/<camera>/mask` service): is grassd running, with this --prefix?",
                    args.prefix,
                    wait.as_secs_f64(),
                    args.prefix
                );
            }
            std::thread::sleep(Duration::from_millis(100));
        }
    }
    let mut follow: BTreeMap<String, Follow> = BTreeMap::new();
    for cam in &cameras {
        let sub = FrameSubscription::new(&msg::service::frame_in(&args.prefix, cam))?;
        follow.insert(
            cam.clone(),
            Follow {
                sub,
                saved: 0,
                last_saved: None,
                last_frame: None,
                found: None,
            },
        );
    }
    println!(
        "saving {} frames of {} every {:.1} s into {}",
        args.count,
        cameras.join(", "),
        every.as_secs_f64(),
        args.out.display()
    );
    let run = Run {
        args: &args,
        every,
        wait,
        start,
    };
    let result = run.follow(&node, &mut follow, &stop);
    // What was saved is said on every way out, errors included.
    let total: u64 = follow.values().map(|f| f.saved).sum();
    let short: Vec<String> = follow
        .iter()
        .filter(|(_, f)| f.saved < args.count)
        .map(|(cam, f)| format!("{cam} {} of {}", f.saved, args.count))
        .collect();
    println!(
        "saved {total} frames into {}{}; next: paint a grass_mask.png beside each rgb.png (grey: 255 grass, 0 not grass, 128 ignore), then `grassd calibrate --data {} --model MODEL --out NEW_MODEL`",
        args.out.display(),
        if short.is_empty() {
            String::new()
        } else {
            format!(" (short: {})", short.join(", "))
        },
        args.out.display()
    );
    result
}

/// One camera being saved.
struct Follow {
    sub: FrameSubscription<ipc::Service>,
    saved: u64,
    /// When the last frame was saved.
    last_saved: Option<Instant>,
    /// When the last frame arrived (saved or not).
    last_frame: Option<Instant>,
    /// When its frame service was found.
    found: Option<Instant>,
}

struct Run<'a> {
    args: &'a SnapshotArgs,
    every: Duration,
    wait: Duration,
    start: Instant,
}

impl Run<'_> {
    /// Saves frames until every camera has `--count`, a signal, or an error.
    fn follow(
        &self,
        node: &iceoryx2::prelude::Node<ipc::Service>,
        follow: &mut BTreeMap<String, Follow>,
        stop: &crate::daemon::signals::Shutdown,
    ) -> anyhow::Result<()> {
        let count = self.args.count;
        while !stop.requested() && follow.values().any(|f| f.saved < count) {
            let now = Instant::now();
            for (cam, f) in follow.iter_mut().filter(|(_, f)| f.saved < count) {
                if !f.sub.connect(node)? {
                    if now.duration_since(self.start) >= self.wait {
                        return Err(self.no_service(cam, f.sub.name()));
                    }
                    continue;
                }
                let found = *f.found.get_or_insert(now);
                let due = f
                    .last_saved
                    .is_none_or(|t| now.duration_since(t) >= self.every);
                // Drain the queue either way: what arrived since the last poll is new, and the
                // newest of it is the frame to keep.
                let mut newest: Option<Frame> = None;
                while let Some(sample) = f.sub.receive()? {
                    f.last_frame = Some(now);
                    if due {
                        newest = Some(Frame {
                            header: *sample.user_header(),
                            bytes: sample.payload().to_vec(),
                        });
                    }
                }
                let silent_since = f.last_frame.unwrap_or(found);
                if now.duration_since(silent_since) >= self.wait {
                    anyhow::bail!(
                        "camera {cam:?}: no frame on {:?} for {:.1} s{}",
                        f.sub.name(),
                        self.wait.as_secs_f64(),
                        if f.last_frame.is_some() {
                            ": did the daemon stop, or the camera (see the daemon's log)?"
                        } else {
                            " since it was found: is that camera capturing (see the daemon's log)?"
                        }
                    );
                }
                let Some(frame) = newest else { continue };
                let image =
                    frame_image(cam, &frame.header, &frame.bytes).map_err(anyhow::Error::msg)?;
                // A new subscriber first gets the service's last frame, which an earlier run may
                // have saved already: the same frame, not an error.
                let Some(path) = save(&self.args.out, cam, &frame.header, &image)? else {
                    println!(
                        "{cam}: frame {} saved before, left alone",
                        frame.header.header.sequence
                    );
                    f.last_saved = Some(now);
                    continue;
                };
                f.saved += 1;
                f.last_saved = Some(now);
                println!(
                    "{cam}: frame {} ({}x{}) -> {}",
                    frame.header.header.sequence,
                    image.width,
                    image.height,
                    path.display()
                );
            }
            std::thread::sleep(POLL);
        }
        Ok(())
    }

    /// Why `cam`'s frame service is missing: no such camera under the prefix, or the daemon
    /// does not publish frames.
    fn no_service(&self, cam: &str, service: &str) -> anyhow::Error {
        let found = subscribe::discover_mask_cameras::<ipc::Service>(&self.args.prefix);
        if found.iter().any(|c| c == cam) {
            anyhow::anyhow!(
                "camera {cam:?}: no service {service:?} within {:.1} s: the daemon publishes frames only with `[publish] frames = true` in its config",
                self.wait.as_secs_f64()
            )
        } else if found.is_empty() {
            anyhow::anyhow!(
                "camera {cam:?}: no camera at all under prefix {:?} within {:.1} s: is grassd running, with this --prefix?",
                self.args.prefix,
                self.wait.as_secs_f64()
            )
        } else {
            anyhow::anyhow!(
                "camera {cam:?}: no such camera under prefix {:?} (found: {})",
                self.args.prefix,
                found.join(", ")
            )
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::frame::load_rgb;

    fn header(width: u32, height: u32, stride: u32) -> FrameHeader {
        FrameHeader {
            width,
            height,
            stride,
            camera_id: msg::encode_camera_id("front"),
            ..FrameHeader::default()
        }
    }

    #[test]
    fn a_padded_frame_is_cut_to_its_width_and_bad_headers_name_the_field() {
        // 2x2 RGB8 with 2 bytes of row padding: stride 8.
        let payload = [1, 2, 3, 4, 5, 6, 0, 0, 7, 8, 9, 10, 11, 12, 0, 0];
        let img = frame_image("front", &header(2, 2, 8), &payload).unwrap();
        assert_eq!((img.width, img.height), (2, 2));
        assert_eq!(img.data, [1, 2, 3, 4, 5, 6, 7, 8, 9, 10, 11, 12]);
        for (h, payload_len, needle) in [
            (
                header(2, 2, 5),
                16,
                "stride 5 bytes is less than width 2 x 3",
            ),
            (header(2, 2, 8), 15, "15 bytes for height 2 x stride 8 = 16"),
            (header(0, 2, 8), 16, "size 0x2"),
            (
                FrameHeader {
                    format: 7,
                    ..header(2, 2, 8)
                },
                16,
                "pixel format 7",
            ),
            (
                FrameHeader {
                    header: msg::Header {
                        version: msg::FORMAT_VERSION + 1,
                        ..msg::Header::new()
                    },
                    ..header(2, 2, 8)
                },
                16,
                "message format version",
            ),
            (
                FrameHeader {
                    camera_id: msg::encode_camera_id("rear"),
                    ..header(2, 2, 8)
                },
                16,
                "the frame's header names camera \"rear\"",
            ),
        ] {
            let e = frame_image("front", &h, &payload[..payload_len]).unwrap_err();
            assert!(e.contains("camera \"front\"") && e.contains(needle), "{e}");
        }
    }

    #[test]
    fn an_existing_frame_folder_is_never_overwritten() {
        let dir = tempfile::tempdir().unwrap();
        let mut h = header(1, 1, 3);
        h.header.capture_realtime_ns = 1_766_000_000_123_456_789;
        let img = RgbImage::from_raw(1, 1, vec![9, 8, 7]).unwrap();
        let p = save(dir.path(), "front", &h, &img).unwrap().unwrap();
        assert_eq!(p, dir.path().join("front-1766000000123/rgb.png"));
        std::fs::write(p.with_file_name("grass_mask.png"), b"labels").unwrap();
        // The same frame again (a second run gets the service's last frame first): skipped.
        assert_eq!(
            save(dir.path(), "front", &h, &RgbImage::new(1, 1)).unwrap(),
            None
        );
        assert_eq!(load_rgb(&p).unwrap().data, [9, 8, 7]);
        assert_eq!(
            std::fs::read(p.with_file_name("grass_mask.png")).unwrap(),
            b"labels"
        );
        // A folder a stop left without its frame gets the frame.
        std::fs::remove_file(&p).unwrap();
        assert_eq!(
            save(dir.path(), "front", &h, &img).unwrap(),
            Some(p.clone())
        );
        assert_eq!(load_rgb(&p).unwrap().data, [9, 8, 7]);
    }
}

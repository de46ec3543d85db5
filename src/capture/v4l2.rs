//! V4L2 cameras (USB/UVC, CSI) through the `v4l` crate with mmap streaming (feature `v4l2`).
//!
//! This file is only the ioctl-issuing shell: every decision (format mapping, negotiated-format
//! check, control plan, buffer triage, timestamps) is a pure function in
//! [`super::v4l2_plan`], unit-tested without a device because none can exist on CI machines.
//!
//! Lifecycle: [`V4l2Source::open`] opens the node, sets the format, **reads back what the
//! driver negotiated and refuses a mismatch** ("negotiated YUYV 320x240, config requires YUYV
//! 640x480"), sets the frame rate and the exposure/gain/white-balance controls the device has.
//! `start` maps the buffers and starts streaming; `next_frame` waits for a filled buffer
//! itself, then dequeues it (the `v4l` stream re-queues the previous one, which must not
//! happen twice after a timeout; see `next_frame`); while a newer buffer is already done, it skips to
//! that, at most buffers − 1 times, and reports the skipped ones as superseded), skips and
//! reports buffers flagged as errors or
//! empty, converts into the pooled [`FrameBuf`] and uses the driver timestamp
//! (CLOCK_MONOTONIC) as `device_timestamp_ns`. An I/O error other than a timeout means the
//! device is gone (ENODEV on unplug): the node is closed and `start` reopens it.

use std::io;
use std::time::Duration;

use v4l::buffer::{Flags, Type};
use v4l::io::mmap::Stream;
use v4l::io::traits::CaptureStream;
use v4l::video::Capture;
use v4l::{Device, FourCC};

use super::convert::{convert, PixelFormat};
use super::v4l2_plan::{
    check_negotiated, classify_buffer, monotonic_stamp, parse_pixel_format, plan_controls,
    timestamp_ns, BufferVerdict, ControlInfo, Negotiated, V4l2Config,
};
use super::{CaptureError, CaptureErrorKind, FrameBuf, FrameMeta, FrameSource};

/// A V4L2 capture device (see the module docs).
pub struct V4l2Source {
    camera_id: String,
    cfg: V4l2Config,
    width: usize,
    height: usize,
    format: PixelFormat,
    stride: usize,
    device: Option<Device>,
    stream: Option<Stream<'static>>,
    /// The stream's state as `v4l` cannot tell it: whether `next` has run since `start`
    /// (buffers queued, streaming on), and whether this source holds the last buffer it
    /// dequeued (the one `next` queues back first; after a timeout it is already queued).
    streaming: bool,
    holding: bool,
    /// Buffers skipped for a newer one but not yet reported (a skip whose next dequeue
    /// failed): added to the next delivered frame's `superseded`.
    pending_superseded: u32,
}

impl V4l2Source {
    /// Opens and configures the device (see the module docs).
    ///
    /// # Errors
    /// `Config` for an unknown pixel format, `Open` when the node cannot be opened or
    /// configured, `FormatMismatch` when the driver negotiated something else.
    pub fn open(
        camera_id: &str,
        width: usize,
        height: usize,
        cfg: &V4l2Config,
    ) -> Result<Self, CaptureError> {
        let format =
            parse_pixel_format(&cfg.pixel_format).map_err(|k| CaptureError::new(camera_id, k))?;
        let mut s = Self {
            camera_id: camera_id.to_owned(),
            cfg: cfg.clone(),
            width,
            height,
            format,
            stride: 0,
            device: None,
            stream: None,
            streaming: false,
            holding: false,
            pending_superseded: 0,
        };
        s.connect().map_err(|k| CaptureError::new(camera_id, k))?;
        Ok(s)
    }

    fn open_err(&self, what: &str, e: io::Error) -> CaptureErrorKind {
        CaptureErrorKind::Open {
            device: self.cfg.device.display().to_string(),
            reason: format!("{what}: {e}"),
        }
    }

    fn connect(&mut self) -> Result<(), CaptureErrorKind> {
        let dev = Device::with_path(&self.cfg.device).map_err(|e| self.open_err("open", e))?;
        let fourcc = super::v4l2_plan::fourcc_of(self.format);
        let want = v4l::Format::new(self.width as u32, self.height as u32, FourCC::new(&fourcc));
        let got = dev
            .set_format(&want)
            .map_err(|e| self.open_err("VIDIOC_S_FMT", e))?;
        let required = Negotiated {
            fourcc,
            width: self.width as u32,
            height: self.height as u32,
            stride: 0,
            field: super::v4l2_plan::FIELD_NONE,
        };
        let negotiated = Negotiated {
            fourcc: got.fourcc.repr,
            width: got.width,
            height: got.height,
            stride: got.stride,
            field: got.field_order as u32,
        };
        check_negotiated(required, negotiated)?;
        self.stride = got.stride as usize;
        if let Some(fps) = self.cfg.fps {
            let params = v4l::video::capture::Parameters::with_fps(fps.round().max(1.0) as u32);
            match dev.set_params(&params) {
                Ok(p) => tracing::debug!(
                    camera = %self.camera_id,
                    interval = %format!("{}/{}", p.interval.numerator, p.interval.denominator),
                    "negotiated frame interval"
                ),
                Err(e) => {
                    tracing::warn!(camera = %self.camera_id, error = %e, fps, "cannot set frame rate")
                }
            }
        }
        let available: Vec<ControlInfo> = dev
            .query_controls()
            .unwrap_or_default()
            .into_iter()
            .map(|d| ControlInfo {
                id: d.id,
                name: d.name,
                minimum: d.minimum,
                maximum: d.maximum,
            })
            .collect();
        let plan = plan_controls(&self.cfg, &available);
        for key in &plan.missing {
            tracing::warn!(camera = %self.camera_id, control = key, "device has no such control; ignored");
        }
        for (key, asked, got) in &plan.clamped {
            tracing::warn!(camera = %self.camera_id, control = key, asked, clamped_to = got, "control value out of range");
        }
        for (id, value) in plan.set {
            let c = v4l::control::Control {
                id,
                value: v4l::control::Value::Integer(value),
            };
            if let Err(e) = dev.set_control(c) {
                tracing::warn!(camera = %self.camera_id, control = id, value, error = %e, "cannot set control");
            }
        }
        self.device = Some(dev);
        Ok(())
    }

    fn err(&self, kind: CaptureErrorKind) -> CaptureError {
        CaptureError::new(&self.camera_id, kind)
    }

    /// mmap buffers: at least 2, since this source holds one between frames.
    fn buffers(&self) -> u32 {
        self.cfg.buffers.unwrap_or(4).max(2)
    }

    /// Drops the stream without letting `v4l`'s `Drop` panic on a failing STREAMOFF.
    fn drop_stream(&mut self) {
        (self.streaming, self.holding) = (false, false);
        if let Some(mut s) = self.stream.take() {
            use v4l::io::traits::Stream as _;
            match s.stop() {
                Ok(()) => {}
                // Unplugged: `Stream::drop` and the buffers' own drop ignore ENODEV, so the
                // mappings are unmapped and the fd closed as usual.
                Err(e) if e.raw_os_error() == Some(libc::ENODEV) => {}
                // Any other failure would make `Stream::drop` panic: leak the mapping
                // instead (rare; the kernel frees it when the process exits).
                Err(_) => std::mem::forget(s),
            }
        }
    }
}

/// Waits up to `timeout` for the capture fd to be readable or in error: true when the next
/// dequeue will not wait (a filled buffer, or an error that dequeue reports, e.g. unplug);
/// false on a timeout. A signal does not end the wait ([`super::wait_readable`]); a failed
/// poll reads as ready, so that the dequeue after it reports the device's error.
fn readable_within(fd: std::os::raw::c_int, timeout: Duration) -> bool {
    !matches!(super::wait_readable(fd, timeout), Ok(None))
}

/// Whether a filled buffer is waiting on the capture fd right now (POLLIN, not an error or
/// an event: those must not make a good frame be skipped).
fn buffer_ready(fd: std::os::raw::c_int) -> bool {
    let mut pfd = libc::pollfd {
        fd,
        events: libc::POLLIN,
        revents: 0,
    };
    // SAFETY: one valid pollfd, count 1, no wait.
    #[allow(unsafe_code)]
    let n = unsafe { libc::poll(&mut pfd, 1, 0) };
    n > 0 && pfd.revents & libc::POLLIN != 0 && pfd.revents & (libc::POLLERR | libc::POLLNVAL) == 0
}

impl FrameSource for V4l2Source {
    fn start(&mut self) -> Result<(), CaptureError> {
        if self.device.is_none() {
            self.connect().map_err(|k| self.err(k))?;
        }
        let dev = self.device.as_ref().expect("connected");
        let stream = Stream::with_buffers(dev, Type::VideoCapture, self.buffers())
            .map_err(|e| self.err(self.open_err("VIDIOC_REQBUFS/mmap", e)))?;
        self.stream = Some(stream);
        (self.streaming, self.holding) = (false, false);
        Ok(())
    }

    fn next_frame(
        &mut self,
        timeout: Duration,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        let (w, h, fmt, stride) = (self.width, self.height, self.format, self.stride);
        let Some(stream) = self.stream.as_mut() else {
            return Err(self.err(CaptureErrorKind::DeviceLost {
                reason: "not streaming".into(),
            }));
        };
        stream.set_timeout(timeout);
        let fd = stream.handle().fd();
        // At most this many skips per call, so a driver whose poll always says "ready" costs
        // frames, never the thread.
        let max_skips = self.cfg.buffers.unwrap_or(4).max(2) - 1;
        let mut skipped = 0u32;
        // `v4l`'s `next` queues back the buffer it last dequeued, then waits. After a wait
        // that timed out, that buffer is already queued, and queueing it again fails
        // (EINVAL), which would read as a lost device at every slow frame. So once streaming,
        // the wait is done here, before `next`, while the buffer is still held; and without a
        // held buffer (the last wait timed out) the ready one is dequeued first, to be
        // queued back by `next` and skipped for the one after.
        if self.streaming {
            if !readable_within(fd, timeout) {
                return Ok(None);
            }
            if !self.holding {
                if let Err(e) = stream.dequeue() {
                    let reason = format!("VIDIOC_DQBUF: {e}");
                    self.drop_stream();
                    self.device = None;
                    let skipped = std::mem::take(&mut self.pending_superseded);
                    return Err(self
                        .err(CaptureErrorKind::DeviceLost { reason })
                        .with_superseded(skipped));
                }
                self.holding = true;
                self.pending_superseded += 1;
            }
        }
        let (data, meta) = loop {
            let r = stream.next();
            self.streaming = true;
            // `next` queued the held buffer back (or, at the first call, every buffer).
            self.holding = r.is_ok();
            match r {
                // Another buffer is already done (this thread fell behind): skip to it, the
                // stream queues this one back. Reported as superseded with what comes next
                // (a frame or an error; a timeout keeps the count for the call after).
                Ok(_) if skipped < max_skips && buffer_ready(fd) => {
                    skipped += 1;
                    self.pending_superseded += 1;
                }
                Ok(x) => break x,
                Err(e) if e.kind() == io::ErrorKind::TimedOut => return Ok(None),
                Err(e) => {
                    let reason = format!("VIDIOC_DQBUF: {e}");
                    self.drop_stream();
                    self.device = None;
                    let skipped = std::mem::take(&mut self.pending_superseded);
                    return Err(self
                        .err(CaptureErrorKind::DeviceLost { reason })
                        .with_superseded(skipped));
                }
            }
        };
        let used = (meta.bytesused as usize).min(data.len());
        let need = fmt.min_stride(w).map(|min| {
            let s = if stride == 0 { min } else { stride };
            s * (h - 1) + min
        });
        let verdict = classify_buffer(meta.flags.contains(Flags::ERROR), used, need);
        let (sec, usec) = (meta.timestamp.sec, meta.timestamp.usec);
        let sequence = meta.sequence as u64;
        let kind = match verdict {
            BufferVerdict::Use => {
                let dst = into.prepare(w, h);
                match convert(fmt, w, h, stride, &data[..used], dst) {
                    Ok(()) => None,
                    Err(source) => Some(CaptureErrorKind::Conversion { source }),
                }
            }
            BufferVerdict::Error => Some(CaptureErrorKind::Corrupt {
                reason: "driver flagged the buffer as an error".into(),
            }),
            BufferVerdict::Empty => Some(CaptureErrorKind::Corrupt {
                reason: "empty buffer (bytesused 0)".into(),
            }),
            BufferVerdict::Short { want, got } => Some(CaptureErrorKind::Corrupt {
                reason: format!("short buffer: {got} of {want} bytes"),
            }),
        };
        if let Some(k) = kind {
            let skipped = std::mem::take(&mut self.pending_superseded);
            return Err(self.err(k).with_superseded(skipped));
        }
        let device = timestamp_ns(sec, usec);
        let (mono, real) = super::capture_times(
            device
                .filter(|_| monotonic_stamp(meta.flags.bits()))
                .map(super::HostStamp::Monotonic),
            crate::frame::now_ns(),
        );
        let m = FrameMeta {
            sequence,
            capture_monotonic_ns: mono,
            capture_realtime_ns: real,
            device_timestamp_ns: device,
            superseded: std::mem::take(&mut self.pending_superseded),
            stream: 0, // set by the pipeline's capture thread
        };
        into.meta = m;
        Ok(Some(m))
    }

    fn stop(&mut self) -> Result<(), CaptureError> {
        self.drop_stream();
        Ok(())
    }
}

/// One V4L2 node as `grassd cameras` shows it.
#[derive(Clone, Debug)]
pub struct DeviceListing {
    pub path: std::path::PathBuf,
    pub name: String,
    pub driver: String,
    pub bus: String,
    /// (fourcc, convertible?, sizes with their frame rates as text)
    pub formats: Vec<(String, bool, Vec<String>)>,
}

/// Lists every `/dev/video*` capture node with its formats, sizes and rates.
pub fn list_devices() -> Vec<DeviceListing> {
    let mut out = Vec::new();
    for node in v4l::context::enum_devices() {
        let path = node.path().to_owned();
        let Ok(dev) = Device::with_path(&path) else {
            continue;
        };
        let Ok(caps) = dev.query_caps() else { continue };
        let mut formats = Vec::new();
        for f in dev.enum_formats().unwrap_or_default() {
            let fourcc = f.fourcc.repr;
            let mut sizes = Vec::new();
            for fs in dev.enum_framesizes(f.fourcc).unwrap_or_default() {
                for d in fs.size.to_discrete() {
                    let rates: Vec<String> = dev
                        .enum_frameintervals(f.fourcc, d.width, d.height)
                        .unwrap_or_default()
                        .into_iter()
                        .map(|i| match i.interval {
                            v4l::frameinterval::FrameIntervalEnum::Discrete(fr) => {
                                format!("{:.4}", fr.denominator as f64 / fr.numerator.max(1) as f64)
                                    .trim_end_matches('0')
                                    .trim_end_matches('.')
                                    .to_string()
                            }
                            v4l::frameinterval::FrameIntervalEnum::Stepwise(_) => "stepwise".into(),
                        })
                        .collect();
                    sizes.push(format!(
                        "{}x{} @ {} fps",
                        d.width,
                        d.height,
                        rates.join("/")
                    ));
                }
            }
            formats.push((
                super::v4l2_plan::fourcc_str(fourcc),
                super::v4l2_plan::format_of_fourcc(fourcc).is_some(),
                sizes,
            ));
        }
        out.push(DeviceListing {
            path,
            name: caps.card,
            driver: caps.driver,
            bus: caps.bus,
            formats,
        });
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn opening_a_missing_node_is_an_open_error_naming_the_device() {
        let cfg = V4l2Config {
            device: "/dev/video-grassd-does-not-exist".into(),
            pixel_format: "YUYV".into(),
            fps: None,
            buffers: None,
            exposure: None,
            gain: None,
            white_balance: None,
        };
        let e = V4l2Source::open("usb", 640, 480, &cfg).err().unwrap();
        assert_eq!(e.camera, "usb");
        assert!(
            e.kind.is_device_lost(),
            "a missing node is retried with backoff"
        );
        assert!(e
            .kind
            .to_string()
            .contains("/dev/video-grassd-does-not-exist"));
    }

    #[test]
    fn listing_devices_on_a_machine_without_any_returns_an_empty_list() {
        // Whatever exists, listing must not fail or panic; CI has no /dev/video*.
        let l = list_devices();
        let any_video_node = std::fs::read_dir("/dev").is_ok_and(|d| {
            d.flatten()
                .any(|e| e.file_name().to_string_lossy().starts_with("video"))
        });
        if !any_video_node {
            assert!(l.is_empty(), "{l:?}");
        }
    }
}

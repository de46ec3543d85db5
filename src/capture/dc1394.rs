//! FireWire IIDC cameras through libdc1394 (feature `dc1394`), for the reference mower's
//! The Imaging Source DFK 21AF04: 640x480 YUV 4:2:2 (IIDC byte order U Y V Y) at 15 or 30 fps
//! (60 fps in this mode needs more than an S400 isochronous packet holds: `hw/README.md`).
//!
//! Shape: a small RAII layer ([`Context`], [`Cam`]) owns the two libdc1394 handles and frees them
//! on drop, so the `unsafe` FFI calls stay in this file, each with its `SAFETY` note. The camera
//! is opened by GUID (never "the first camera on the bus"); `start` sets ISO speed 400, mode
//! 640x480 YUV422 and the frame rate, sets up DMA capture and switches transmission on;
//! `next_frame` waits on the capture fd with `poll(2)` for at most the timeout, dequeues with the
//! POLL policy, converts the frame (UYVY) into the pooled buffer and gives the DMA buffer back
//! at once. libdc1394's frame timestamp (µs, host clock at DMA completion) becomes
//! `device_timestamp_ns`.
//!
//! No fake or virtual IIDC camera exists, so only the pure parts (GUID and rate parsing) and
//! enumeration (0 cameras here) run in CI; `hw/check-dc1394.sh` is the check a person with the
//! camera runs (see `hw/README.md`).

use std::ffi::CStr;
use std::time::Duration;

use libdc1394_sys as ffi;

use super::convert::{convert, PixelFormat};
use super::{CaptureError, CaptureErrorKind, Dc1394Config, FrameBuf, FrameMeta, FrameSource};

/// The one mode this backend drives (the DFK 21AF04's native mode).
pub const WIDTH: usize = 640;
pub const HEIGHT: usize = 480;

/// The IIDC frame-rate codes of [`super::IIDC_FRAME_RATES`], in its order.
const FRAMERATE_CODES: [ffi::dc1394framerate_t::Type; 2] = [
    ffi::dc1394framerate_t::DC1394_FRAMERATE_15,
    ffi::dc1394framerate_t::DC1394_FRAMERATE_30,
];

fn error_string(e: ffi::dc1394error_t::Type) -> String {
    // SAFETY: dc1394_error_get_string returns a pointer to a static string for any value
    // (including out-of-range ones, for which it returns a generic message) or NULL.
    #[allow(unsafe_code)]
    let p = unsafe { ffi::dc1394_error_get_string(e) };
    if p.is_null() {
        return format!("libdc1394 error {e}");
    }
    // SAFETY: non-NULL, NUL-terminated static string owned by libdc1394.
    #[allow(unsafe_code)]
    unsafe { CStr::from_ptr(p) }.to_string_lossy().into_owned()
}

fn check(call: &'static str, e: ffi::dc1394error_t::Type) -> Result<(), CaptureErrorKind> {
    if e == ffi::dc1394error_t::DC1394_SUCCESS {
        Ok(())
    } else {
        Err(CaptureErrorKind::Backend {
            call,
            reason: error_string(e),
        })
    }
}

/// An owned libdc1394 context.
pub struct Context(*mut ffi::dc1394_t);

// SAFETY: the context is only ever used by the thread that currently owns the value (moved, never
// shared); libdc1394 has no thread affinity.
#[allow(unsafe_code)]
unsafe impl Send for Context {}

impl Context {
    /// `None` when libdc1394 cannot initialise (no FireWire stack or permission on /dev/fw*).
    pub fn new() -> Option<Self> {
        // SAFETY: plain constructor; NULL on failure, checked.
        #[allow(unsafe_code)]
        let p = unsafe { ffi::dc1394_new() };
        // Not `then_some`: it would build the handle first, and dropping a handle of NULL
        // calls dc1394_free(NULL), which crashes.
        if p.is_null() {
            None
        } else {
            Some(Self(p))
        }
    }

    /// (GUID, unit) of every camera on the bus.
    pub fn enumerate(&self) -> Result<Vec<(u64, u16)>, CaptureErrorKind> {
        let mut list: *mut ffi::dc1394camera_list_t = std::ptr::null_mut();
        // SAFETY: self.0 is a live context; `list` receives a list we free below.
        #[allow(unsafe_code)]
        let e = unsafe { ffi::dc1394_camera_enumerate(self.0, &mut list) };
        check("dc1394_camera_enumerate", e)?;
        if list.is_null() {
            return Ok(Vec::new());
        }
        // SAFETY: `list` is a valid list from dc1394_camera_enumerate with `num` ids at `ids`.
        #[allow(unsafe_code)]
        let out = unsafe {
            let l = &*list;
            let ids = if l.num == 0 || l.ids.is_null() {
                &[][..]
            } else {
                std::slice::from_raw_parts(l.ids, l.num as usize)
            };
            let v = ids.iter().map(|i| (i.guid, i.unit)).collect();
            ffi::dc1394_camera_free_list(list);
            v
        };
        Ok(out)
    }

    fn camera(&self, guid: u64) -> Option<Cam> {
        // SAFETY: live context; NULL when no camera with that GUID is on the bus.
        #[allow(unsafe_code)]
        let p = unsafe { ffi::dc1394_camera_new(self.0, guid) };
        // Not `then_some` (see `Context::new`): a `Cam` of NULL would be dropped, calling
        // dc1394_camera_free(NULL) — every camera not on the bus crashed the daemon.
        if p.is_null() {
            None
        } else {
            Some(Cam {
                ptr: p,
                capturing: false,
            })
        }
    }
}

impl Drop for Context {
    fn drop(&mut self) {
        // SAFETY: we own the context; every camera made from it is dropped first
        // (`Drop for Dc1394Source`; `list_cameras` drops its cameras inside the iterator).
        #[allow(unsafe_code)]
        unsafe {
            ffi::dc1394_free(self.0)
        }
    }
}

/// An owned camera handle.
pub struct Cam {
    ptr: *mut ffi::dc1394camera_t,
    capturing: bool,
}

// SAFETY: as for Context: owned by one thread at a time.
#[allow(unsafe_code)]
unsafe impl Send for Cam {}

impl Cam {
    /// Vendor and model strings.
    pub fn describe(&self) -> (String, String) {
        // SAFETY: ptr is a live camera; vendor/model are NUL-terminated strings it owns (or NULL).
        #[allow(unsafe_code)]
        unsafe {
            let c = &*self.ptr;
            let s = |p: *mut std::os::raw::c_char| {
                if p.is_null() {
                    String::new()
                } else {
                    CStr::from_ptr(p).to_string_lossy().into_owned()
                }
            };
            (s(c.vendor), s(c.model))
        }
    }

    fn stop_capture(&mut self) {
        if self.capturing {
            // SAFETY: live camera with capture set up.
            #[allow(unsafe_code)]
            unsafe {
                ffi::dc1394_video_set_transmission(self.ptr, ffi::dc1394switch_t::DC1394_OFF);
                ffi::dc1394_capture_stop(self.ptr);
            }
            self.capturing = false;
        }
    }
}

impl Drop for Cam {
    fn drop(&mut self) {
        self.stop_capture();
        // SAFETY: we own the camera handle.
        #[allow(unsafe_code)]
        unsafe {
            ffi::dc1394_camera_free(self.ptr)
        }
    }
}

/// Lists (GUID, vendor, model) of the FireWire cameras on the bus, for `grassd cameras`.
///
/// # Errors
/// A text saying why libdc1394 could not look.
pub fn list_cameras() -> Result<Vec<(u64, String, String)>, String> {
    let ctx = Context::new()
        .ok_or("libdc1394 could not initialise (no FireWire stack or no access to /dev/fw*)")?;
    let ids = ctx.enumerate().map_err(|e| e.to_string())?;
    Ok(ids
        .into_iter()
        .map(|(guid, _)| {
            let (v, m) = ctx.camera(guid).map(|c| c.describe()).unwrap_or_default();
            (guid, v, m)
        })
        .collect())
}

/// A FireWire IIDC camera (see the module docs).
pub struct Dc1394Source {
    camera_id: String,
    guid: u64,
    rate: ffi::dc1394framerate_t::Type,
    dma_buffers: u32,
    // `cam` must be freed before `ctx`: ensured by `Drop for Dc1394Source` (and by this field
    // order); `ctx` is never replaced while a camera exists.
    cam: Option<Cam>,
    ctx: Option<Context>,
}

impl Drop for Dc1394Source {
    fn drop(&mut self) {
        // The camera handle first, whatever the field order: libdc1394 frees a camera through
        // its context.
        self.cam = None;
    }
}

impl Dc1394Source {
    /// Checks the config and finds the camera on the bus.
    ///
    /// # Errors
    /// `Config` for a bad GUID, rate or size (this backend drives 640x480 only); `Open` when
    /// libdc1394 cannot start or the GUID is not on the bus (retried with backoff).
    pub fn open(
        camera_id: &str,
        width: usize,
        height: usize,
        cfg: &Dc1394Config,
    ) -> Result<Self, CaptureError> {
        let err = |kind| CaptureError::new(camera_id, kind);
        let (guid, rate) = super::iidc_settings(cfg, width, height).map_err(err)?;
        let rate = FRAMERATE_CODES[rate];
        let mut s = Self {
            camera_id: camera_id.to_owned(),
            guid,
            rate,
            dma_buffers: cfg.dma_buffers.unwrap_or(4).max(2),
            cam: None,
            ctx: None,
        };
        s.connect().map_err(err)?;
        Ok(s)
    }

    fn connect(&mut self) -> Result<(), CaptureErrorKind> {
        if self.ctx.is_none() {
            self.ctx = Some(Context::new().ok_or_else(|| CaptureErrorKind::Open {
                device: format!("FireWire GUID {:#018x}", self.guid),
                reason: "libdc1394 could not initialise (no FireWire stack or no access to /dev/fw*)".into(),
            })?);
        }
        let ctx = self.ctx.as_ref().expect("just set");
        // libdc1394 looks a GUID up in the camera list it cached when the context first
        // enumerated, and refreshes it only on an explicit enumeration: without this, a
        // camera that was not on the bus then (still enumerating at boot, unplugged), or was
        // replugged as another /dev/fw node, would never be found by this context again.
        let _ = ctx.enumerate();
        let cam = ctx
            .camera(self.guid)
            .ok_or_else(|| CaptureErrorKind::Open {
                device: format!("FireWire GUID {:#018x}", self.guid),
                reason: "no camera with this GUID on the bus".into(),
            })?;
        self.cam = Some(cam);
        Ok(())
    }

    fn err(&self, kind: CaptureErrorKind) -> CaptureError {
        CaptureError::new(&self.camera_id, kind)
    }
}

impl FrameSource for Dc1394Source {
    fn start(&mut self) -> Result<(), CaptureError> {
        if self.cam.is_none() {
            self.connect().map_err(|k| self.err(k))?;
        }
        let (rate, n) = (self.rate, self.dma_buffers);
        let cam = self.cam.as_mut().expect("connected");
        let p = cam.ptr;
        // SAFETY: `p` is a live camera handle owned by `cam`; these calls configure it.
        #[allow(unsafe_code)]
        let r = unsafe {
            check(
                "dc1394_video_set_operation_mode",
                ffi::dc1394_video_set_operation_mode(
                    p,
                    ffi::dc1394operation_mode_t::DC1394_OPERATION_MODE_LEGACY,
                ),
            )
            .and_then(|_| {
                check(
                    "dc1394_video_set_iso_speed",
                    ffi::dc1394_video_set_iso_speed(p, ffi::dc1394speed_t::DC1394_ISO_SPEED_400),
                )
            })
            .and_then(|_| {
                check(
                    "dc1394_video_set_mode",
                    ffi::dc1394_video_set_mode(
                        p,
                        ffi::dc1394video_mode_t::DC1394_VIDEO_MODE_640x480_YUV422,
                    ),
                )
            })
            .and_then(|_| {
                check(
                    "dc1394_video_set_framerate",
                    ffi::dc1394_video_set_framerate(p, rate),
                )
            })
            .and_then(|_| {
                check(
                    "dc1394_capture_setup",
                    ffi::dc1394_capture_setup(p, n, ffi::DC1394_CAPTURE_FLAGS_DEFAULT),
                )
            })
        };
        if let Err(k) = r {
            self.cam = None; // a failing camera is reopened from scratch
            return Err(self.err(k));
        }
        cam.capturing = true;
        // SAFETY: live camera with capture set up.
        #[allow(unsafe_code)]
        let e = unsafe { ffi::dc1394_video_set_transmission(p, ffi::dc1394switch_t::DC1394_ON) };
        if let Err(k) = check("dc1394_video_set_transmission", e) {
            self.cam = None;
            return Err(self.err(k));
        }
        Ok(())
    }

    fn next_frame(
        &mut self,
        timeout: Duration,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        let Some(cam) = self.cam.as_ref().filter(|c| c.capturing) else {
            return Err(self.err(CaptureErrorKind::DeviceLost {
                reason: "not capturing".into(),
            }));
        };
        let p = cam.ptr;
        // SAFETY: live camera with capture set up; the fd stays valid until capture_stop.
        #[allow(unsafe_code)]
        let fd = unsafe { ffi::dc1394_capture_get_fileno(p) };
        let lost = |reason: String| CaptureErrorKind::DeviceLost { reason };
        match super::wait_readable(fd, timeout) {
            Ok(None) => return Ok(None),
            Ok(Some(revents))
                if revents & (libc::POLLERR | libc::POLLHUP | libc::POLLNVAL) != 0 =>
            {
                self.cam = None;
                return Err(self.err(lost(format!(
                    "poll on the capture fd reported an error (revents {revents:#x})"
                ))));
            }
            Ok(Some(_)) => {}
            Err(e) => {
                self.cam = None;
                return Err(self.err(lost(format!("poll on the capture fd failed: {e}"))));
            }
        }
        let mut frame: *mut ffi::dc1394video_frame_t = std::ptr::null_mut();
        // SAFETY: live camera; `frame` receives a DMA frame we enqueue back below.
        #[allow(unsafe_code)]
        let e = unsafe {
            ffi::dc1394_capture_dequeue(
                p,
                ffi::dc1394capture_policy_t::DC1394_CAPTURE_POLICY_POLL,
                &mut frame,
            )
        };
        if let Err(k) = check("dc1394_capture_dequeue", e) {
            self.cam = None;
            return Err(self.err(CaptureErrorKind::DeviceLost {
                reason: k.to_string(),
            }));
        }
        if frame.is_null() {
            return Ok(None);
        }
        // Newer frames already waiting in the DMA ring (this thread fell behind): deliver the
        // newest, hand the older ones back and report them as superseded. Polled until the
        // ring is empty: the juju (firewire-core) backend leaves `frames_behind` at 0.
        let mut superseded = 0u32;
        let max_skips = self.dma_buffers.saturating_sub(1);
        // SAFETY: live camera with capture set up; `frame` is a frame we dequeued (non-null,
        // checked above). Each newer frame is dequeued before the older one is enqueued back,
        // so `frame` always points at a frame we hold, and frames go back in ring order.
        #[allow(unsafe_code)]
        unsafe {
            while superseded < max_skips {
                let mut newer: *mut ffi::dc1394video_frame_t = std::ptr::null_mut();
                let e = ffi::dc1394_capture_dequeue(
                    p,
                    ffi::dc1394capture_policy_t::DC1394_CAPTURE_POLICY_POLL,
                    &mut newer,
                );
                if e != ffi::dc1394error_t::DC1394_SUCCESS || newer.is_null() {
                    break;
                }
                ffi::dc1394_capture_enqueue(p, frame);
                frame = newer;
                superseded += 1;
            }
        }
        // SAFETY: `frame` is a dequeued frame: its image buffer holds `image_bytes` bytes and
        // stays ours until dc1394_capture_enqueue, which we call right after converting.
        #[allow(unsafe_code)]
        let (result, ts) = unsafe {
            let f = &*frame;
            let (w, h) = (f.size[0] as usize, f.size[1] as usize);
            let r = if (w, h) != (WIDTH, HEIGHT) {
                Err(CaptureErrorKind::WrongSize {
                    width: w,
                    height: h,
                    want_width: WIDTH,
                    want_height: HEIGHT,
                })
            } else if f.image.is_null() {
                Err(CaptureErrorKind::Corrupt {
                    reason: "frame without image data".into(),
                })
            } else {
                let data = std::slice::from_raw_parts(f.image as *const u8, f.image_bytes as usize);
                let dst = into.prepare(WIDTH, HEIGHT);
                convert(
                    PixelFormat::Uyvy,
                    WIDTH,
                    HEIGHT,
                    f.stride as usize,
                    data,
                    dst,
                )
                .map_err(|source| CaptureErrorKind::Conversion { source })
            };
            let ts = f.timestamp;
            ffi::dc1394_capture_enqueue(p, frame);
            (r, ts)
        };
        result.map_err(|k| self.err(k).with_superseded(superseded))?;
        // libdc1394 stamps each frame with the host's wall clock (µs) when its DMA completed.
        let (mono, real) = super::capture_times(
            (ts != 0).then(|| super::HostStamp::Realtime(ts.saturating_mul(1000))),
            crate::frame::now_ns(),
        );
        let m = FrameMeta {
            sequence: 0,
            capture_monotonic_ns: mono,
            capture_realtime_ns: real,
            device_timestamp_ns: (ts != 0).then(|| ts.saturating_mul(1000)),
            superseded,
            stream: 0, // set by the pipeline's capture thread
        };
        into.meta = m;
        Ok(Some(m))
    }

    fn stop(&mut self) -> Result<(), CaptureError> {
        if let Some(c) = self.cam.as_mut() {
            c.stop_capture();
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_bad_size_or_rate_is_refused_before_touching_the_bus() {
        let cfg = Dc1394Config {
            guid: "0x1".into(),
            frame_rate: 25.0,
            dma_buffers: None,
        };
        let e = Dc1394Source::open("fw", 640, 480, &cfg).err().unwrap();
        assert!(e.kind.to_string().contains("25 fps"));
        let cfg = Dc1394Config {
            frame_rate: 30.0,
            ..cfg
        };
        let e = Dc1394Source::open("fw", 1280, 720, &cfg).err().unwrap();
        assert!(e.kind.to_string().contains("640x480"));
    }

    #[test]
    fn enumeration_lists_cameras_by_guid_or_says_libdc1394_could_not_look() {
        // CI has no FireWire bus: this returns an empty list or libdc1394's error. On a mower
        // it lists the cameras, each with its GUID.
        match list_cameras() {
            Ok(list) => assert!(list.iter().all(|(g, _, _)| *g != 0), "{list:?}"),
            Err(why) => assert!(why.contains("libdc1394"), "{why}"),
        }
    }
}

//! GigE Vision / USB3 Vision cameras through Aravis (feature `aravis`).
//!
//! Shape: [`AravisSource::open`] connects to the camera *by id or address* (never "the first
//! camera found"), sets pixel format, region, frame rate, exposure and gain, then reads the
//! format and size back and refuses a mismatch. `start` creates a stream and pushes a fixed pool
//! of buffers to it; `next_frame` pops one (`timeout_pop_buffer`), checks its status, size and
//! format, converts it into the pooled [`FrameBuf`] through [`super::convert`] and pushes the
//! same buffer back, so steady-state capture allocates nothing. Timestamps: the camera's own
//! (`Buffer::timestamp`, ns, device clock) as `device_timestamp_ns`, plus host monotonic and
//! realtime at pop.
//!
//! Device loss: Aravis reports it only as missing buffers. After a second without a frame, the
//! source probes the camera once a second with a register read; a failing read means the
//! control channel is gone and `next_frame` returns device lost, so the pipeline reopens it.
//!
//! `Aravis::initialize()` may be called once per process: [`aravis_token`] guards it with a
//! `OnceLock`. Device *enumeration* ([`list_devices`]) broadcasts on every interface: only
//! `grassd cameras` calls it, and tests run that inside a private network namespace.

use std::sync::OnceLock;
use std::time::{Duration, Instant};

use aravis::prelude::*;
use aravis::{Aravis, Buffer, BufferStatus, Camera, Stream};

use super::convert::{convert, PixelFormat};
use super::{AravisConfig, CaptureError, CaptureErrorKind, FrameBuf, FrameMeta, FrameSource};

/// The process-wide Aravis token (`None` if someone else initialized Aravis first).
pub fn aravis_token() -> Option<&'static Aravis> {
    static TOKEN: OnceLock<Option<Aravis>> = OnceLock::new();
    TOKEN.get_or_init(|| Aravis::initialize().ok()).as_ref()
}

/// One discovered device.
#[derive(Clone, Debug)]
pub struct DeviceInfo {
    pub id: String,
    pub vendor: String,
    pub model: String,
    pub protocol: String,
    pub address: String,
}

/// Enumerates GenICam devices. **Broadcasts GigE discovery on every interface**: call only from
/// `grassd cameras` (or inside a private network namespace).
pub fn list_devices() -> Option<Vec<DeviceInfo>> {
    let token = aravis_token()?;
    Some(
        token
            .get_device_list()
            .into_iter()
            .map(|d| DeviceInfo {
                id: d.id.to_string_lossy().into_owned(),
                vendor: d.vendor.to_string_lossy().into_owned(),
                model: d.model.to_string_lossy().into_owned(),
                protocol: d.protocol.to_string_lossy().into_owned(),
                address: d.address.to_string_lossy().into_owned(),
            })
            .collect(),
    )
}

/// A GenICam pixel-format name ([`super::GENICAM_PIXEL_FORMATS`]) → (Aravis format, our
/// converter format).
pub fn map_pixel_format(
    name: &str,
) -> Result<(aravis::PixelFormat, PixelFormat), CaptureErrorKind> {
    use aravis::PixelFormat as A;
    let format = super::genicam_pixel_format(name)?;
    let arv = match format {
        PixelFormat::Mono8 => A::MONO_8,
        PixelFormat::Rgb8 => A::RGB_8_PACKED,
        PixelFormat::Bgr8 => A::BGR_8_PACKED,
        PixelFormat::BayerRggb8 => A::BAYER_RG_8,
        PixelFormat::BayerBggr8 => A::BAYER_BG_8,
        PixelFormat::BayerGrbg8 => A::BAYER_GR_8,
        PixelFormat::BayerGbrg8 => A::BAYER_GB_8,
        PixelFormat::Uyvy => A::YUV_422_PACKED,
        PixelFormat::Yuyv => A::YUV_422_YUYV_PACKED,
        PixelFormat::Mjpeg => {
            return Err(CaptureErrorKind::Config {
                field: "pixel-format",
                reason: format!("{name:?}: the Aravis backend takes no compressed format"),
            })
        }
    };
    Ok((arv, format))
}

/// Default buffers pushed to the stream.
const STREAM_BUFFERS: usize = 8;

/// A GenICam camera (see the module docs).
pub struct AravisSource {
    camera_id: String,
    cfg: AravisConfig,
    width: usize,
    height: usize,
    arv_format: aravis::PixelFormat,
    format: PixelFormat,
    camera: Option<Camera>,
    stream: Option<Stream>,
    last_frame: Instant,
    last_probe: Instant,
}

fn backend(call: &'static str, e: aravis::glib::Error) -> CaptureErrorKind {
    CaptureErrorKind::Backend {
        call,
        reason: e.to_string(),
    }
}

impl AravisSource {
    /// Connects and configures the camera (see the module docs).
    ///
    /// # Errors
    /// `Config` for an unknown pixel format, `Open` when the camera cannot be reached,
    /// `FormatMismatch` when it does not accept the format or size.
    pub fn open(
        camera_id: &str,
        width: usize,
        height: usize,
        cfg: &AravisConfig,
    ) -> Result<Self, CaptureError> {
        let err = |kind| CaptureError::new(camera_id, kind);
        let (arv_format, format) = map_pixel_format(&cfg.pixel_format).map_err(err)?;
        let mut s = Self {
            camera_id: camera_id.to_owned(),
            cfg: cfg.clone(),
            width,
            height,
            arv_format,
            format,
            camera: None,
            stream: None,
            last_frame: Instant::now(),
            last_probe: Instant::now(),
        };
        s.connect().map_err(err)?;
        Ok(s)
    }

    fn connect(&mut self) -> Result<(), CaptureErrorKind> {
        let _ = aravis_token();
        // Trimmed, as the config compares it with the other cameras' devices.
        let cam =
            Camera::new(Some(self.cfg.device.trim())).map_err(|e| CaptureErrorKind::Open {
                device: self.cfg.device.clone(),
                reason: e.to_string(),
            })?;
        cam.set_pixel_format(self.arv_format)
            .map_err(|e| CaptureErrorKind::FormatMismatch {
                negotiated: format!("camera refused {}: {e}", self.cfg.pixel_format),
                required: self.cfg.pixel_format.clone(),
            })?;
        // Region errors are reported by the read-back below.
        let _ = cam.set_region(0, 0, self.width as i32, self.height as i32);
        if let Some(fps) = self.cfg.frame_rate {
            if let Err(e) = cam.set_frame_rate(fps) {
                tracing::warn!(camera = %self.camera_id, error = %e, fps, "cannot set frame rate");
            }
        }
        if let Some(us) = self.cfg.exposure_us {
            let _ = cam.set_exposure_time_auto(aravis::Auto::Off);
            if let Err(e) = cam.set_exposure_time(us) {
                tracing::warn!(camera = %self.camera_id, error = %e, us, "cannot set exposure");
            }
        }
        if let Some(db) = self.cfg.gain_db {
            let _ = cam.set_gain_auto(aravis::Auto::Off);
            if let Err(e) = cam.set_gain(db) {
                tracing::warn!(camera = %self.camera_id, error = %e, db, "cannot set gain");
            }
        }
        if let Some(p) = self.cfg.packet_size {
            if cam.is_gv_device() {
                let _ = cam.gv_set_packet_size(p as i32);
            }
        }
        let got_fmt = cam.pixel_format().map_err(|e| backend("pixel_format", e))?;
        let (_, _, w, h) = cam.region().map_err(|e| backend("region", e))?;
        if got_fmt != self.arv_format || w as usize != self.width || h as usize != self.height {
            let name = cam
                .pixel_format_as_string()
                .map(|s| s.to_string())
                .unwrap_or_else(|_| format!("0x{:08x}", got_fmt.raw()));
            return Err(CaptureErrorKind::FormatMismatch {
                negotiated: format!("{name} {w}x{h}"),
                required: format!("{} {}x{}", self.cfg.pixel_format, self.width, self.height),
            });
        }
        self.camera = Some(cam);
        Ok(())
    }

    /// Pixel format the camera delivers (as converted from).
    pub fn pixel_format(&self) -> PixelFormat {
        self.format
    }

    fn err(&self, kind: CaptureErrorKind) -> CaptureError {
        CaptureError::new(&self.camera_id, kind)
    }

    /// Converts one popped buffer into `into`.
    fn take(&self, buf: &Buffer, into: &mut FrameBuf) -> Result<FrameMeta, CaptureErrorKind> {
        let status = buf.status();
        if status != BufferStatus::Success {
            return Err(CaptureErrorKind::Corrupt {
                reason: format!("buffer status {status:?}"),
            });
        }
        let (w, h) = (buf.image_width() as usize, buf.image_height() as usize);
        if (w, h) != (self.width, self.height) {
            return Err(CaptureErrorKind::WrongSize {
                width: w,
                height: h,
                want_width: self.width,
                want_height: self.height,
            });
        }
        if buf.image_pixel_format() != self.arv_format {
            return Err(CaptureErrorKind::Corrupt {
                reason: format!(
                    "buffer pixel format 0x{:08x}, stream is {}",
                    buf.image_pixel_format().raw(),
                    self.cfg.pixel_format
                ),
            });
        }
        let (ptr, len) = buf.data();
        if ptr.is_null() {
            return Err(CaptureErrorKind::Corrupt {
                reason: "buffer has no data".into(),
            });
        }
        // SAFETY: `buf` was popped from the stream, so Aravis no longer writes into it until we
        // push it back (after this function returns); `ptr`/`len` are the buffer's own data
        // pointer and size as reported by `arv_buffer_get_data`, valid while `buf` lives.
        #[allow(unsafe_code)]
        let data = unsafe { std::slice::from_raw_parts(ptr as *const u8, len) };
        let dst = into.prepare(self.width, self.height);
        convert(self.format, self.width, self.height, 0, data, dst)
            .map_err(|source| CaptureErrorKind::Conversion { source })?;
        // Aravis stamps each buffer with the host's wall clock when it completed.
        let system = buf.system_timestamp();
        let (mono, real) = super::capture_times(
            (system != 0).then_some(super::HostStamp::Realtime(system)),
            crate::frame::now_ns(),
        );
        let ts = buf.timestamp();
        Ok(FrameMeta {
            sequence: buf.frame_id(),
            capture_monotonic_ns: mono,
            capture_realtime_ns: real,
            device_timestamp_ns: (ts != 0).then_some(ts),
            superseded: 0,
            stream: 0, // set by the pipeline's capture thread
        })
    }
}

impl FrameSource for AravisSource {
    fn start(&mut self) -> Result<(), CaptureError> {
        if self.camera.is_none() {
            self.connect().map_err(|k| self.err(k))?;
        }
        let cam = self.camera.as_ref().expect("connected");
        let stream = cam
            .create_stream()
            .map_err(|e| self.err(backend("create_stream", e)))?;
        let payload = cam.payload().map_err(|e| self.err(backend("payload", e)))? as usize;
        for _ in 0..self.cfg.stream_buffers.unwrap_or(STREAM_BUFFERS).max(2) {
            stream.push_buffer(Buffer::new_allocate(payload));
        }
        cam.start_acquisition()
            .map_err(|e| self.err(backend("start_acquisition", e)))?;
        self.stream = Some(stream);
        self.last_frame = Instant::now();
        self.last_probe = Instant::now();
        Ok(())
    }

    fn next_frame(
        &mut self,
        timeout: Duration,
        into: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        let Some(stream) = self.stream.as_ref() else {
            return Err(self.err(CaptureErrorKind::DeviceLost {
                reason: "not streaming".into(),
            }));
        };
        let Some(mut buf) = stream.timeout_pop_buffer(timeout.as_micros() as u64) else {
            let now = Instant::now();
            if now - self.last_frame > Duration::from_secs(1)
                && now - self.last_probe > Duration::from_secs(1)
            {
                self.last_probe = now;
                if let Some(cam) = &self.camera {
                    if let Err(e) = cam.pixel_format() {
                        self.camera = None;
                        self.stream = None;
                        return Err(self.err(CaptureErrorKind::DeviceLost {
                            reason: format!("no frames and control channel fails: {e}"),
                        }));
                    }
                }
            }
            return Ok(None);
        };
        // Newer buffers already waiting (this thread fell behind): deliver the newest, hand
        // the older ones back to Aravis and report them as superseded.
        let mut superseded = 0u32;
        while let Some(newer) = stream.try_pop_buffer() {
            stream.push_buffer(std::mem::replace(&mut buf, newer));
            superseded += 1;
        }
        let r = self.take(&buf, into);
        stream.push_buffer(buf);
        match r {
            Ok(meta) => {
                self.last_frame = Instant::now();
                let meta = FrameMeta { superseded, ..meta };
                into.meta = meta;
                Ok(Some(meta))
            }
            Err(k) => Err(self.err(k).with_superseded(superseded)),
        }
    }

    fn stop(&mut self) -> Result<(), CaptureError> {
        if let Some(cam) = &self.camera {
            if self.stream.is_some() {
                if let Err(e) = cam.stop_acquisition() {
                    tracing::debug!(camera = %self.camera_id, error = %e, "stop_acquisition failed");
                }
            }
        }
        // Dropping the stream stops its receive thread and frees its buffers.
        self.stream = None;
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn every_documented_genicam_format_name_maps_to_a_converter() {
        for n in [
            "Mono8",
            "RGB8",
            "BGR8",
            "BayerRG8",
            "BayerBG8",
            "BayerGR8",
            "BayerGB8",
            "YUV422Packed",
            "YUV422_YUYV_Packed",
        ] {
            assert!(map_pixel_format(n).is_ok(), "{n}");
        }
        assert_eq!(
            map_pixel_format("YUV422Packed").unwrap().1,
            PixelFormat::Uyvy
        );
        assert!(map_pixel_format("Mono12").is_err());
    }

    #[test]
    fn an_unknown_pixel_format_is_a_config_error_before_any_network_traffic() {
        let cfg = AravisConfig {
            device: "127.0.0.1".into(),
            pixel_format: "Mono12p".into(),
            frame_rate: None,
            exposure_us: None,
            gain_db: None,
            stream_buffers: None,
            packet_size: None,
        };
        let e = AravisSource::open("gige", 640, 480, &cfg).err().unwrap();
        assert!(e.kind.to_string().contains("Mono12p"));
    }
}

//! WIP
use super::*;
pub struct Dc1394Source;
impl Dc1394Source {
    pub fn open(
        camera: &str,
        _w: usize,
        _h: usize,
        _c: &Dc1394Config,
    ) -> Result<Self, CaptureError> {
        Err(CaptureError::new(
            camera,
            CaptureErrorKind::Backend {
                call: "open",
                reason: "wip".into(),
            },
        ))
    }
}
impl FrameSource for Dc1394Source {
    fn start(&mut self) -> Result<(), CaptureError> {
        Ok(())
    }
    fn next_frame(
        &mut self,
        _t: Duration,
        _i: &mut FrameBuf,
    ) -> Result<Option<FrameMeta>, CaptureError> {
        Ok(None)
    }
    fn stop(&mut self) -> Result<(), CaptureError> {
        Ok(())
    }
}

//! WIP
use super::*;
pub struct AravisSource;
impl AravisSource {
    pub fn open(
        camera: &str,
        _w: usize,
        _h: usize,
        _c: &AravisConfig,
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
impl FrameSource for AravisSource {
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

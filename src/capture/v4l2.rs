//! WIP
use super::*;
pub struct V4l2Source;
impl V4l2Source {
    pub fn open(camera: &str, _w: usize, _h: usize, _c: &V4l2Config) -> Result<Self, CaptureError> {
        Err(CaptureError::new(
            camera,
            CaptureErrorKind::Backend {
                call: "open",
                reason: "wip".into(),
            },
        ))
    }
}
impl FrameSource for V4l2Source {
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

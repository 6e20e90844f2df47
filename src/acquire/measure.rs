//! The measurement pipeline as a frame-path [`Processor`]: each pooled frame is measured in
//! place through a borrowed [`FrameView`], without copying its pixels.

use super::Processor;
use crate::driver::camera::pool::Pixels;
use crate::driver::camera::Frame;
use crate::vision::line::ImageView;
use crate::vision::pipeline::{FrameError, FrameResult, FrameView, Pipeline};

/// Borrows a frame's pixels as the pipeline's [`FrameView`] (no copy).
pub fn frame_view(frame: &Frame) -> Result<FrameView<'_>, FrameError> {
    let m = frame.meta();
    let (w, h) = (m.width_px as usize, m.height_px as usize);
    let bad = |e: crate::vision::line::ExtractError| {
        FrameError::Extract(format!("frame {} ({w}x{h}): {e}", m.seq))
    };
    match frame.pixels() {
        Some(Pixels::Mono8(px)) => Ok(FrameView::Mono8(ImageView::new(px, w, h, w).map_err(bad)?)),
        Some(Pixels::Mono16(px)) => {
            Ok(FrameView::Mono16(ImageView::new(px, w, h, w).map_err(bad)?))
        }
        None => Err(FrameError::Extract(format!(
            "frame {}: its {:?} buffer cannot be viewed as 16-bit words in place",
            m.seq, m.pixel_format
        ))),
    }
}

/// Measures every frame with a [`Pipeline`] on a borrowed view of the pooled buffer.
pub struct MeasureProcessor {
    pipeline: Pipeline,
}

impl MeasureProcessor {
    /// Wraps a pipeline built for the rig, calibration and thread being measured.
    pub fn new(pipeline: Pipeline) -> MeasureProcessor {
        MeasureProcessor { pipeline }
    }
}

impl Processor for MeasureProcessor {
    type Output = Result<FrameResult, FrameError>;
    fn process(&mut self, frame: &Frame) -> Self::Output {
        let view = frame_view(frame)?;
        self.pipeline.measure_view(&view)
    }
}

//! The measurement pipeline as a frame-path [`Processor`]: each pooled frame is measured in
//! place through a borrowed [`FrameView`], without copying its pixels; optionally laser-off
//! frames become the pipeline's background.

use crate::acquire::rt::RtStatus;
use crate::acquire::{Processor, WorkerPlan};
use crate::base::par::PoolConfig;
use crate::base::LaserState;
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

/// What the measurement processor made of one frame.
#[derive(Debug)]
// Boxing the large variant would allocate once per frame; results are moved, not stored.
#[allow(clippy::large_enum_variant)]
pub enum Measured {
    /// A frame measured.
    Frame(Result<FrameResult, FrameError>),
    /// A laser-off frame taken as the pipeline's new background (subtracted from the next
    /// frames).
    Background(Result<(), FrameError>),
}

/// Called on the processing thread after each frame with the frame, the pipeline (its
/// centrelines and profiles of that frame) and the result; must not block (the operator
/// station's latest-value slot uses `try_lock` only).
pub type FrameTap = Box<dyn FnMut(&Frame, &Pipeline, &Measured) + Send>;

/// Measures every frame with a [`Pipeline`] on a borrowed view of the pooled buffer.
pub struct MeasureProcessor {
    pipeline: Pipeline,
    dark_frames_as_background: bool,
    tap: Option<FrameTap>,
}

impl MeasureProcessor {
    /// Wraps a pipeline built for the rig, calibration and thread being measured.
    pub fn new(pipeline: Pipeline) -> MeasureProcessor {
        MeasureProcessor {
            pipeline,
            dark_frames_as_background: false,
            tap: None,
        }
    }

    /// Adds a tap called after every frame (see [`FrameTap`]).
    pub fn with_tap(mut self, tap: Option<FrameTap>) -> MeasureProcessor {
        self.tap = tap;
        self
    }

    /// As [`MeasureProcessor::new`], but a frame exposed with the laser off becomes the
    /// background instead of being measured.
    pub fn with_dark_frames(pipeline: Pipeline) -> MeasureProcessor {
        MeasureProcessor {
            pipeline,
            dark_frames_as_background: true,
            tap: None,
        }
    }
}

impl Processor for MeasureProcessor {
    type Output = Measured;

    /// Starts the pipeline's persistent worker as planned (pinned and SCHED_FIFO when real-time
    /// scheduling is on); a plain worker if that cannot be started.
    fn on_start(&mut self, plan: &WorkerPlan) -> Option<RtStatus> {
        let config = PoolConfig {
            name: "tg-pipeline".into(),
            workers: 1,
            cores: plan.core.into_iter().collect(),
            fifo_priority: plan.fifo_priority,
        };
        let asked = plan.core.is_some() || plan.fifo_priority.is_some();
        match self.pipeline.set_worker(config) {
            Ok(pool) if asked => pool.rt_status().into_iter().next().flatten(),
            Ok(_) => None,
            Err(e) => Some(RtStatus {
                affinity: format!("not pinned: {e}"),
                scheduling: "normal scheduling (no worker)".into(),
            }),
        }
    }

    fn process(&mut self, frame: &Frame) -> Measured {
        let out = self.measure(frame);
        if let Some(tap) = &mut self.tap {
            tap(frame, &self.pipeline, &out);
        }
        out
    }
}

impl MeasureProcessor {
    fn measure(&mut self, frame: &Frame) -> Measured {
        let view = match frame_view(frame) {
            Ok(v) => v,
            Err(e) => return Measured::Frame(Err(e)),
        };
        if self.dark_frames_as_background && frame.meta().laser == LaserState::Off {
            // A background is checked to be dark first: a lit frame taken for one would erase
            // the laser from every frame after it.
            Measured::Background(
                self.pipeline
                    .check_dark(&view)
                    .and_then(|()| self.pipeline.set_background(Some(&view))),
            )
        } else {
            Measured::Frame(self.pipeline.measure_view(&view))
        }
    }
}

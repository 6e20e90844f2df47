//! The stage registry the application uses: the drivers' backends (the controller board's axis,
//! GRBL) and the digital twin's `sim` stage.

use crate::driver::stage::{Stage, StageError, StageRegistry};
use crate::sim::stage_driver::{SimStage, SimStageHandle};

/// Every stage backend of the application: `tgc:PORT`, `grbl:PORT` and the twin's `sim`.
pub fn registry() -> StageRegistry {
    let mut r = StageRegistry::new();
    r.register(crate::driver::stage::tgc::backend());
    r.register(crate::driver::stage::grbl::backend());
    r.register(crate::sim::stage_driver::backend());
    r
}

/// A stage opened by id, with the twin's pose handle when it is the `sim` stage (a scan on the
/// twin renders each position with the carriage's true pose).
pub struct OpenedStage {
    /// The stage.
    pub stage: Box<dyn Stage>,
    /// The true carriage pose of the `sim` stage; None for real hardware.
    pub twin: Option<SimStageHandle>,
}

/// Opens `id` like [`registry`] does, keeping the twin's handle for `sim`.
pub fn open(id: &str) -> Result<OpenedStage, StageError> {
    let (prefix, rest) = id.split_once(':').unwrap_or((id, ""));
    if prefix == "sim" {
        let s = SimStage::open(rest)?;
        let twin = Some(s.handle());
        return Ok(OpenedStage {
            stage: Box::new(s),
            twin,
        });
    }
    Ok(OpenedStage {
        stage: registry().open(id)?,
        twin: None,
    })
}

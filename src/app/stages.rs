//! The stage registry the application uses: the drivers' backends (the controller board's axis,
//! GRBL) and the digital twin's `sim` stage.

use crate::driver::stage::StageRegistry;

/// Every stage backend of the application: `tgc:PORT`, `grbl:PORT` and the twin's `sim`.
pub fn registry() -> StageRegistry {
    let mut r = StageRegistry::new();
    r.register(crate::driver::stage::tgc::backend());
    r.register(crate::driver::stage::grbl::backend());
    r.register(crate::sim::stage_driver::backend());
    r
}

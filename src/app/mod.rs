//! The app layer: composes the rooms into the workflows users run (rig loop, replay, scan,
//! calibration and setting-ring workflows) and the typed results every command prints.

pub mod cameras;
pub mod extract;
pub mod processor;
pub mod ring;

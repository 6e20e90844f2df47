//! The app layer: composes the rooms into the workflows users run (rig loop, replay, scan,
//! calibration and setting-ring workflows) and the typed results every command prints.

pub mod extract;

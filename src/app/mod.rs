//! The app layer: composes the rooms into the workflows users run (rig loop, replay, scan,
//! calibration and setting-ring workflows) and the typed results every command prints.

pub mod cameras;
pub mod demo;
pub mod design;
pub mod error;
pub mod faces;
pub mod measure;
pub mod output;
pub mod processor;
pub mod replay;
pub mod ring;
pub mod simulate;

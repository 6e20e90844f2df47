//! The app layer: composes the rooms into the workflows users run (rig loop, replay, scan,
//! calibration and setting-ring workflows) and the typed results every command prints.

pub mod calib;
pub mod cameras;
pub mod config;
pub mod demo;
pub mod design;
pub mod error;
pub mod extract;
pub mod faces;
pub mod inputs;
pub mod inspect;
pub mod laser;
pub mod measure;
pub mod output;
pub mod processor;
pub mod record;
pub mod replay;
pub mod report;
pub mod rig;
pub mod ring;
pub mod scan;
pub mod scan_live;
pub mod session;
pub mod shutdown;
pub mod simulate;
pub mod stage;
pub mod stages;
pub mod station_record;
pub mod sync;

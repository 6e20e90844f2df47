//! threadgauge: host application for a single-lens multi-mirror laser stereo-vision probe
//! that measures pitch, thread height and taper of internal (box) oilfield pipe threads.
//!
//! Data flows one way: [`driver`] → [`acquire`] → [`vision`] → [`thread`] → [`app`] → [`cli`].
//! [`base`] is the bottom layer of plain data and geometry that every room uses; [`optics`]
//! and [`calib`] describe the probe; [`capture`] is the on-disk format shared by recording,
//! replay and simulation; [`sim`] is the digital twin. Each room uses only the rooms below it
//! (docs/architecture.md, checked by tests/suite/layering.rs).

pub mod acquire;
pub mod app;
pub mod base;
pub mod calib;
pub mod capture;
pub mod cli;
pub mod driver;
pub mod optics;
pub mod report;
pub mod sim;
pub mod station;
pub mod store;
pub mod thread;
pub mod vision;

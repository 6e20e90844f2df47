//! threadgauge: host application for a single-lens multi-mirror laser stereo-vision probe
//! that measures pitch, thread height and taper of internal (box) oilfield pipe threads.
//!
//! Data flows one way: [`driver`] → [`acquire`] → [`vision`] → [`thread`] → output.
//! [`optics`] and [`calib`] describe the probe; [`sim`] is its digital twin; [`capture`] is the
//! on-disk format shared by recording, replay and simulation; [`cli`] is the command-line edge.

pub mod acquire;
pub mod app;
pub mod base;
pub mod calib;
pub mod capture;
pub mod cli;
pub mod driver;
pub mod optics;
pub mod sim;
pub mod thread;
pub mod vision;

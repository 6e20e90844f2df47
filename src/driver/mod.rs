//! Hardware drivers: cameras ([`camera`]: GenICam, V4L2, replay, simulated) and the serial
//! laser/trigger controller ([`laser`]). Owns device I/O only; knows nothing of measurement.

pub mod camera;
pub mod laser;

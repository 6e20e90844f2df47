//! Hardware drivers: cameras ([`camera`]: GenICam, V4L2, replay, simulated), the serial
//! laser/trigger controller ([`laser`]) and the probe's axial stage ([`stage`]). Owns device
//! I/O only; knows nothing of measurement.

pub mod camera;
pub mod laser;
pub mod stage;

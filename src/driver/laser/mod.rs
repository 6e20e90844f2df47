//! The laser/trigger controller: wire protocol (hw/PROTOCOL.md), host driver over `serialport`,
//! and the controller emulator used on machines without the board (a real pseudo-terminal).
//! Owns the serial link and the laser's safety on the host side; knows nothing of cameras or frames.
//!
//! Typical use: `let laser = LaserController::open("/dev/threadgauge/laser")?; laser.on()?;`
//! — or, without the board, `let emu = Emulator::start(EmulatorConfig::default())?;` and
//! `LaserController::open(emu.port_path())`.

pub mod emulator;
pub mod host;
pub mod protocol;

pub use emulator::{Emulator, EmulatorConfig, EmulatorError, EmulatorEvent};
pub use host::{
    emergency_off, find_usb_port, list_ports, switch_all_off, LaserConfig, LaserController,
    LaserError, LinkQuality, LinkStats, PortTarget, Trip, DEFAULT_PORT,
};
pub use protocol::{HelloInfo, Reason, StatusCode, StatusReport};

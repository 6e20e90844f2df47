//! The laser/trigger controller: wire protocol (hw/PROTOCOL.md), host driver over `serialport`,
//! and the controller emulator used on machines without the board.

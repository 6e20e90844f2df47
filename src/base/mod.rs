//! The bottom layer: plain data and geometry that every room may use and that uses no room.

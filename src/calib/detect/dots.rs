//! Dot-grid detection (filled in below).

//! The output format version of the rig commands' results (a stand-in for the shared
//! `app::output` until it lands; the two constants are the same number).

/// Version of the typed results' JSON shape: bumped when a field changes meaning or goes away.
pub const OUTPUT_FORMAT_VERSION: u32 = 1;

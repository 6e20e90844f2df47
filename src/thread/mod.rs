//! API Spec 5B threads: thread forms and tolerances ([`spec`]), the whole box of a connection
//! and its exact figures ([`connection_form`]), a scan stitched into the connection's result
//! ([`connection`]), and the thread parameters
//! ([`params`]: pitch, height, taper, verdict) computed from measured 3D tooth profiles.
//! Owns no images or optics: it receives wall points in the probe frame.

pub mod connection;
pub mod connection_form;
pub mod params;
pub mod spec;

//! API Spec 5B threads: thread forms and tolerances ([`spec`]) and the thread parameters
//! (pitch, height, taper, verdict) computed from measured 3D tooth profiles.

pub mod spec;

//! Probe optics: rig description, plane mirrors (Eq. 1), the two virtual cameras (Eq. 2),
//! the reflecting prism (Sec. 4), pixel ray casting and the optical design formulas (Eq. 8-12).

pub mod rig;

//! The camera registry the application uses: the drivers' backends and the digital twin's
//! `sim` camera.

use crate::driver::camera::Registry;

/// Every camera backend of the application, the twin's `sim` camera included.
pub fn registry() -> Registry {
    let mut r = Registry::new();
    r.register(crate::sim::camera::backend());
    r
}

//! One `Camera` trait for every backend, with each backend in its own module.

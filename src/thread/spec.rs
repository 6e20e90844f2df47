//! API Spec 5B thread forms and tolerances as data.

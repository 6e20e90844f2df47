//! Real-time setup of the frame path's threads: CPU pinning and SCHED_FIFO where permitted
//! (the one implementation lives in `base::par`, shared with the worker pools).

pub use crate::base::par::{make_realtime, pin_current_thread, request_fifo, RtStatus};

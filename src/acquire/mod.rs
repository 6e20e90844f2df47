//! The frame path: frame pool, bounded channel, real-time processing thread, drop accounting
//! and latency statistics. Takes frames from a `driver` camera; never reaches into its backend.

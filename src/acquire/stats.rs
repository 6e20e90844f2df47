//! Counters and latency histograms of the frame path: lock-free, allocation-free to record.

use crate::driver::camera::CameraCounters;
use std::sync::atomic::{AtomicU64, Ordering};
use std::time::Duration;

const SUB_BITS: u32 = 4;
const SUB: usize = 1 << SUB_BITS;
const BUCKETS: usize = 64 * SUB;

/// A log-linear latency histogram (16 sub-buckets per power of two, about 6 % resolution).
pub struct LatencyHistogram {
    buckets: Box<[AtomicU64]>,
    count: AtomicU64,
    max_ns: AtomicU64,
    sum_ns: AtomicU64,
}

impl Default for LatencyHistogram {
    fn default() -> Self {
        LatencyHistogram {
            buckets: (0..BUCKETS).map(|_| AtomicU64::new(0)).collect(),
            count: AtomicU64::new(0),
            max_ns: AtomicU64::new(0),
            sum_ns: AtomicU64::new(0),
        }
    }
}

fn bucket_of(ns: u64) -> usize {
    if ns < SUB as u64 {
        return ns as usize;
    }
    let exp = 63 - ns.leading_zeros(); // >= SUB_BITS
    let sub = ((ns >> (exp - SUB_BITS)) as usize) & (SUB - 1);
    ((exp - SUB_BITS + 1) as usize) * SUB + sub
}

/// Upper edge of a bucket, nanoseconds.
fn bucket_upper(i: usize) -> u64 {
    if i < SUB {
        return i as u64;
    }
    let exp = (i / SUB) as u32 + SUB_BITS - 1;
    let sub = (i % SUB) as u64;
    ((SUB as u64 + sub + 1) << (exp - SUB_BITS)).saturating_sub(1)
}

impl LatencyHistogram {
    /// Records one latency.
    pub fn record(&self, d: Duration) {
        let ns = d.as_nanos().min(u64::MAX as u128) as u64;
        self.buckets[bucket_of(ns).min(BUCKETS - 1)].fetch_add(1, Ordering::Relaxed);
        self.count.fetch_add(1, Ordering::Relaxed);
        self.sum_ns.fetch_add(ns, Ordering::Relaxed);
        self.max_ns.fetch_max(ns, Ordering::Relaxed);
    }

    /// Summary: count, p50, p99, max.
    pub fn summary(&self) -> LatencySummary {
        let count = self.count.load(Ordering::Relaxed);
        let q = |p: f64| -> f64 {
            if count == 0 {
                return 0.0;
            }
            let target = ((count as f64) * p).ceil().max(1.0) as u64;
            let mut acc = 0;
            for (i, b) in self.buckets.iter().enumerate() {
                acc += b.load(Ordering::Relaxed);
                if acc >= target {
                    return bucket_upper(i) as f64 / 1000.0;
                }
            }
            self.max_ns.load(Ordering::Relaxed) as f64 / 1000.0
        };
        let max_us = self.max_ns.load(Ordering::Relaxed) as f64 / 1000.0;
        LatencySummary {
            count,
            p50_us: q(0.50).min(max_us),
            p99_us: q(0.99).min(max_us),
            max_us,
            mean_us: if count == 0 {
                0.0
            } else {
                self.sum_ns.load(Ordering::Relaxed) as f64 / count as f64 / 1000.0
            },
        }
    }
}

/// p50/p99/max of one stage, microseconds.
#[derive(Debug, Clone, Copy, Default, PartialEq, serde::Serialize)]
pub struct LatencySummary {
    /// Samples.
    pub count: u64,
    /// Median, µs (bucket upper edge).
    pub p50_us: f64,
    /// 99th percentile, µs (bucket upper edge).
    pub p99_us: f64,
    /// Maximum, µs.
    pub max_us: f64,
    /// Mean, µs.
    pub mean_us: f64,
}

impl std::fmt::Display for LatencySummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "p50 {:.1} us  p99 {:.1} us  max {:.1} us  (n={})",
            self.p50_us, self.p99_us, self.max_us, self.count
        )
    }
}

/// Live counters of a running frame path.
#[derive(Default)]
pub struct FrameStats {
    /// Frames the camera delivered to the acquisition thread.
    pub acquired: AtomicU64,
    /// Frames the processor finished.
    pub processed: AtomicU64,
    /// Frames dropped because the channel to the processing thread was full.
    pub dropped_channel_full: AtomicU64,
    /// Frames dropped because they were older than the deadline when processing could start.
    pub dropped_late: AtomicU64,
    /// Frames lost because the pool had no free buffer.
    pub pool_exhausted: AtomicU64,
    /// Frames the camera discarded as incomplete (missing packets, timeouts, size mismatch).
    pub camera_incomplete: AtomicU64,
    /// Frames missing from the device's frame-id sequence (not otherwise counted).
    pub frame_id_gaps: AtomicU64,
    /// Camera errors other than the above (including device loss).
    pub camera_errors: AtomicU64,
    /// Waits for a frame that timed out (not losses).
    pub timeouts: AtomicU64,
    /// Times the device was lost.
    pub device_lost: AtomicU64,
    /// Times acquisition resumed after device loss.
    pub reconnects: AtomicU64,
    /// Results the sink did not take in time (results channel full).
    pub results_dropped: AtomicU64,
    /// Frames still queued when the path was aborted (a shutdown request), not processed.
    pub discarded_at_stop: AtomicU64,
    /// Triggered frames exposed before the exposure awaited (late frames of an earlier
    /// trigger, or extra ones), dropped.
    pub unmatched_stale: AtomicU64,
    /// Frames exposed when no trigger of this host can have exposed them, dropped.
    pub unmatched_unexpected: AtomicU64,
    /// Triggers whose frame never came within the frame timeout.
    pub missing_frames: AtomicU64,
    /// Times the controller's trigger count did not step by one (a trigger not sent by this
    /// host, or a controller reset).
    pub trigger_count_jumps: AtomicU64,
    /// Acquisition thread hand-off: send → processing thread receive.
    pub handoff: LatencyHistogram,
    /// The hand-offs of frames that found the processing thread parked (the others arrived
    /// while it spun).
    pub handoff_parked: LatencyHistogram,
    /// Time the acquisition thread spends in the channel send itself (waking a parked
    /// processing thread included).
    pub send: LatencyHistogram,
    /// Host receive of the frame → processing start.
    pub queue_age: LatencyHistogram,
    /// Processor run time.
    pub process: LatencyHistogram,
    /// Host receive of the frame → result sent.
    pub total: LatencyHistogram,
    /// Software trigger → frame received.
    pub trigger_to_frame: LatencyHistogram,
}

/// A snapshot of [`FrameStats`] with the camera's own counters.
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct StatsReport {
    /// See [`FrameStats::acquired`].
    pub acquired: u64,
    /// See [`FrameStats::processed`].
    pub processed: u64,
    /// See [`FrameStats::dropped_channel_full`].
    pub dropped_channel_full: u64,
    /// See [`FrameStats::dropped_late`].
    pub dropped_late: u64,
    /// See [`FrameStats::pool_exhausted`].
    pub pool_exhausted: u64,
    /// See [`FrameStats::camera_incomplete`].
    pub camera_incomplete: u64,
    /// See [`FrameStats::frame_id_gaps`].
    pub frame_id_gaps: u64,
    /// See [`FrameStats::camera_errors`].
    pub camera_errors: u64,
    /// See [`FrameStats::timeouts`].
    pub timeouts: u64,
    /// See [`FrameStats::device_lost`].
    pub device_lost: u64,
    /// See [`FrameStats::reconnects`].
    pub reconnects: u64,
    /// See [`FrameStats::results_dropped`].
    pub results_dropped: u64,
    /// See [`FrameStats::discarded_at_stop`].
    pub discarded_at_stop: u64,
    /// See [`FrameStats::unmatched_stale`].
    pub unmatched_stale: u64,
    /// See [`FrameStats::unmatched_unexpected`].
    pub unmatched_unexpected: u64,
    /// See [`FrameStats::missing_frames`].
    pub missing_frames: u64,
    /// See [`FrameStats::trigger_count_jumps`].
    pub trigger_count_jumps: u64,
    /// Time from the stop request to both threads ended, ms (after a stop or abort).
    pub stop_ms: Option<f64>,
    /// Hand-off latency.
    pub handoff: LatencySummary,
    /// Hand-off latency of the frames that found the processing thread parked.
    pub handoff_parked: LatencySummary,
    /// Time spent in the channel send by the acquisition thread.
    pub send: LatencySummary,
    /// Queue age at processing start.
    pub queue_age: LatencySummary,
    /// Processing time.
    pub process: LatencySummary,
    /// End-to-end latency.
    pub total: LatencySummary,
    /// Software trigger to frame latency.
    pub trigger_to_frame: LatencySummary,
    /// The camera's counters at the end (or now).
    pub camera: CameraCounters,
    /// Real-time setup of the processing thread.
    pub realtime: Option<super::rt::RtStatus>,
    /// Real-time setup of the acquisition thread, when one was asked for.
    pub realtime_acquire: Option<super::rt::RtStatus>,
    /// Real-time setup of the processor's worker thread, when the processor has one.
    pub realtime_worker: Option<super::rt::RtStatus>,
    /// Wall time since start, seconds.
    pub elapsed_s: f64,
}

impl StatsReport {
    /// Frames acquired but not processed (channel full + late + discarded at a stop).
    pub fn dropped(&self) -> u64 {
        self.dropped_channel_full + self.dropped_late + self.discarded_at_stop
    }

    /// Frames lost before acquisition (camera, pool, id gaps).
    pub fn lost_before_acquisition(&self) -> u64 {
        self.pool_exhausted + self.camera_incomplete + self.frame_id_gaps
    }
}

impl FrameStats {
    /// Snapshot of the counters and histogram summaries.
    pub fn report(&self) -> StatsReport {
        let l = |a: &AtomicU64| a.load(Ordering::Relaxed);
        StatsReport {
            acquired: l(&self.acquired),
            processed: l(&self.processed),
            dropped_channel_full: l(&self.dropped_channel_full),
            dropped_late: l(&self.dropped_late),
            pool_exhausted: l(&self.pool_exhausted),
            camera_incomplete: l(&self.camera_incomplete),
            frame_id_gaps: l(&self.frame_id_gaps),
            camera_errors: l(&self.camera_errors),
            timeouts: l(&self.timeouts),
            device_lost: l(&self.device_lost),
            reconnects: l(&self.reconnects),
            results_dropped: l(&self.results_dropped),
            discarded_at_stop: l(&self.discarded_at_stop),
            unmatched_stale: l(&self.unmatched_stale),
            unmatched_unexpected: l(&self.unmatched_unexpected),
            missing_frames: l(&self.missing_frames),
            trigger_count_jumps: l(&self.trigger_count_jumps),
            stop_ms: None,
            handoff: self.handoff.summary(),
            handoff_parked: self.handoff_parked.summary(),
            send: self.send.summary(),
            queue_age: self.queue_age.summary(),
            process: self.process.summary(),
            total: self.total.summary(),
            trigger_to_frame: self.trigger_to_frame.summary(),
            camera: CameraCounters::default(),
            realtime: None,
            realtime_acquire: None,
            realtime_worker: None,
            elapsed_s: 0.0,
        }
    }
}

impl std::fmt::Display for StatsReport {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let fps = if self.elapsed_s > 0.0 {
            self.processed as f64 / self.elapsed_s
        } else {
            0.0
        };
        writeln!(
            f,
            "frames: acquired {}  processed {}  dropped {} (channel full {}, late {})  {:.1} fps over {:.1} s",
            self.acquired,
            self.processed,
            self.dropped(),
            self.dropped_channel_full,
            self.dropped_late,
            fps,
            self.elapsed_s
        )?;
        writeln!(
            f,
            "lost before acquisition: pool exhausted {}  camera incomplete {} (missing packets {}, timeouts {}, size mismatch {}, other {})  frame-id gaps {}",
            self.pool_exhausted,
            self.camera_incomplete,
            self.camera.missing_packets,
            self.camera.buffer_timeouts,
            self.camera.size_mismatch,
            self.camera.other_incomplete,
            self.frame_id_gaps
        )?;
        writeln!(
            f,
            "camera errors {}  device lost {}  reconnects {}  wait timeouts {}  results dropped {}",
            self.camera_errors,
            self.device_lost,
            self.reconnects,
            self.timeouts,
            self.results_dropped
        )?;
        if self.unmatched_stale
            + self.unmatched_unexpected
            + self.missing_frames
            + self.trigger_count_jumps
            > 0
        {
            writeln!(
                f,
                "trigger matching: stale frames dropped {}  unexpected frames dropped {}  \
                 triggers without a frame {}  trigger-count jumps {}",
                self.unmatched_stale,
                self.unmatched_unexpected,
                self.missing_frames,
                self.trigger_count_jumps
            )?;
        }
        if let Some(ms) = self.stop_ms {
            writeln!(
                f,
                "stopped in {ms:.0} ms, {} queued frames discarded",
                self.discarded_at_stop
            )?;
        }
        writeln!(f, "latency hand-off     {}", self.handoff)?;
        writeln!(f, "  of which parked    {}", self.handoff_parked)?;
        writeln!(f, "latency send         {}", self.send)?;
        writeln!(f, "latency queue age    {}", self.queue_age)?;
        writeln!(f, "latency processing   {}", self.process)?;
        write!(f, "latency end to end   {}", self.total)?;
        if self.trigger_to_frame.count > 0 {
            write!(f, "\nlatency trigger→frame {}", self.trigger_to_frame)?;
        }
        if let Some(rt) = &self.realtime {
            write!(f, "\nprocessing thread: {}; {}", rt.affinity, rt.scheduling)?;
        }
        if let Some(rt) = &self.realtime_worker {
            write!(
                f,
                "\nprocessing worker thread: {}; {}",
                rt.affinity, rt.scheduling
            )?;
        }
        if let Some(rt) = &self.realtime_acquire {
            write!(
                f,
                "\nacquisition thread: {}; {}",
                rt.affinity, rt.scheduling
            )?;
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn buckets_bound_their_values() {
        for ns in [
            0u64,
            1,
            15,
            16,
            17,
            100,
            1000,
            12_345,
            1_000_000,
            987_654_321,
        ] {
            let b = bucket_of(ns);
            assert!(bucket_upper(b) >= ns, "ns {ns} bucket {b}");
            if b > 0 {
                assert!(bucket_upper(b - 1) < ns, "ns {ns} bucket {b}");
            }
        }
    }

    #[test]
    fn percentiles_of_known_samples() {
        let h = LatencyHistogram::default();
        for us in 1..=100u64 {
            h.record(Duration::from_micros(us));
        }
        let s = h.summary();
        assert_eq!(s.count, 100);
        assert!((s.p50_us - 50.0).abs() <= 50.0 * 0.07, "p50 {}", s.p50_us);
        assert!((s.p99_us - 99.0).abs() <= 99.0 * 0.07, "p99 {}", s.p99_us);
        assert_eq!(s.max_us, 100.0);
        assert!((s.mean_us - 50.5).abs() < 1e-9);
    }
}

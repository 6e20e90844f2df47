//! The frame path: acquisition thread → bounded channel → real-time processing thread → results
//! channel → sinks, with drop accounting and per-stage latency statistics. Takes frames from a
//! `driver::camera::Camera` through its trait only and knows nothing of backends; the
//! measurement plugs in through `vision::pipeline`'s pub API only (`measure.rs`).

use crate::driver::camera::{Camera, CameraError, Frame, FrameMeta};
use crossbeam_channel::{Receiver, TrySendError};
use std::io::IsTerminal;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

pub mod exposure;
pub mod rt;
pub mod stats;

pub use exposure::{Exposure, ExposureMatcher, Match, Triggered};
pub use stats::{FrameStats, LatencyHistogram, LatencySummary, StatsReport};

/// Work done on each frame in the real-time thread (the measurement pipeline plugs in here).
pub trait Processor: Send + 'static {
    /// What each frame yields.
    type Output: Send + 'static;
    /// Processes one frame; the frame's buffer goes back to the pool after this returns.
    fn process(&mut self, frame: &Frame) -> Self::Output;

    /// Called once on the processing thread before its first frame, with how the processor's
    /// own worker threads are to be made (their core and SCHED_FIFO priority, from the
    /// config); returns what the worker got, if the processor has one.
    fn on_start(&mut self, _worker: &WorkerPlan) -> Option<rt::RtStatus> {
        None
    }
}

/// How a processor's worker threads are to be set up (see [`Processor::on_start`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct WorkerPlan {
    /// Core to pin the worker to (None: not pinned).
    pub core: Option<usize>,
    /// SCHED_FIFO priority for the worker (None: normal scheduling).
    pub fifo_priority: Option<i32>,
}

impl<F, O> Processor for F
where
    F: FnMut(&Frame) -> O + Send + 'static,
    O: Send + 'static,
{
    type Output = O;
    fn process(&mut self, frame: &Frame) -> O {
        self(frame)
    }
}

/// A processor that does nothing (benchmarks of the frame path itself).
#[derive(Debug, Default, Clone, Copy)]
pub struct NoopProcessor;

impl Processor for NoopProcessor {
    type Output = ();
    fn process(&mut self, _frame: &Frame) {}
}

/// A processor that spins for a fixed time per frame (stand-in load with a known cost).
#[derive(Debug, Clone, Copy)]
pub struct BusyWaitProcessor {
    /// Time spent per frame.
    pub per_frame: Duration,
}

impl Processor for BusyWaitProcessor {
    type Output = ();
    fn process(&mut self, frame: &Frame) {
        let t = Instant::now();
        let mut acc = 0u64;
        while t.elapsed() < self.per_frame {
            acc = acc.wrapping_add(frame.bytes().first().copied().unwrap_or(0) as u64);
            std::hint::spin_loop();
        }
        std::hint::black_box(acc);
    }
}

/// One processed frame, as sent to the sinks.
#[derive(Debug, Clone)]
pub struct Processed<O> {
    /// The frame's metadata (the pixels are already back in the pool).
    pub meta: FrameMeta,
    /// The processor's output.
    pub output: O,
    /// Host receive of the frame → result ready.
    pub latency: Duration,
}

/// Something the acquisition thread reports besides frames.
#[derive(Debug, Clone, PartialEq)]
pub enum AcqEvent {
    /// The device was lost; acquisition will retry.
    DeviceLost(String),
    /// Acquisition resumed after device loss.
    Reconnected(String),
    /// A camera error (the frame path goes on).
    CameraError(String),
    /// The camera stopped for good (end of stream or a fatal error).
    Ended(String),
}

/// Settings of the frame path.
#[derive(Debug, Clone)]
pub struct AcquireConfig {
    /// Capacity of the channel to the processing thread (frames).
    pub channel_capacity: usize,
    /// Capacity of the results channel.
    pub results_capacity: usize,
    /// How long one wait for a camera frame may take.
    pub frame_timeout: Duration,
    /// Stop after this many acquired frames.
    pub max_frames: Option<u64>,
    /// Drop frames older than this when processing could start (counted as late).
    pub late_after: Option<Duration>,
    /// Core to pin the processing thread to (None by default; see [`AcquireConfig::realtime`]).
    pub pin_core: Option<usize>,
    /// Core to pin the processor's worker thread to (off the processing thread's core).
    pub worker_core: Option<usize>,
    /// SCHED_FIFO priority to ask for the processor's worker thread.
    pub worker_fifo_priority: Option<i32>,
    /// Core to pin the acquisition thread to (keep it off the processing thread's core).
    pub acquire_core: Option<usize>,
    /// SCHED_FIFO priority to ask for the acquisition thread (so no ordinary task delays the
    /// camera's hand-off; keep it below the processing thread's).
    pub acquire_fifo_priority: Option<i32>,
    /// Longest time the processing thread spins on the channel before it parks (0: park at
    /// once). The spin adapts to the frame interval: at most twice the recent mean gap.
    pub spin_before_park: Duration,
    /// SCHED_FIFO priority to ask for the processing thread (None by default).
    pub fifo_priority: Option<i32>,
    /// Fire a software trigger before each frame wait.
    pub software_trigger: bool,
    /// Pause between reconnection attempts after device loss.
    pub reconnect_interval: Duration,
    /// Print the counters every this often on stderr when it is a terminal.
    pub progress_every: Option<Duration>,
}

impl AcquireConfig {
    /// Real-time scheduling on: the processing thread pinned to the last core at SCHED_FIFO 50,
    /// the processor's worker pinned to the core before it at SCHED_FIFO 49 (where the OS
    /// permits; what it got is in the report).
    pub fn realtime(self) -> AcquireConfig {
        let ncpu = std::thread::available_parallelism()
            .map(|n| n.get())
            .unwrap_or(1);
        let last = ncpu.saturating_sub(1);
        AcquireConfig {
            pin_core: Some(last),
            fifo_priority: Some(50),
            worker_core: (ncpu > 1).then(|| last - 1),
            worker_fifo_priority: Some(49),
            ..self
        }
    }

    /// True if any real-time scheduling (pinning or SCHED_FIFO) is asked for.
    pub fn is_realtime(&self) -> bool {
        self.pin_core.is_some()
            || self.fifo_priority.is_some()
            || self.worker_core.is_some()
            || self.worker_fifo_priority.is_some()
            || self.acquire_core.is_some()
            || self.acquire_fifo_priority.is_some()
    }
}

impl Default for AcquireConfig {
    /// Plain threads: nothing pinned, normal scheduling.
    fn default() -> Self {
        AcquireConfig {
            channel_capacity: 4,
            results_capacity: 256,
            frame_timeout: Duration::from_millis(1000),
            max_frames: None,
            late_after: None,
            pin_core: None,
            worker_core: None,
            worker_fifo_priority: None,
            acquire_core: None,
            acquire_fifo_priority: None,
            spin_before_park: Duration::from_micros(1000),
            fifo_priority: None,
            software_trigger: false,
            reconnect_interval: Duration::from_millis(500),
            progress_every: Some(Duration::from_secs(3)),
        }
    }
}

/// Hook run before each frame wait (e.g. send the laser controller's TRIGGER: laser strobe plus
/// camera trigger line); gets the frame count so far and tells what exposure it caused. An
/// error is counted as a camera error and that frame is not waited for. Each frame that comes
/// is matched to that exposure ([`ExposureMatcher`]) and takes its laser state; a frame that
/// does not match is dropped and counted by cause.
pub type TriggerHook = Box<dyn FnMut(u64) -> Result<Exposure, String> + Send>;

struct Job {
    frame: Frame,
    sent_at: Instant,
}

/// The processing thread's wait for the next frame: spin on `try_recv` for a bounded, adaptive
/// time (a parked thread takes tens to hundreds of µs to wake), then park in `recv`.
struct SpinThenPark {
    max_spin: Duration,
    last_arrival: Option<Instant>,
    mean_gap_ns: f64,
}

impl SpinThenPark {
    fn new(max_spin: Duration) -> SpinThenPark {
        SpinThenPark {
            max_spin,
            last_arrival: None,
            mean_gap_ns: max_spin.as_nanos() as f64,
        }
    }

    /// The next job and whether it was waited for parked, or `None` once the sender is gone.
    fn recv<T>(&mut self, rx: &Receiver<T>) -> Option<(T, bool)> {
        let budget = self
            .max_spin
            .min(Duration::from_nanos((2.0 * self.mean_gap_ns) as u64));
        let t0 = Instant::now();
        let got = loop {
            match rx.try_recv() {
                Ok(v) => break Some((v, false)),
                Err(crossbeam_channel::TryRecvError::Disconnected) => break None,
                Err(crossbeam_channel::TryRecvError::Empty) => {
                    if t0.elapsed() >= budget {
                        break rx.recv().ok().map(|v| (v, true));
                    }
                    std::hint::spin_loop();
                }
            }
        };
        let now = Instant::now();
        if let Some(prev) = self.last_arrival.replace(now) {
            let gap = (now - prev).as_nanos() as f64;
            self.mean_gap_ns += (gap - self.mean_gap_ns) / 16.0;
        }
        got
    }
}

/// The longest single wait for a frame, so that a stop request is seen within it.
pub const STOP_SLICE: Duration = Duration::from_millis(100);

/// How long the acquisition thread waits for the processing thread to be ready at start.
const READY_WAIT: Duration = Duration::from_secs(10);

/// The processing thread's one park on the empty job channel at start (long enough that
/// crossbeam's spin-then-yield phase ends and the receiver really registers and parks).
const WARM_PARK: Duration = Duration::from_millis(5);

/// A running frame path.
pub struct FramePath<O> {
    stop: Arc<AtomicBool>,
    abort: Arc<AtomicBool>,
    stats: Arc<FrameStats>,
    camera_counters: Arc<Mutex<crate::driver::camera::CameraCounters>>,
    rt_status: Arc<Mutex<Option<rt::RtStatus>>>,
    acq_rt_status: Arc<Mutex<Option<rt::RtStatus>>>,
    worker_rt_status: Arc<Mutex<Option<rt::RtStatus>>>,
    results: Receiver<Processed<O>>,
    events: Receiver<AcqEvent>,
    acq: Option<JoinHandle<Box<dyn Camera>>>,
    proc_: Option<JoinHandle<()>>,
    progress: Option<JoinHandle<()>>,
    started: Instant,
}

impl<O: Send + 'static> FramePath<O> {
    /// Starts the camera and the acquisition and processing threads.
    pub fn start<P>(
        mut camera: Box<dyn Camera>,
        mut processor: P,
        config: AcquireConfig,
        mut trigger_hook: Option<TriggerHook>,
    ) -> Result<FramePath<O>, CameraError>
    where
        P: Processor<Output = O>,
    {
        camera.start()?;
        let stop = Arc::new(AtomicBool::new(false));
        let abort = Arc::new(AtomicBool::new(false));
        let stats = Arc::new(FrameStats::default());
        let camera_counters = Arc::new(Mutex::new(camera.counters()));
        let rt_status = Arc::new(Mutex::new(None));
        let acq_rt_status = Arc::new(Mutex::new(None));
        let worker_rt_status = Arc::new(Mutex::new(None));
        let (job_tx, job_rx) = crossbeam_channel::bounded::<Job>(config.channel_capacity.max(1));
        let (res_tx, res_rx) = crossbeam_channel::bounded(config.results_capacity.max(1));
        let (ev_tx, ev_rx) = crossbeam_channel::bounded(256);
        // The processing thread says it is ready (its worker made, its blocking machinery
        // warmed) before the acquisition thread hands it the first frame.
        let (ready_tx, ready_rx) = crossbeam_channel::bounded::<()>(1);

        // Acquisition thread: never blocks on the consumer.
        let acq = {
            let stop = stop.clone();
            let stats = stats.clone();
            let cc = camera_counters.clone();
            let acq_rt = acq_rt_status.clone();
            let cfg = config.clone();
            std::thread::Builder::new()
                .name("tg-acquire".into())
                .spawn(move || {
                    if cfg.acquire_core.is_some() || cfg.acquire_fifo_priority.is_some() {
                        let status = rt::make_realtime(cfg.acquire_core, cfg.acquire_fifo_priority);
                        if let Ok(mut s) = acq_rt.lock() {
                            *s = Some(status);
                        }
                    }
                    // Until the processing thread is ready (or gone: then the channel is
                    // disconnected and the loop below ends at the first send); the camera's own
                    // queue holds the frames meanwhile. Bounded, so a processor whose start
                    // hangs cannot hold the acquisition for ever.
                    let _ = ready_rx.recv_timeout(READY_WAIT);
                    let mut last_seq: Option<u64> = None;
                    let mut acquired = 0u64;
                    let mut trigger_at: Option<Instant> = None;
                    let mut pending: Option<Triggered> = None;
                    let mut matcher = ExposureMatcher::default();
                    let mut last_count: Option<u32> = None;
                    let mut wait_started: Option<Instant> = None;
                    let mut publish_at = Instant::now();
                    let ev = |e: AcqEvent| {
                        let _ = ev_tx.try_send(e);
                    };
                    if trigger_hook.is_some() {
                        // Frames already queued before the first trigger were not triggered by
                        // this host: dropped, so the first trigger cannot take one of them.
                        for _ in 0..4096 {
                            match camera.next_frame(Duration::from_millis(2)) {
                                Ok(_) => {
                                    stats.unmatched_unexpected.fetch_add(1, Ordering::Relaxed);
                                }
                                Err(_) => break,
                            }
                        }
                    }
                    while !stop.load(Ordering::Relaxed) {
                        if cfg.max_frames.is_some_and(|m| acquired >= m) {
                            break;
                        }
                        if trigger_at.is_none() {
                            let mut exposure = None;
                            if let Some(h) = trigger_hook.as_mut() {
                                let t = Instant::now();
                                match h(acquired) {
                                    Ok(e) => exposure = Some(e),
                                    Err(e) => {
                                        stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                                        ev(AcqEvent::CameraError(e));
                                        std::thread::sleep(Duration::from_millis(10));
                                        continue;
                                    }
                                }
                                trigger_at = Some(t);
                            }
                            if cfg.software_trigger {
                                match camera.software_trigger() {
                                    Ok(()) => {
                                        trigger_at.get_or_insert_with(Instant::now);
                                    }
                                    Err(e) => {
                                        stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                                        ev(AcqEvent::CameraError(e.to_string()));
                                    }
                                }
                            }
                            if let (Some(e), Some(from)) = (exposure, trigger_at) {
                                // The controller's count must step by one per trigger: a jump
                                // is a trigger this host did not send (or a reset).
                                if let (Some(c), Some(prev)) = (e.trigger_count, last_count) {
                                    if c != prev.wrapping_add(1) {
                                        stats.trigger_count_jumps.fetch_add(1, Ordering::Relaxed);
                                        matcher.reset();
                                    }
                                }
                                last_count = e.trigger_count.or(last_count);
                                pending = Some(Triggered {
                                    exposure: e,
                                    from: e.sent.map_or(from, |s| s.max(from)),
                                    to: Instant::now(),
                                });
                            }
                        }
                        // Waited in slices, so a stop request is seen within STOP_SLICE.
                        let waited = match wait_started {
                            Some(t) => Instant::now().saturating_duration_since(t),
                            None => {
                                wait_started = Some(Instant::now());
                                Duration::ZERO
                            }
                        };
                        let slice = cfg.frame_timeout.saturating_sub(waited).min(STOP_SLICE);
                        let got = camera.next_frame(slice);
                        if matches!(got, Err(CameraError::Timeout { .. }))
                            && waited + slice < cfg.frame_timeout
                        {
                            continue;
                        }
                        let wait_began = wait_started.take();
                        match got {
                            Ok(mut frame) => {
                                if let Some(p) = pending {
                                    match matcher.check(&p, frame.meta().device_timestamp_ns) {
                                        Match::Matched => {
                                            frame.set_laser(p.exposure.laser);
                                            pending = None;
                                        }
                                        Match::Stale => {
                                            // Not this trigger's frame: dropped, and the wait
                                            // for the right one goes on (its timeout kept).
                                            stats.unmatched_stale.fetch_add(1, Ordering::Relaxed);
                                            wait_started = wait_began;
                                            continue;
                                        }
                                        Match::Unexpected => {
                                            stats
                                                .unmatched_unexpected
                                                .fetch_add(1, Ordering::Relaxed);
                                            wait_started = wait_began;
                                            continue;
                                        }
                                    }
                                } else if trigger_hook.is_some() {
                                    // A frame with no trigger outstanding.
                                    stats.unmatched_unexpected.fetch_add(1, Ordering::Relaxed);
                                    continue;
                                }
                                if let Some(t) = trigger_at.take() {
                                    stats.trigger_to_frame.record(t.elapsed());
                                }
                                acquired += 1;
                                stats.acquired.fetch_add(1, Ordering::Relaxed);
                                let seq = frame.meta().seq;
                                if let Some(prev) = last_seq {
                                    if seq > prev + 1 {
                                        stats
                                            .frame_id_gaps
                                            .fetch_add(seq - prev - 1, Ordering::Relaxed);
                                    }
                                }
                                last_seq = Some(seq);
                                let sent_at = Instant::now();
                                let job = Job { frame, sent_at };
                                match job_tx.try_send(job) {
                                    Ok(()) => stats.send.record(sent_at.elapsed()),
                                    Err(TrySendError::Full(job)) => {
                                        // Newest frame dropped; its buffer returns right here.
                                        drop(job);
                                        stats.dropped_channel_full.fetch_add(1, Ordering::Relaxed);
                                    }
                                    Err(TrySendError::Disconnected(_)) => break,
                                }
                            }
                            Err(CameraError::Timeout { .. }) => {
                                trigger_at = None;
                                if pending.take().is_some() {
                                    stats.missing_frames.fetch_add(1, Ordering::Relaxed);
                                }
                                stats.timeouts.fetch_add(1, Ordering::Relaxed);
                            }
                            Err(CameraError::Incomplete { frame_id, .. }) => {
                                stats.camera_incomplete.fetch_add(1, Ordering::Relaxed);
                                trigger_at = None;
                                pending = None;
                                if let Some(prev) = last_seq {
                                    if frame_id > prev + 1 {
                                        stats
                                            .frame_id_gaps
                                            .fetch_add(frame_id - prev - 1, Ordering::Relaxed);
                                    }
                                }
                                last_seq = Some(frame_id);
                            }
                            Err(CameraError::PoolExhausted { frames_lost, .. }) => {
                                trigger_at = None;
                                pending = None;
                                stats
                                    .pool_exhausted
                                    .fetch_add(frames_lost, Ordering::Relaxed);
                            }
                            Err(CameraError::DeviceLost { id, detail }) => {
                                stats.device_lost.fetch_add(1, Ordering::Relaxed);
                                stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                                ev(AcqEvent::DeviceLost(format!(
                                    "camera {id}: device lost: {detail}"
                                )));
                                trigger_at = None;
                                pending = None;
                                while !stop.load(Ordering::Relaxed) {
                                    std::thread::sleep(cfg.reconnect_interval);
                                    match camera.reconnect() {
                                        Ok(()) => {
                                            stats.reconnects.fetch_add(1, Ordering::Relaxed);
                                            last_seq = None;
                                            matcher.reset();
                                            ev(AcqEvent::Reconnected(format!(
                                                "camera {id}: acquisition resumed"
                                            )));
                                            break;
                                        }
                                        Err(_) => continue,
                                    }
                                }
                            }
                            Err(CameraError::EndOfStream { id }) => {
                                ev(AcqEvent::Ended(format!("camera {id}: end of stream")));
                                break;
                            }
                            Err(e @ CameraError::NotStarted { .. }) => {
                                stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                                ev(AcqEvent::Ended(e.to_string()));
                                break;
                            }
                            Err(e) => {
                                trigger_at = None;
                                pending = None;
                                stats.camera_errors.fetch_add(1, Ordering::Relaxed);
                                ev(AcqEvent::CameraError(e.to_string()));
                                std::thread::sleep(Duration::from_millis(10));
                            }
                        }
                        if publish_at.elapsed() > Duration::from_millis(200) {
                            if let Ok(mut c) = cc.lock() {
                                *c = camera.counters();
                            }
                            publish_at = Instant::now();
                        }
                    }
                    let _ = camera.stop();
                    if let Ok(mut c) = cc.lock() {
                        *c = camera.counters();
                    }
                    camera
                })
                .map_err(|e| CameraError::Device {
                    id: "frame path".into(),
                    what: "spawn acquisition thread".into(),
                    detail: e.to_string(),
                })?
        };

        // Real-time processing thread.
        let proc_ = {
            let stats = stats.clone();
            let rt_status = rt_status.clone();
            let worker_rt = worker_rt_status.clone();
            let abort = abort.clone();
            let cfg = config.clone();
            std::thread::Builder::new()
                .name("tg-process".into())
                .spawn(move || {
                    let status = rt::make_realtime(cfg.pin_core, cfg.fifo_priority);
                    if let Ok(mut s) = rt_status.lock() {
                        *s = Some(status);
                    }
                    // The processor's worker is made once, here, before the first frame.
                    let plan = WorkerPlan {
                        core: cfg.worker_core,
                        fifo_priority: cfg.worker_fifo_priority,
                    };
                    let worker_status = processor.on_start(&plan);
                    if let Ok(mut s) = worker_rt.lock() {
                        *s = worker_status;
                    }
                    // One park on the (still empty) job channel now, not at the first empty
                    // moment mid-run: crossbeam makes this thread's blocking context and grows
                    // the channel's waiter list the first time a receiver parks (once each,
                    // never again), so no allocation of that first park falls among the
                    // frames. Nothing is sent before `ready_tx` is, so nothing is lost here.
                    // (A job can only be there if the acquisition stopped waiting for us.)
                    let mut first = match job_rx.recv_timeout(WARM_PARK) {
                        Ok(job) => Some(job),
                        Err(crossbeam_channel::RecvTimeoutError::Timeout) => None,
                        Err(crossbeam_channel::RecvTimeoutError::Disconnected) => return,
                    };
                    let _ = ready_tx.send(());
                    drop(ready_tx);
                    let mut waiter = SpinThenPark::new(cfg.spin_before_park);
                    loop {
                        let (job, parked) = match first.take() {
                            Some(job) => (job, true),
                            None => match waiter.recv(&job_rx) {
                                Some(next) => next,
                                None => break,
                            },
                        };
                        if abort.load(Ordering::Relaxed) {
                            // A shutdown: what is queued is returned to the pool unprocessed.
                            stats.discarded_at_stop.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        let now = Instant::now();
                        stats.handoff.record(now - job.sent_at);
                        if parked {
                            stats.handoff_parked.record(now - job.sent_at);
                        }
                        let age = now.saturating_duration_since(job.frame.meta().host_timestamp);
                        stats.queue_age.record(age);
                        if cfg.late_after.is_some_and(|l| age > l) {
                            stats.dropped_late.fetch_add(1, Ordering::Relaxed);
                            continue;
                        }
                        let meta = *job.frame.meta();
                        let t0 = Instant::now();
                        let output = processor.process(&job.frame);
                        stats.process.record(t0.elapsed());
                        // The buffer goes back to its pool (or driver queue) only now.
                        drop(job);
                        let latency = meta.host_timestamp.elapsed();
                        stats.total.record(latency);
                        stats.processed.fetch_add(1, Ordering::Relaxed);
                        let p = Processed {
                            meta,
                            output,
                            latency,
                        };
                        if let Err(TrySendError::Full(_)) = res_tx.try_send(p) {
                            stats.results_dropped.fetch_add(1, Ordering::Relaxed);
                        }
                    }
                })
                .map_err(|e| CameraError::Device {
                    id: "frame path".into(),
                    what: "spawn processing thread".into(),
                    detail: e.to_string(),
                })?
        };

        let started = Instant::now();
        let progress = match config.progress_every {
            Some(every) if std::io::stderr().is_terminal() => {
                let stop = stop.clone();
                let stats = stats.clone();
                std::thread::Builder::new()
                    .name("tg-progress".into())
                    .spawn(move || {
                        let mut next = Instant::now() + every;
                        while !stop.load(Ordering::Relaxed) {
                            std::thread::sleep(Duration::from_millis(100));
                            if Instant::now() >= next {
                                let mut r = stats.report();
                                r.elapsed_s = started.elapsed().as_secs_f64();
                                tracing::info!("{r}");
                                next += every;
                            }
                        }
                    })
                    .ok()
            }
            _ => None,
        };

        Ok(FramePath {
            stop,
            abort,
            stats,
            camera_counters,
            rt_status,
            acq_rt_status,
            worker_rt_status,
            results: res_rx,
            events: ev_rx,
            acq: Some(acq),
            proc_: Some(proc_),
            progress,
            started,
        })
    }

    /// Results of processed frames, in order.
    pub fn results(&self) -> &Receiver<Processed<O>> {
        &self.results
    }

    /// Events of the acquisition thread (device lost, reconnected, errors, end).
    pub fn events(&self) -> &Receiver<AcqEvent> {
        &self.events
    }

    /// True once the acquisition thread has ended (frame limit, end of stream, fatal error).
    pub fn acquisition_finished(&self) -> bool {
        self.acq.as_ref().is_none_or(|h| h.is_finished())
    }

    /// Counters and latencies so far.
    pub fn report(&self) -> StatsReport {
        let mut r = self.stats.report();
        if let Ok(c) = self.camera_counters.lock() {
            r.camera = *c;
        }
        if let Ok(s) = self.rt_status.lock() {
            r.realtime = s.clone();
        }
        if let Ok(s) = self.acq_rt_status.lock() {
            r.realtime_acquire = s.clone();
        }
        if let Ok(s) = self.worker_rt_status.lock() {
            r.realtime_worker = s.clone();
        }
        r.elapsed_s = self.started.elapsed().as_secs_f64();
        r
    }

    /// Asks the acquisition thread to stop, waits for both threads (the processing thread
    /// finishes the frames already queued), and gives back the camera.
    pub fn stop(mut self) -> (Option<Box<dyn Camera>>, StatsReport) {
        let t0 = Instant::now();
        self.stop.store(true, Ordering::Relaxed);
        let (cam, mut r) = self.join();
        r.stop_ms = Some(t0.elapsed().as_secs_f64() * 1e3);
        (cam, r)
    }

    /// Stops at once (a shutdown request): acquisition ends within [`STOP_SLICE`] plus the
    /// frame in hand, frames still queued are discarded unprocessed (counted in
    /// `discarded_at_stop`), and the camera is given back.
    pub fn abort(mut self) -> (Option<Box<dyn Camera>>, StatsReport) {
        let t0 = Instant::now();
        self.abort.store(true, Ordering::Relaxed);
        self.stop.store(true, Ordering::Relaxed);
        let (cam, mut r) = self.join();
        r.stop_ms = Some(t0.elapsed().as_secs_f64() * 1e3);
        (cam, r)
    }

    /// Waits until acquisition ends by itself (frame limit or end of stream), then stops.
    pub fn wait(mut self) -> (Option<Box<dyn Camera>>, StatsReport) {
        let cam = self.acq.take().and_then(|h| h.join().ok());
        self.stop.store(true, Ordering::Relaxed);
        let (_, r) = self.join();
        (cam, r)
    }

    fn join(&mut self) -> (Option<Box<dyn Camera>>, StatsReport) {
        let cam = self.acq.take().and_then(|h| h.join().ok());
        if let Some(h) = self.proc_.take() {
            let _ = h.join();
        }
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.progress.take() {
            let _ = h.join();
        }
        (cam, self.report())
    }
}

impl<O> Drop for FramePath<O> {
    fn drop(&mut self) {
        self.stop.store(true, Ordering::Relaxed);
        if let Some(h) = self.acq.take() {
            let _ = h.join();
        }
        if let Some(h) = self.proc_.take() {
            let _ = h.join();
        }
        if let Some(h) = self.progress.take() {
            let _ = h.join();
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn realtime_scheduling_is_off_by_default_and_on_when_asked() {
        let d = AcquireConfig::default();
        assert!(!d.is_realtime(), "default config asks for real-time: {d:?}");
        assert_eq!((d.pin_core, d.fifo_priority), (None, None));
        assert_eq!((d.worker_core, d.worker_fifo_priority), (None, None));
        let r = AcquireConfig::default().realtime();
        assert!(r.is_realtime());
        let ncpu = std::thread::available_parallelism().map_or(1, |n| n.get());
        assert_eq!(r.pin_core, Some(ncpu - 1));
        assert_eq!(r.fifo_priority, Some(50));
        if ncpu > 1 {
            let w = r.worker_core.expect("a worker core");
            assert_ne!(Some(w), r.pin_core, "the worker has its own core");
        }
        assert!(r.worker_fifo_priority < r.fifo_priority);
        // The other settings are kept.
        let r2 = AcquireConfig {
            channel_capacity: 7,
            ..AcquireConfig::default()
        }
        .realtime();
        assert_eq!(r2.channel_capacity, 7);
    }
}

//! Allocations per frame in steady state on the frame path (pool → channel → processing
//! thread → results channel), counted by a global allocator that counts every allocation of
//! this test binary: with a do-nothing processor and with the real measurement pipeline
//! measuring each pooled frame in place (`MeasureProcessor`, `Pipeline::measure_view`), then
//! that pipeline called directly with its allocations split by stage
//! (`Pipeline::set_stage_counter`).
//! One test only, so no other test's allocations fall into the counted window.

mod acquire_support;
mod alloc_support;

use acquire_support::{quiet, replay, twin_capture};
use alloc_support::allocations;
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use threadgauge::acquire::rt::RtStatus;
use threadgauge::acquire::{FramePath, NoopProcessor, Processor, WorkerPlan};
use threadgauge::app::processor::MeasureProcessor;
use threadgauge::base::FrameImage;
use threadgauge::capture::Capture;
use threadgauge::driver::camera::replay::Pacing;
use threadgauge::driver::camera::Frame;
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::ThreadForm;
use threadgauge::vision::pipeline::{FrameView, Pipeline, PipelineOptions, StageCounts};

/// What a counted run saw between the `warm_up`-th and the last processed frame.
#[derive(Debug, Default)]
struct Window {
    /// Frames processed in the window.
    frames: AtomicU64,
    /// Allocations by any thread of the binary in the window.
    total: AtomicU64,
    /// Allocations made inside the processor in the window.
    in_processor: AtomicU64,
}

/// Wraps a processor: opens the window at frame `warm_up`, closes it at `warm_up + frames`,
/// and counts the allocations the processor itself makes in between.
struct Counted<P> {
    inner: P,
    k: u64,
    warm_up: u64,
    frames: u64,
    opened_at: u64,
    in_processor: u64,
    window: Arc<Window>,
}

impl<P: Processor> Processor for Counted<P> {
    type Output = P::Output;
    fn on_start(&mut self, plan: &WorkerPlan) -> Option<RtStatus> {
        self.inner.on_start(plan)
    }
    fn process(&mut self, frame: &Frame) -> P::Output {
        if self.k == self.warm_up {
            self.opened_at = allocations();
        }
        let before = allocations();
        let out = self.inner.process(frame);
        let inside = allocations() - before;
        if self.k >= self.warm_up && self.k < self.warm_up + self.frames {
            self.in_processor += inside;
        }
        self.k += 1;
        if self.k == self.warm_up + self.frames {
            let now = allocations();
            self.window.frames.store(self.frames, Ordering::SeqCst);
            self.window
                .total
                .store(now - self.opened_at, Ordering::SeqCst);
            self.window
                .in_processor
                .store(self.in_processor, Ordering::SeqCst);
        }
        out
    }
}

/// Runs the frame path until the window has closed (at most 60 s), then stops it.
fn counted_run<P: Processor>(
    cap: &std::path::Path,
    pacing: Pacing,
    inner: P,
    warm_up: u64,
    frames: u64,
) -> (Arc<Window>, threadgauge::acquire::StatsReport) {
    let window = Arc::new(Window::default());
    let processor = Counted {
        inner,
        k: 0,
        warm_up,
        frames,
        opened_at: 0,
        in_processor: 0,
        window: window.clone(),
    };
    let path = FramePath::start(
        replay(cap, pacing, 16),
        processor,
        threadgauge::acquire::AcquireConfig {
            channel_capacity: 4,
            results_capacity: 4096,
            max_frames: None,
            ..quiet(0)
        },
        None,
    )
    .expect("start the frame path");
    let t0 = std::time::Instant::now();
    while window.frames.load(Ordering::SeqCst) == 0 && t0.elapsed().as_secs() < 60 {
        std::thread::sleep(std::time::Duration::from_millis(20));
    }
    let (_, r) = path.stop();
    (window, r)
}

#[test]
fn frame_path_allocates_nothing_per_frame_in_steady_state() {
    let tmp = tempfile::tempdir().expect("temp dir");

    // Do-nothing processor on a replayed capture (the frame size does not change what is
    // allocated; the 1440x1080 rate is the benchmark's business).
    let cap = acquire_support::indexed_capture(tmp.path(), 8, 320, 240);
    let (w, r) = counted_run(&cap, Pacing::FixedRate(1000.0), NoopProcessor, 100, 1000);
    let (frames, total) = (
        w.frames.load(Ordering::SeqCst),
        w.total.load(Ordering::SeqCst),
    );
    println!("do-nothing: {total} allocations over {frames} processed frames\n{r}");
    assert_eq!(frames, 1000, "the window closed: {r}");
    // The first park of a thread on a crossbeam channel allocates (its blocking context, the
    // channel's waiter list): the frame path makes the processing thread park once before the
    // first frame, so not even that falls inside the window, on a loaded machine either.
    assert_eq!(
        total, 0,
        "allocations on the frame path in steady state ({total} over {frames} frames): {r}"
    );
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");

    // The real pipeline measuring the twin's frames in place, at 200 fps (frames it cannot
    // keep up with are dropped and counted).
    let twin = tmp.path().join("twin");
    let pipeline = twin_capture(&twin, 2);
    let (w, r) = counted_run(
        &twin,
        Pacing::FixedRate(200.0),
        MeasureProcessor::new(pipeline),
        5,
        20,
    );
    let frames = w.frames.load(Ordering::SeqCst);
    let total = w.total.load(Ordering::SeqCst);
    let inside = w.in_processor.load(Ordering::SeqCst);
    println!(
        "real pipeline: {total} allocations over {frames} processed frames, {inside} of them \
         inside the pipeline ({:.1} per frame), {} by the frame path\n{r}",
        inside as f64 / frames.max(1) as f64,
        total - inside
    );
    assert_eq!(frames, 20, "the window closed: {r}");
    assert_eq!(
        total - inside,
        0,
        "the frame path around the pipeline allocated: {r}"
    );
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");

    assert!(
        inside <= PIPELINE_BOUND * frames,
        "the real pipeline allocated {inside} times over {frames} frames in steady state, more \
         than {PIPELINE_BOUND} per frame"
    );

    // The same pipeline called directly on the twin's frames, split by stage, without and
    // with a laser-off background (a uniform 3 DN frame, replaced twice).
    let split = stage_split(&twin, 5, 20);
    println!(
        "real pipeline by stage, most per frame: without background {:?}; with background {:?}; \
         replacing the background: {} allocations",
        split.plain, split.background, split.background_reset
    );
    for (what, c) in [("without", split.plain), ("with", split.background)] {
        assert!(
            (c.extract, c.stereo, c.triangulate) == (0, 0, 0),
            "extraction, stereo and triangulation allocate nothing per frame in steady state \
             ({what} background): {c:?}"
        );
        assert!(
            c.params <= PARAMS_BOUND && c.total <= PARAMS_BOUND,
            "pipeline allocations per frame ({what} background) above the parameter stage's \
             {PARAMS_BOUND}: {c:?}"
        );
    }
    assert_eq!(
        split.background_reset, 0,
        "a new laser-off background of the same size reuses the pipeline's copy"
    );
}

/// Allocations per frame of handing the second face group to the pipeline's persistent worker
/// (`base::par::Pool::join`: the job's box, and one block of the pool's injector queue every
/// 63 hand-offs). No thread is spawned per frame any more (it was 4-6 allocations per spawn,
/// two spawns per frame).
const JOIN_ALLOCS: u64 = 2;

/// Allocations per frame the parameter stage may make in steady state: 2 measured, the
/// `sections` Vec of the result handed out with each frame among them; the section fits
/// themselves make none (tests/params_alloc.rs).
const PARAMS_BOUND: u64 = 2;

/// Allocations per frame the real pipeline may make in steady state: none in extraction,
/// stereo and triangulation, [`PARAMS_BOUND`] in the parameter stage, [`JOIN_ALLOCS`] for the
/// worker hand-off (only through the frame path: with a stage counter set the pipeline runs
/// both face groups on the calling thread so each stage's count is its own). It was 10 measured
/// (bound 17) with the two spawned threads per frame, 121-123 before the thread fits kept
/// their buffers.
const PIPELINE_BOUND: u64 = PARAMS_BOUND + JOIN_ALLOCS;

/// Allocation counter read by the pipeline at its stage boundaries.
/// What [`stage_split`] counted.
struct Split {
    /// Most allocations per frame by stage, no background.
    plain: StageCounts,
    /// The same with a laser-off background subtracted.
    background: StageCounts,
    /// Allocations of the second `set_background` (same size and depth as the first).
    background_reset: u64,
}

/// Per-stage allocations per frame (largest over `frames` frames after `warm_up` frames) of the
/// reference pipeline measuring the capture's frames in turn, without and with a background.
fn stage_split(cap: &std::path::Path, warm_up: usize, frames: usize) -> Split {
    let capture = Capture::open(cap).expect("open the twin capture");
    let images: Vec<FrameImage> = capture
        .manifest
        .frames
        .iter()
        .map(|rec| capture.read_frame(rec).expect("read a twin frame"))
        .collect();
    let mut pipeline = reference_pipeline();
    pipeline.set_stage_counter(Some(allocations));
    let plain = worst_counts(&mut pipeline, &images, warm_up, frames);

    let (w, h) = (images[0].width(), images[0].height());
    let dark = FrameImage::Mono8(image::GrayImage::from_pixel(w, h, image::Luma([3])));
    let dark_view = FrameView::of(&dark).expect("view of the dark frame");
    pipeline
        .set_background(Some(&dark_view))
        .expect("set the background");
    let before = allocations();
    pipeline
        .set_background(Some(&dark_view))
        .expect("replace the background");
    let background_reset = allocations() - before;
    let background = worst_counts(&mut pipeline, &images, warm_up, frames);
    Split {
        plain,
        background,
        background_reset,
    }
}

/// Measures `images` in turn, `warm_up + frames` times; the most allocations per frame by stage
/// over the last `frames`.
fn worst_counts(
    pipeline: &mut Pipeline,
    images: &[FrameImage],
    warm_up: usize,
    frames: usize,
) -> StageCounts {
    let mut worst = StageCounts::default();
    for k in 0..warm_up + frames {
        let res = pipeline
            .measure_frame(&images[k % images.len()])
            .expect("measure a twin frame");
        assert!(
            res.params.is_some(),
            "frame {k} measured: {:?}",
            res.failures
        );
        if k >= warm_up {
            let c = pipeline.stage_counts();
            worst.extract = worst.extract.max(c.extract);
            worst.stereo = worst.stereo.max(c.stereo);
            worst.triangulate = worst.triangulate.max(c.triangulate);
            worst.params = worst.params.max(c.params);
            worst.total = worst.total.max(c.total);
        }
    }
    worst
}

/// The pipeline of `acquire_support::twin_capture`: reference rig, true calibration, API
/// 10-round 2-7/8 in tubing.
fn reference_pipeline() -> Pipeline {
    let rig = threadgauge::optics::reference_rig().expect("the built-in reference rig");
    let calib = threadgauge::optics::true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default())
        .expect("pipeline for the reference rig")
}

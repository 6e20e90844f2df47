//! The pipeline's persistent worker: made once (no thread spawned per frame, counted in
//! /proc/self/task over 50 frames, directly and through the frame path as `run` uses it), and
//! its results identical to the single-threaded pipeline's on the twin's frames.
//! One test only, so no other test's threads come and go in the counted window.

use crate::acquire_support;

use acquire_support::{quiet, replay, twin_capture};
use threadgauge::acquire::FramePath;
use threadgauge::app::processor::{MeasureProcessor, Measured};
use threadgauge::base::FrameImage;
use threadgauge::capture::Capture;
use threadgauge::driver::camera::replay::Pacing;
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::ThreadForm;
use threadgauge::vision::pipeline::{FrameResult, Pipeline, PipelineOptions};

/// Threads of this process now.
fn threads_now() -> usize {
    std::fs::read_dir("/proc/self/task")
        .expect("/proc/self/task")
        .count()
}

fn reference_pipeline(single_thread: bool) -> Pipeline {
    let rig = threadgauge::optics::reference_rig().expect("the built-in reference rig");
    let calib = threadgauge::optics::true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    Pipeline::new(
        &calib,
        &rig,
        &nominal,
        PipelineOptions {
            single_thread,
            ..PipelineOptions::default()
        },
    )
    .expect("pipeline for the reference rig")
}

/// Everything a frame's result says except its timings.
fn same_result(a: &FrameResult, b: &FrameResult) -> bool {
    a.params == b.params
        && a.sections == b.sections
        && a.failures == b.failures
        && a.match_stats == b.match_stats
        && a.points_per_face == b.points_per_face
}

#[test]
fn the_worker_is_made_once_and_gives_the_single_threaded_results() {
    let tmp = tempfile::tempdir().expect("temp dir");
    let twin = tmp.path().join("twin");
    let _ = twin_capture(&twin, 2);
    let capture = Capture::open(&twin).expect("open the twin capture");
    let images: Vec<FrameImage> = capture
        .manifest
        .frames
        .iter()
        .map(|rec| capture.read_frame(rec).expect("read a twin frame"))
        .collect();

    // Identical results, with the worker and without, on both twin frames.
    let mut par = reference_pipeline(false);
    let mut one = reference_pipeline(true);
    for (k, img) in images.iter().enumerate() {
        let a = par.measure_frame(img).expect("measure with the worker");
        let b = one.measure_frame(img).expect("measure single-threaded");
        assert!(a.params.is_some(), "frame {k} measured: {:?}", a.failures);
        assert!(
            same_result(&a, &b),
            "frame {k}: with the worker {a:?}\nsingle-threaded {b:?}"
        );
        assert_eq!(par.lines(), one.lines(), "frame {k}: centrelines differ");
        for f in 0..4 {
            assert_eq!(par.profile(f), one.profile(f), "frame {k} face {f}");
        }
    }
    assert!(
        one.worker().is_none(),
        "a single-threaded pipeline has no worker"
    );

    // Direct calls: one worker, started on the first frame, none after.
    let worker = par.worker().expect("the pipeline started its worker");
    assert_eq!(worker.threads_started(), 1);
    let before = threads_now();
    for k in 0..50 {
        par.measure_frame(&images[k % images.len()])
            .expect("measure a twin frame");
    }
    assert_eq!(
        threads_now(),
        before,
        "threads spawned over 50 direct frames"
    );
    assert_eq!(par.worker().map(|w| w.threads_started()), Some(1));

    // Through the frame path as `run` uses it: the worker is made once when the processing
    // thread starts; no thread comes or goes over 50 frames.
    let path = FramePath::start(
        replay(&twin, Pacing::FixedRate(50.0), 8),
        MeasureProcessor::new(reference_pipeline(false)),
        // A deep queue: no frame is dropped on a loaded machine.
        threadgauge::acquire::AcquireConfig {
            channel_capacity: 64,
            max_frames: None,
            ..quiet(0)
        },
        None,
    )
    .expect("start the frame path");
    let mut seen = 0;
    let mut at_5 = 0;
    while let Ok(p) = path
        .results()
        .recv_timeout(std::time::Duration::from_secs(30))
    {
        if let Measured::Frame(r) = &p.output {
            assert!(r.is_ok(), "frame {}: {r:?}", p.meta.seq);
        }
        seen += 1;
        if seen == 5 {
            at_5 = threads_now();
        }
        if seen == 55 {
            assert_eq!(
                threads_now(),
                at_5,
                "threads spawned between frame 5 and frame 55 on the frame path"
            );
            break;
        }
    }
    assert_eq!(seen, 55, "frames measured on the frame path");
    let (_, r) = path.stop();
    assert_eq!(r.acquired, r.processed + r.dropped(), "{r}");
}

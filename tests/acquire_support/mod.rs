//! Shared by the acquire_* and camera_* tests and benches/acquire_frame_path.rs: synthetic
//! capture directories (real files through `CaptureWriter`) replayed as cameras.
#![allow(dead_code)]

use std::path::Path;
use std::time::Duration;
use threadgauge::acquire::AcquireConfig;
use threadgauge::base::{now_iso8601, FrameImage, LaserState};
use threadgauge::capture::{CameraInfo, CaptureWriter, FrameRecord, Manifest};
use threadgauge::driver::camera::replay::{Pacing, ReplayCamera, ReplayOptions};
use threadgauge::driver::camera::{Camera, CameraConfig};

/// Writes a capture of `n` 8-bit frames, `interval_us` apart, frame `i` being `image(i)` with
/// laser state `laser(i)` (exposure 500 µs, gain 0 dB).
pub fn write_capture(
    out: &Path,
    n: u64,
    interval_us: u64,
    image: impl Fn(u64) -> image::GrayImage,
    laser: impl Fn(u64) -> LaserState,
) {
    let images: Vec<FrameImage> = (0..n).map(|i| FrameImage::Mono8(image(i))).collect();
    write_images(out, &images, 500.0, 0.0, interval_us, &laser);
}

/// Writes `images` as a capture directory `out` (frames `interval_us` apart, bit depth of the
/// first image).
pub fn write_images(
    out: &Path,
    images: &[FrameImage],
    exposure_us: f64,
    gain_db: f64,
    interval_us: u64,
    laser: &dyn Fn(u64) -> LaserState,
) {
    let first = images.first().expect("at least one frame");
    let bit_depth = match first {
        FrameImage::Mono8(_) => 8,
        FrameImage::Mono16(_) => 16,
    };
    let manifest = Manifest {
        format_version: 1,
        source: "record".into(),
        created: now_iso8601(),
        rig: None,
        camera: CameraInfo {
            id: "test".into(),
            width_px: first.width(),
            height_px: first.height(),
            bit_depth,
            exposure_us,
            gain_db,
        },
        thread: None,
        target: None,
        scan: None,
        frames: vec![],
        frames_written: 0,
        frames_failed: 0,
        dropped_writer: 0,
        first_error: None,
        complete: false,
    };
    let mut wr = CaptureWriter::create(out, manifest)
        .unwrap_or_else(|e| panic!("creating capture {}: {e}", out.display()));
    for (i, img) in images.iter().enumerate() {
        let i = i as u64;
        wr.add_frame(
            img,
            FrameRecord {
                seq: i,
                file: String::new(),
                timestamp_us: i * interval_us,
                device_timestamp_ns: None,
                exposure_us,
                laser: laser(i),
                probe_rotation_deg: None,
                stage: None,
            },
        )
        .unwrap_or_else(|e| panic!("writing frame {i} to {}: {e}", out.display()));
    }
    wr.finish().expect("finishing the capture");
}

/// A `w`x`h` capture of `n` frames 5 ms apart whose pixel (0,0) holds the frame index and
/// whose laser alternates on/off, in `dir/cap`.
pub fn indexed_capture(dir: &Path, n: u64, w: u32, h: u32) -> std::path::PathBuf {
    let out = dir.join("cap");
    write_capture(
        &out,
        n,
        5000,
        |i| {
            let mut img = image::GrayImage::new(w, h);
            img.put_pixel(0, 0, image::Luma([i as u8]));
            img
        },
        |i| {
            if i % 2 == 0 {
                LaserState::On
            } else {
                LaserState::Off
            }
        },
    );
    out
}

/// Opens `dir` as a preloaded, looping replay camera with `buffers` pool buffers.
pub fn replay(dir: &Path, pacing: Pacing, buffers: usize) -> Box<dyn Camera> {
    let mut cam = ReplayCamera::open(
        dir,
        ReplayOptions {
            pacing,
            looping: true,
            preload: true,
        },
    )
    .unwrap_or_else(|e| panic!("opening replay of {}: {e}", dir.display()));
    cam.configure(&CameraConfig {
        buffer_count: buffers,
        ..CameraConfig::default()
    })
    .expect("configuring the replay camera");
    Box::new(cam)
}

/// Frame-path settings for tests: `max` frames, no progress lines, no pinning or SCHED_FIFO
/// (tests run in parallel: several SCHED_FIFO threads pinned to one core, some of them
/// spinning, would starve each other; the real-time request is tested on its own).
pub fn quiet(max: u64) -> AcquireConfig {
    AcquireConfig {
        max_frames: Some(max),
        progress_every: None,
        frame_timeout: Duration::from_millis(500),
        pin_core: None,
        fifo_priority: None,
        ..AcquireConfig::default()
    }
}

/// Renders `n` frames of the digital twin's reference scene (reference rig, 2-7/8 in API
/// 10-round box) into a capture directory `out`, and builds the measurement pipeline for it
/// with the twin's true calibration.
pub fn twin_capture(out: &Path, n: u64) -> threadgauge::vision::pipeline::Pipeline {
    use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};
    let rig = threadgauge::optics::reference_rig().expect("the built-in reference rig");
    let form = ThreadForm::Api10Rd;
    let thread = InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
        .expect("reference thread");
    let sim =
        threadgauge::sim::Simulator::new(&rig, thread, threadgauge::sim::SimOptions::default())
            .expect("simulator");
    let images: Vec<FrameImage> = (0..n).map(|seq| sim.render_frame(seq, true).0).collect();
    write_images(out, &images, 2000.0, 0.0, 5000, &|_| LaserState::On);
    reference_pipeline()
}

/// The pipeline of [`twin_capture`]: reference rig, its true calibration, API 10-round.
pub fn reference_pipeline() -> threadgauge::vision::pipeline::Pipeline {
    let rig = threadgauge::optics::reference_rig().expect("the built-in reference rig");
    let calib = threadgauge::optics::true_calibration(&rig);
    let nominal = threadgauge::thread::params::ThreadNominal::from_spec(
        threadgauge::thread::spec::ThreadForm::Api10Rd.spec(),
    );
    threadgauge::vision::pipeline::Pipeline::new(
        &calib,
        &rig,
        &nominal,
        threadgauge::vision::pipeline::PipelineOptions::default(),
    )
    .expect("pipeline for the reference rig")
}

//! The app layer's rig workflows in-process: the rig loop on the twin's `sim` camera with the
//! laser controller emulated on a real pty, a recording into a temporary directory, a
//! calibration capture of the twin followed by its solve; and the JSON of `run` and `record`
//! read back into the app's own types.

use crate::acquire_support;

use std::path::{Path, PathBuf};
use std::process::Command;
use std::sync::atomic::AtomicBool;
use threadgauge::app::calib::{
    self, CalibSolveReport, CameraModel, CaptureEvent, CaptureRequest, SolveImages, SolveRequest,
    TargetSource,
};
use threadgauge::app::record::{self, RecordEvent, RecordOptions, RecordSummary};
use threadgauge::app::rig::{self, RunEvent, RunFrame, RunFrameResult, RunOptions, Strobe};
use threadgauge::base::LaserState;
use threadgauge::capture::Capture;
use threadgauge::thread::params::ThreadNominal;
use threadgauge::thread::spec::ThreadForm;
use threadgauge::vision::pipeline::{Pipeline, PipelineOptions};

const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn rig_path() -> PathBuf {
    Path::new(ROOT).join("hw/rigs/reference.toml")
}

/// The pipeline of the reference rig with the twin's exact calibration.
fn pipeline() -> Pipeline {
    let rig = threadgauge::optics::load_rig(&rig_path()).expect("reference rig");
    let calib = threadgauge::optics::true_calibration(&rig);
    let nominal = ThreadNominal::from_spec(ThreadForm::Api10Rd.spec());
    Pipeline::new(&calib, &rig, &nominal, PipelineOptions::default()).expect("pipeline")
}

/// Checks the accounting of a finished rig loop: every acquired frame was processed or
/// dropped, and every processed frame gave one result.
fn check_accounting(s: &rig::RunSummary) {
    let a = &s.stats.accounting;
    assert_eq!(a.processed + a.dropped, a.acquired, "{a:?}");
    let st = &s.stats;
    assert_eq!(
        st.measured + st.no_measurement + st.backgrounds + st.errors,
        st.results,
        "{st:?}"
    );
    assert_eq!(
        st.results, a.processed,
        "one result per processed frame: {st:?}"
    );
}

#[test]
fn rig_loop_on_the_twin_measures_its_pitch_with_exact_accounting() {
    let opts = RunOptions {
        realtime: false,
        camera: "sim".into(),
        laser: "emulator".into(),
        frames: Some(3),
        keep_frames: true,
        stats_every: Some(std::time::Duration::from_millis(1)),
        ..RunOptions::default()
    };
    let stop = AtomicBool::new(false);
    let (mut frames, mut stats_events) = (Vec::new(), 0);
    let summary = rig::run(&opts, pipeline(), &stop, &mut |ev| match ev {
        RunEvent::Frame(f) => frames.push(f),
        RunEvent::Stats(_) => stats_events += 1,
        RunEvent::FrameError { frame, message } => panic!("frame {frame}: {message}"),
        RunEvent::Acquisition(_) => {}
    })
    .expect("rig loop runs");
    check_accounting(&summary);
    assert_eq!(summary.stats.accounting.acquired, 3);
    assert_eq!(summary.ended_by, "frames");
    assert_eq!(
        summary.frames, frames,
        "the summary keeps what the callback saw"
    );
    assert_eq!(frames.len() as u64, summary.stats.results);
    assert!(stats_events > 0, "periodic statistics sent");
    assert_eq!(summary.stats.measured, frames.len() as u64);
    for f in &frames {
        assert_eq!(f.laser, LaserState::On, "continuous laser");
        let RunFrameResult::Measured(r) = &f.result else {
            panic!("a lit frame is measured: {f:?}");
        };
        let pitch = r.pitch_mm.expect("pitch measured");
        assert!((pitch - 2.54).abs() < 0.01, "pitch {pitch} mm");
        assert_eq!(r.verdict, "pass");
    }
    let p = summary.stats.pitch_mm.expect("pitch statistics");
    assert!((p.mean - 2.54).abs() < 0.01 && p.min <= p.mean && p.mean <= p.max);
    assert_eq!(p.n, summary.stats.measured);
}

#[test]
fn rig_loop_stops_on_request_and_accounts_for_every_frame() {
    let opts = RunOptions {
        realtime: false,
        camera: "sim".into(),
        laser: "emulator".into(),
        frames: None,
        strobe: Some(Strobe {
            strobe_us: Some(100_000),
            trigger_delay_us: 100,
            dark_every: Some(2),
            ..Strobe::default()
        }),
        ..RunOptions::default()
    };
    let stop = AtomicBool::new(false);
    let mut seen = Vec::new();
    let summary = rig::run(&opts, pipeline(), &stop, &mut |ev| {
        if let RunEvent::Frame(f) = ev {
            seen.push((f.frame(), f.laser));
            if seen.len() == 2 {
                stop.store(true, std::sync::atomic::Ordering::Relaxed);
            }
        }
    })
    .expect("rig loop runs");
    assert_eq!(summary.ended_by, "stopped");
    check_accounting(&summary);
    assert!(summary.strobed);
    // Frame 0 is dark (every 2nd, the first included) and becomes the background.
    assert_eq!(seen[0].1, LaserState::Off, "{seen:?}");
    assert!(summary.stats.backgrounds >= 1, "{:?}", summary.stats);
    assert!(summary.stats.measured >= 1, "{:?}", summary.stats);
}

#[test]
fn record_writes_a_complete_capture_with_the_emulated_laser_on() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = tmp.path().join("src");
    acquire_support::write_capture(
        &src,
        6,
        2000,
        |i| {
            let mut img = image::GrayImage::new(40, 30);
            img.put_pixel(3, 2, image::Luma([10 + i as u8]));
            img
        },
        |_| LaserState::Unknown,
    );
    let out = tmp.path().join("rec");
    let log = tmp.path().join("emulator.jsonl");
    let opts = RecordOptions {
        camera: format!("replay:{}", src.display()),
        laser: Some("emulator".into()),
        emulator_json: Some(log.clone()),
        frames: 4,
        out: out.clone(),
        ..RecordOptions::default()
    };
    let stop = AtomicBool::new(false);
    let mut last_progress = None;
    let s = record::record(&opts, &stop, &mut |ev| {
        if let RecordEvent::Progress(p) = ev {
            last_progress = Some(p);
        }
    })
    .expect("record runs");
    let cap = Capture::open(&out).expect("capture readable");
    let m = &cap.manifest;
    assert!(m.complete && s.complete);
    assert_eq!(s.frames_recorded, m.frames.len() as u64);
    assert_eq!(s.frames_failed, m.frames_failed);
    assert_eq!(s.dropped_writer, m.dropped_writer);
    assert_eq!(
        s.frames_recorded + s.frames_failed + s.dropped_writer,
        4,
        "{s:?}"
    );
    assert_eq!(
        s.accounting.processed + s.accounting.dropped,
        s.accounting.acquired
    );
    assert_eq!(last_progress.map(|p| p.written), Some(s.frames_recorded));
    // The emulator's own record: switched on by command for the session, off at the end.
    let laser: Vec<(String, String)> = std::fs::read_to_string(&log)
        .expect("emulator log written")
        .lines()
        .map(|l| serde_json::from_str::<serde_json::Value>(l).expect("JSON line"))
        .filter(|v| v.get("laser").is_some())
        .map(|v| (v["laser"].to_string(), v["reason"].to_string()))
        .collect();
    assert!(
        laser.contains(&("\"on\"".into(), "\"command\"".into())),
        "{laser:?}"
    );
    assert_eq!(
        laser.last().map(|l| l.0.as_str()),
        Some("\"off\""),
        "{laser:?}"
    );
    // A second recording into the same directory is refused.
    let again = record::record(&opts, &stop, &mut |_| {});
    assert!(matches!(
        again,
        Err(record::RecordError::Capture(
            threadgauge::capture::CaptureError::Exists { .. }
        ))
    ));
}

#[test]
fn calib_capture_of_the_twin_then_solve() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("session");
    let req = CaptureRequest {
        camera: "sim".into(),
        target: Path::new(ROOT).join("calib/targets/twin-checker-9x13-1.8mm.toml"),
        rig: Some(rig_path()),
        laser: None,
        out: cap.clone(),
        views: 4,
        max_frames: 8,
        fake: false,
        tilt_deg: [15.0, 45.0],
        seed: 7,
    };
    let stop = AtomicBool::new(false);
    let mut examined = 0;
    let rep = calib::capture(&req, &stop, &mut |ev| {
        if let CaptureEvent::Frame { frame, .. } = ev {
            examined = frame;
        }
    })
    .expect("capture session");
    assert_eq!(rep.frames, examined);
    let c = Capture::open(&cap).expect("a complete capture");
    assert_eq!(rep.views_kept, c.manifest.frames.len());
    assert!(rep.views_kept >= 3, "{rep:?}");
    let solved = calib::solve(&SolveRequest {
        images: SolveImages::One(cap.clone()),
        split_halves: true,
        separate_intrinsics: false,
        rig: None,
        target: TargetSource::Recorded,
        model: CameraModel::BrownConrady,
        fix: vec!["p1".into(), "p2".into(), "k3".into()],
        out: tmp.path().join("cal.json"),
        force: false,
        command: "test".into(),
    })
    .expect("solve");
    let CalibSolveReport::Stereo(st) = solved else {
        panic!("split halves give a stereo solve");
    };
    assert_eq!(st.images_used, rep.views_kept);
    assert!(st.rms_px < 0.1, "rms {} px", st.rms_px);
    let truth = threadgauge::optics::true_calibration(
        &threadgauge::optics::load_rig(&rig_path()).expect("rig"),
    );
    assert!(
        (st.baseline - truth.baseline_mm()).abs() < 0.1,
        "baseline {} vs {}",
        st.baseline,
        truth.baseline_mm()
    );
}

#[test]
fn run_and_record_json_read_back_into_the_app_types() {
    let bin = env!("CARGO_BIN_EXE_threadgauge");
    let tmp = tempfile::tempdir().expect("tempdir");
    let calib = tmp.path().join("calib.json");
    let rig = threadgauge::optics::load_rig(&rig_path()).expect("rig");
    std::fs::write(
        &calib,
        serde_json::to_string(&threadgauge::optics::true_calibration(&rig)).expect("json"),
    )
    .expect("calib written");
    let out = Command::new(bin)
        .args(["run", "--camera", "sim", "--laser", "emulator", "--json"])
        .arg("--rig")
        .arg(rig_path())
        .arg("--calib")
        .arg(&calib)
        .args(["--frames", "1"])
        .output()
        .expect("run runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let frames: Vec<RunFrame> = String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("a RunFrame per line"))
        .collect();
    assert_eq!(frames.len(), 1);
    assert_eq!(frames[0].format_version(), 1);
    assert!(matches!(&frames[0].result, RunFrameResult::Measured(r) if r.pitch_mm.is_some()));

    let src = tmp.path().join("src");
    acquire_support::write_capture(
        &src,
        3,
        2000,
        |_| image::GrayImage::new(20, 10),
        |_| LaserState::On,
    );
    let rec = tmp.path().join("rec");
    let out = Command::new(bin)
        .args(["record", "--json", "--frames", "3", "--camera"])
        .arg(format!("replay:{}", src.display()))
        .arg("--out")
        .arg(&rec)
        .output()
        .expect("record runs");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let s: RecordSummary = serde_json::from_slice(&out.stdout).expect("a RecordSummary");
    assert_eq!(s.format_version, 1);
    assert_eq!(s.frames_recorded + s.frames_failed + s.dropped_writer, 3);
    assert_eq!(s.out, rec);
    assert!(s.complete);
}

#[test]
fn dark_frames_and_laser_replies_keep_their_json_shape() {
    let dark = RunFrame {
        laser: LaserState::Off,
        latency_us: 12.5,
        result: RunFrameResult::Background {
            format_version: 1,
            frame: 3,
            background: true,
        },
    };
    let v = serde_json::to_value(&dark).expect("serialises");
    assert_eq!(v["frame"], 3);
    assert_eq!(v["laser"], "off");
    assert_eq!(v["background"], true);
    let back: RunFrame = serde_json::from_value(v).expect("reads back");
    assert_eq!(back, dark);

    use threadgauge::app::laser::{LaserReply, OnOff};
    let replies = [
        LaserReply::Laser {
            format_version: 1,
            port: "/dev/pts/9".into(),
            laser: OnOff::Off,
            t_s: None,
        },
        LaserReply::Trigger {
            format_version: 1,
            port: "/dev/pts/9".into(),
            trigger_count: 4,
            delay_us: 100,
            strobe_us: 2000,
        },
        LaserReply::Power {
            format_version: 1,
            port: "/dev/pts/9".into(),
            power_permille: 500,
        },
    ];
    for r in replies {
        let text = serde_json::to_string(&r).expect("serialises");
        assert!(!text.contains("t_s"), "no t_s outside a held on: {text}");
        let back: LaserReply = serde_json::from_str(&text).expect("reads back");
        assert_eq!(back, r, "{text}");
    }
}

#[test]
fn a_continuous_run_ends_when_the_interlock_opens_and_reports_nothing_exposed_after_it() {
    use std::sync::Mutex;
    use std::time::Instant;
    use threadgauge::driver::laser::{Emulator, EmulatorConfig};
    let tmp = tempfile::tempdir().expect("tempdir");
    let link = tmp.path().join("laser");
    let emu = Emulator::start(EmulatorConfig {
        link: Some(link.clone()),
        ..EmulatorConfig::default()
    })
    .expect("emulator");
    let opts = RunOptions {
        realtime: false,
        camera: "sim".into(),
        laser: link.to_str().expect("utf-8 path").into(),
        frames: None,
        keep_frames: true,
        ..RunOptions::default()
    };
    let stop = AtomicBool::new(false);
    let opened: Mutex<Option<Instant>> = Mutex::new(None);
    let mut after_opening = 0;
    let t0 = Instant::now();
    let summary = rig::run(&opts, pipeline(), &stop, &mut |ev| {
        if let RunEvent::Frame(f) = ev {
            assert_eq!(f.laser, LaserState::On);
            let mut o = opened.lock().unwrap();
            match *o {
                None => {
                    // The operator opens the probe's interlock after the first frame.
                    emu.set_interlock_open(true);
                    *o = Some(Instant::now());
                }
                Some(_) => after_opening += 1,
            }
        }
        // A safety net: the run must end by itself.
        if t0.elapsed() > std::time::Duration::from_secs(60) {
            stop.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    })
    .expect("rig loop runs");
    assert_eq!(summary.ended_by, "laser-off", "{summary:?}");
    let cause = summary.laser_off.clone().expect("the cause");
    assert!(cause.contains("interlock"), "{cause}");
    // The frame being exposed when the interlock opened cannot be confirmed lit: it is
    // dropped, not reported; at most one frame that had arrived before the opening (awaiting
    // the controller's confirmation) can still be reported after it.
    assert!(
        after_opening <= 1,
        "{after_opening} frames reported after the opening"
    );
    assert!(!emu.laser_on());
    println!(
        "interlock: {cause}; {} frames dropped around it, {after_opening} reported after it",
        summary.stats.laser_off_dropped
    );
}

//! `threadgauge record` and the capture writer on real files and processes: two recordings
//! into one folder, and a recording onto a full disk (a 2 MB tmpfs, where the test runs as
//! root; otherwise a read-only frames directory on the writer).

use crate::acquire_support;

use std::path::Path;
use std::process::{Command, Output, Stdio};
use threadgauge::app::record::RecordSummary;
use threadgauge::base::{FrameImage, LaserState};
use threadgauge::capture::{CameraInfo, Capture, CaptureWriter, FrameRecord, Manifest};

fn bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_threadgauge"))
}

/// `n` frames of `w` x `w` pseudo-random pixels (incompressible: each PNG about w*w bytes).
fn noise_capture(out: &Path, n: u64, w: u32) {
    acquire_support::write_capture(
        out,
        n,
        2000,
        |i| {
            let mut x = 0x9E37_79B9_7F4A_7C15u64 ^ (i + 1);
            image::GrayImage::from_fn(w, w, |_, _| {
                x ^= x << 13;
                x ^= x >> 7;
                x ^= x << 17;
                image::Luma([(x >> 24) as u8])
            })
        },
        |_| LaserState::On,
    );
}

fn record(src: &Path, frames: u64, fps: Option<f64>, out: &Path) -> Command {
    let mut c = bin();
    c.args(["record", "--json", "--camera"])
        .arg(format!("replay:{}", src.display()))
        .args(["--frames", &frames.to_string(), "--out"])
        .arg(out);
    if let Some(f) = fps {
        c.args(["--fps", &f.to_string()]);
    }
    c
}

fn leftovers(dir: &Path) -> Vec<String> {
    std::fs::read_dir(dir)
        .expect("capture dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .filter(|n| n.contains(".tmp") || n.contains("reserve"))
        .collect()
}

#[test]
fn two_recordings_into_one_folder_never_both_succeed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = tmp.path().join("src");
    noise_capture(&src, 30, 32);
    let out = tmp.path().join("rec");
    // Both started together, each ~0.6 s long, so their lives overlap.
    let a = record(&src, 30, Some(50.0), &out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("first record");
    let b = record(&src, 30, Some(50.0), &out)
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("second record");
    let runs: Vec<Output> = [a, b]
        .into_iter()
        .map(|c| c.wait_with_output().expect("record ends"))
        .collect();
    let ok: Vec<&Output> = runs.iter().filter(|o| o.status.success()).collect();
    assert_eq!(ok.len(), 1, "exactly one recording owns the folder");
    let failed = runs
        .iter()
        .find(|o| !o.status.success())
        .expect("one failed");
    let err = String::from_utf8_lossy(&failed.stderr);
    assert!(
        err.contains(&out.display().to_string()),
        "names the folder: {err}"
    );
    assert!(
        err.contains("another recording") || err.contains("refusing to overwrite"),
        "{err}"
    );
    let s: RecordSummary = serde_json::from_slice(&ok[0].stdout).expect("summary");
    let cap = Capture::open(&out).expect("the winner's capture");
    assert!(cap.manifest.complete);
    assert_eq!(cap.manifest.frames.len() as u64, s.frames_recorded);
    assert_eq!(s.frames_recorded + s.frames_failed + s.dropped_writer, 30);
    for rec in &cap.manifest.frames {
        cap.read_frame(rec).expect("every listed frame reads");
    }
    // Every frame file is listed: nothing of the loser lies beside them.
    let files = std::fs::read_dir(out.join("frames"))
        .expect("frames/")
        .count();
    assert_eq!(files, cap.manifest.frames.len());
}

#[test]
fn a_second_recording_while_the_first_runs_names_the_locked_folder() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let src = tmp.path().join("src");
    noise_capture(&src, 40, 32);
    let out = tmp.path().join("rec");
    let mut first = record(&src, 40, Some(20.0), &out)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("first record");
    // Wait until the first holds the folder (its manifest is written at the start).
    let t0 = std::time::Instant::now();
    while !out.join("manifest.json").exists() {
        assert!(t0.elapsed().as_secs() < 30, "first recording never started");
        std::thread::sleep(std::time::Duration::from_millis(10));
    }
    let second = record(&src, 2, None, &out).output().expect("second record");
    let running = first.try_wait().expect("try_wait").is_none();
    assert!(!second.status.success());
    let err = String::from_utf8_lossy(&second.stderr);
    assert!(err.contains(&out.display().to_string()), "{err}");
    if running {
        assert!(err.contains("another recording"), "{err}");
    }
    assert!(first.wait().expect("first ends").success());
    assert!(Capture::open(&out).expect("capture").manifest.complete);
}

/// A 2 MB tmpfs mounted for the test's life (root only).
struct Tmpfs(std::path::PathBuf);

impl Tmpfs {
    fn mount(dir: &Path) -> Option<Tmpfs> {
        // SAFETY: geteuid has no preconditions and only reads the process's credentials.
        if unsafe { libc::geteuid() } != 0 {
            return None;
        }
        std::fs::create_dir_all(dir).expect("mount point");
        let ok = Command::new("mount")
            .args(["-t", "tmpfs", "-o", "size=2m", "tmpfs"])
            .arg(dir)
            .status()
            .map(|s| s.success())
            .unwrap_or(false);
        ok.then(|| Tmpfs(dir.to_path_buf()))
    }
}

impl Drop for Tmpfs {
    fn drop(&mut self) {
        let _ = Command::new("umount").arg(&self.0).status();
    }
}

#[test]
fn a_recording_onto_a_full_disk_counts_reports_and_finishes() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let Some(disk) = Tmpfs::mount(&tmp.path().join("disk")) else {
        eprintln!("not root (or no tmpfs): the full disk is the read-only-directory test below");
        return;
    };
    let src = tmp.path().join("src");
    // 60 frames of about 64 KiB each: the 2 MB disk holds about 30 of them.
    let n = 60;
    noise_capture(&src, n, 256);
    let out = disk.0.join("rec");
    let run = record(&src, n, None, &out).output().expect("record runs");
    let stderr = String::from_utf8_lossy(&run.stderr);
    assert!(run.status.success(), "{stderr}");
    let s: RecordSummary = serde_json::from_slice(&run.stdout).expect("summary");
    println!(
        "full disk: {} recorded, {} failed, {} dropped; first error: {:?}",
        s.frames_recorded, s.frames_failed, s.dropped_writer, s.first_error
    );
    assert!(s.frames_failed > 0, "the disk filled: {s:?}");
    assert!(s.frames_recorded > 0, "{s:?}");
    assert_eq!(
        s.frames_recorded + s.frames_failed + s.dropped_writer,
        n,
        "{s:?}"
    );
    let first = s.first_error.clone().expect("first error in the summary");
    assert!(first.contains("No space left on device"), "{first}");
    assert!(
        stderr.contains("write error") && stderr.contains("No space left"),
        "{stderr}"
    );
    // The final manifest made it onto the full disk, with the counts.
    let cap = Capture::open(&out).expect("capture");
    let m = &cap.manifest;
    assert!(m.complete, "{m:?}");
    assert_eq!(m.frames_failed, s.frames_failed);
    assert_eq!(m.first_error.as_deref(), Some(first.as_str()));
    assert_eq!(m.frames.len() as u64, s.frames_recorded);
    assert!(leftovers(&out).is_empty(), "{:?}", leftovers(&out));
    for rec in &m.frames {
        cap.read_frame(rec).expect("every listed frame is whole");
    }
    let files = std::fs::read_dir(out.join("frames"))
        .expect("frames/")
        .count();
    assert_eq!(files, m.frames.len(), "no partial frame file left");
}

#[test]
fn a_frames_directory_that_cannot_be_written_counts_every_frame_failed() {
    // SAFETY: geteuid has no preconditions and only reads the process's credentials.
    if unsafe { libc::geteuid() } == 0 {
        eprintln!("root ignores permissions: the full disk is the tmpfs test above");
        return;
    }
    use std::os::unix::fs::PermissionsExt;
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let cam = CameraInfo {
        id: "test".into(),
        width_px: 8,
        height_px: 8,
        bit_depth: 8,
        exposure_us: 1.0,
        gain_db: 0.0,
    };
    let mut w = CaptureWriter::create(&dir, Manifest::new("record", cam)).expect("create");
    std::fs::set_permissions(dir.join("frames"), std::fs::Permissions::from_mode(0o555))
        .expect("chmod");
    for seq in 0..3 {
        let rec = FrameRecord {
            seq,
            file: String::new(),
            timestamp_us: 0,
            device_timestamp_ns: None,
            exposure_us: 1.0,
            laser: LaserState::On,
            probe_rotation_deg: None,
            stage: None,
        };
        assert!(w
            .add_frame(&FrameImage::Mono8(image::GrayImage::new(8, 8)), rec)
            .is_err());
    }
    let m = w.finish().expect("finish");
    assert_eq!((m.frames_written, m.frames_failed), (0, 3));
    assert!(m.first_error.expect("kept").contains("frames/000000.png"));
    assert!(leftovers(&dir).is_empty());
}

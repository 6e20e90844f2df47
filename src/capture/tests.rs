//! The capture format on real files: version 2 written and read back, version 1 still read,
//! a capture whose finish never came, the directory lock, the background writer's queue.

use super::*;
use std::io::Write;

fn camera(w: u32, h: u32) -> CameraInfo {
    CameraInfo {
        id: "test".into(),
        width_px: w,
        height_px: h,
        bit_depth: 8,
        exposure_us: 100.0,
        gain_db: 0.0,
    }
}

fn image(i: u64) -> FrameImage {
    let mut img = image::GrayImage::new(16, 8);
    img.put_pixel(1, 2, image::Luma([i as u8]));
    FrameImage::Mono8(img)
}

fn record(seq: u64) -> FrameRecord {
    FrameRecord {
        seq,
        file: String::new(),
        timestamp_us: seq * 1000,
        device_timestamp_ns: None,
        exposure_us: 100.0,
        laser: LaserState::On,
        probe_rotation_deg: None,
        stage: None,
    }
}

fn pixel(cap: &Capture, rec: &FrameRecord) -> u8 {
    match cap.read_frame(rec).expect("frame reads") {
        FrameImage::Mono8(i) => i.get_pixel(1, 2)[0],
        other => panic!("expected 8-bit, got {other:?}"),
    }
}

fn names(dir: &Path) -> Vec<String> {
    let mut v: Vec<String> = std::fs::read_dir(dir)
        .expect("dir")
        .map(|e| e.expect("entry").file_name().to_string_lossy().into_owned())
        .collect();
    v.sort();
    v
}

#[test]
fn a_finished_capture_lists_its_frames_in_the_log_not_the_manifest() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let mut w =
        CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    // Written at the start, not complete.
    let start: Manifest = read_json(&dir.join("manifest.json")).expect("start manifest");
    assert!(!start.complete);
    assert_eq!(start.format_version, 2);
    for i in 0..5 {
        w.add_frame(&image(i), record(i)).expect("frame");
    }
    let m = w.finish().expect("finish");
    assert!(m.complete);
    assert_eq!(
        (m.frames_written, m.frames_failed, m.dropped_writer),
        (5, 0, 0)
    );
    let text = std::fs::read_to_string(dir.join("manifest.json")).expect("manifest");
    assert!(
        !text.contains("\"frames\""),
        "no frames array in v2: {text}"
    );
    let log = std::fs::read_to_string(dir.join(FRAME_LOG)).expect("log");
    assert_eq!(log.lines().count(), 5);
    // Only the capture's files: no temporary manifest, no reserve left behind.
    assert_eq!(
        names(&dir),
        [LOCK_FILE, "frames", FRAME_LOG, "manifest.json"]
    );
    let cap = Capture::open(&dir).expect("open");
    assert!(cap.manifest.complete && cap.torn.is_none());
    assert_eq!(cap.manifest.frames.len(), 5);
    for (i, rec) in cap.manifest.frames.iter().enumerate() {
        assert_eq!(rec.seq, i as u64);
        assert_eq!(rec.file, format!("frames/{i:06}.png"));
        assert_eq!(pixel(&cap, rec), i as u8);
    }
}

#[test]
fn an_old_format_capture_with_a_frames_array_and_truth_json_stays_readable() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path();
    std::fs::create_dir(dir.join("frames")).expect("frames/");
    write_frame(&dir.join("frames/000007.png"), &image(42)).expect("png");
    // A version-1 manifest as `record` wrote it before format 2.
    let v1 = r#"{
  "format_version": 1,
  "source": "record",
  "created": "2026-01-02T03:04:05Z",
  "rig": null,
  "camera": {"id": "sim", "width_px": 16, "height_px": 8, "bit_depth": 8,
             "exposure_us": 100.0, "gain_db": 0.0},
  "thread": "api-10rd",
  "target": null,
  "frames": [{"seq": 7, "file": "frames/000007.png", "timestamp_us": 0,
              "device_timestamp_ns": null, "exposure_us": 100.0, "laser": "on",
              "probe_rotation_deg": null}],
  "frames_failed": 1,
  "complete": true
}"#;
    std::fs::write(dir.join("manifest.json"), v1).expect("manifest");
    let truth = r#"{"thread": "api-10rd", "pitch_mm": 2.54, "thread_height_mm": 1.8,
        "taper_mm_per_m": 62.5, "frames": [{"seq": 7, "sections": [], "centrelines": []}]}"#;
    std::fs::write(dir.join("truth.json"), truth).expect("truth");
    let cap = Capture::open(dir).expect("a v1 capture opens");
    assert_eq!(cap.manifest.format_version, 1);
    assert_eq!(cap.manifest.frames.len(), 1);
    assert_eq!(cap.manifest.frames_failed, 1);
    assert_eq!(pixel(&cap, &cap.manifest.frames[0]), 42);
    let h = cap.read_truth_header().expect("header").expect("truth");
    assert_eq!((h.thread.as_str(), h.pitch_mm), ("api-10rd", 2.54));
    let t = cap.read_truth().expect("truth").expect("truth");
    assert_eq!(t.frames.len(), 1);
    assert_eq!(t.frames[0].seq, 7);
}

#[test]
fn a_capture_whose_finish_never_came_reads_up_to_its_last_complete_line() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let mut w =
        CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    for i in 0..3 {
        w.add_frame(&image(i), record(i)).expect("frame");
    }
    w.sync().expect("the batch is logged");
    // Two more written but their batch not yet synced: on disk, not listed.
    for i in 3..5 {
        w.add_frame(&image(i), record(i)).expect("frame");
    }
    assert_eq!(w.pending(), 2);
    // Killed: no finish; half a line was being written.
    drop(w);
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join(FRAME_LOG))
        .expect("log");
    f.write_all(br#"{"seq":3,"file":"frames/0000"#)
        .expect("torn line");
    drop(f);
    let cap = Capture::open(&dir).expect("an unfinished capture opens");
    assert!(!cap.manifest.complete);
    assert_eq!(cap.manifest.frames.len(), 3);
    let torn = cap.torn.as_ref().expect("the torn line is reported");
    assert_eq!(torn.line, 4);
    assert!(torn.to_string().contains("torn"), "{torn}");
    for rec in &cap.manifest.frames {
        assert_eq!(pixel(&cap, rec), rec.seq as u8);
    }
    // A bad line before the last one is corruption, not a torn end: an error naming the line.
    let log = dir.join(FRAME_LOG);
    let text = std::fs::read_to_string(&log).expect("log");
    std::fs::write(&log, format!("not json\n{text}")).expect("rewrite");
    let e = Capture::open(&dir).expect_err("a bad middle line is refused");
    let msg = e.to_string();
    assert!(
        msg.contains("frames.jsonl") && msg.contains("line 1"),
        "{msg}"
    );
}

#[test]
fn a_complete_capture_with_missing_lines_is_refused() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let mut w =
        CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    for i in 0..2 {
        w.add_frame(&image(i), record(i)).expect("frame");
    }
    w.finish().expect("finish");
    let log = dir.join(FRAME_LOG);
    let text = std::fs::read_to_string(&log).expect("log");
    let first = text.lines().next().expect("a line");
    std::fs::write(&log, format!("{first}\n")).expect("rewrite");
    let msg = Capture::open(&dir).expect_err("refused").to_string();
    assert!(msg.contains("frames_written is 2"), "{msg}");
}

#[test]
fn a_locked_or_non_empty_directory_is_refused_naming_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let w = CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    // Another writer while the first holds the lock.
    let e = CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8)))
        .expect_err("second writer refused");
    assert!(matches!(e, CaptureError::Locked { .. }), "{e}");
    assert!(e.to_string().contains(&dir.display().to_string()), "{e}");
    w.finish().expect("finish");
    // After it: the directory holds a capture.
    let e = CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8)))
        .expect_err("non-empty refused");
    assert!(matches!(e, CaptureError::Exists { .. }), "{e}");
    // Any file at all makes a directory non-empty.
    let other = tmp.path().join("other");
    std::fs::create_dir(&other).expect("dir");
    std::fs::write(other.join("notes.txt"), "x").expect("file");
    assert!(matches!(
        CaptureWriter::create(&other, Manifest::new("record", camera(16, 8))),
        Err(CaptureError::Exists { .. })
    ));
    assert_eq!(
        names(&other),
        ["notes.txt"],
        "nothing written into a refused directory"
    );
}

#[test]
fn two_writers_racing_for_one_directory_never_both_succeed() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    for _ in 0..20 {
        let _ = std::fs::remove_dir_all(&dir);
        let barrier = std::sync::Barrier::new(2);
        let results: Vec<bool> = std::thread::scope(|s| {
            let hs: Vec<_> = (0..2)
                .map(|_| {
                    s.spawn(|| {
                        barrier.wait();
                        let w = CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8)));
                        let ok = w.is_ok();
                        // Hold it a moment, as a recording would.
                        std::thread::sleep(std::time::Duration::from_millis(2));
                        if let Ok(w) = w {
                            w.finish().expect("finish");
                        }
                        ok
                    })
                })
                .collect();
            hs.into_iter().map(|h| h.join().expect("thread")).collect()
        });
        assert_eq!(results.iter().filter(|ok| **ok).count(), 1, "{results:?}");
    }
}

#[test]
fn the_background_writer_drops_and_counts_what_its_queue_cannot_hold() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let w = CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    let bg = BackgroundWriter::start(w, 1, 2).expect("start");
    let feeder = bg.feeder();
    let n = 2000u64;
    let mut accepted = 0;
    for i in 0..n {
        accepted += feeder.push(image(i), record(i)) as u64;
    }
    let (counts, m) = bg.finish(3).expect("finish");
    assert_eq!(counts.written, accepted);
    assert_eq!(counts.written + counts.dropped, n, "{counts:?}");
    assert!(
        counts.dropped > 0,
        "a 1-frame queue fed 2000 frames at once drops some"
    );
    assert_eq!(
        (m.frames_written, m.dropped_writer),
        (counts.written, counts.dropped)
    );
    assert_eq!(m.frames_failed, 3, "frames that never reached the writer");
    let cap = Capture::open(&dir).expect("open");
    assert_eq!(cap.manifest.frames.len() as u64, accepted);
    // In acquisition order, each frame's own pixels.
    let seqs: Vec<u64> = cap.manifest.frames.iter().map(|r| r.seq).collect();
    assert!(seqs.windows(2).all(|w| w[0] < w[1]));
    for rec in cap.manifest.frames.iter().step_by(97) {
        assert_eq!(pixel(&cap, rec), rec.seq as u8);
    }
}

#[test]
fn write_errors_are_counted_and_the_first_is_kept() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let mut w =
        CaptureWriter::create(&dir, Manifest::new("record", camera(16, 8))).expect("create");
    w.add_frame(&image(0), record(0)).expect("frame 0");
    // The same sequence number again: the frame file exists and is never replaced.
    let e = w.add_frame(&image(9), record(0)).expect_err("refused");
    assert!(matches!(e, CaptureError::Exists { .. }), "{e}");
    w.add_frame(&image(1), record(1)).expect("frame 1");
    let m = w.finish().expect("finish");
    assert_eq!((m.frames_written, m.frames_failed), (2, 1));
    let first = m.first_error.expect("first error kept");
    assert!(first.contains("000000.png"), "{first}");
    let cap = Capture::open(&dir).expect("open");
    assert_eq!(cap.manifest.first_error.as_deref(), Some(first.as_str()));
    assert_eq!(
        pixel(&cap, &cap.manifest.frames[0]),
        0,
        "frame 0 not replaced"
    );
}

#[test]
fn truth_is_streamed_and_read_back_up_to_its_last_complete_frame() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    let w = CaptureWriter::create(&dir, Manifest::new("simulate", camera(16, 8))).expect("create");
    let header = TruthHeader {
        thread: "api-8rd".into(),
        pitch_mm: 3.175,
        thread_height_mm: 1.81,
        taper_mm_per_m: 62.5,
        connection: None,
    };
    let mut log = w.create_log(TRUTH_LOG).expect("truth log");
    log.append(&header).expect("header");
    for seq in 0..3 {
        let ft = FrameTruth {
            seq,
            sections: vec![SectionTruth {
                face: 0,
                azimuth_deg: 45.0,
                points_mm: vec![[1.0, 2.0, seq as f64]],
            }],
            centrelines: vec![],
            carriage: None,
        };
        log.append(&ft).expect("frame truth");
    }
    log.sync().expect("sync");
    assert!(w.create_log(TRUTH_LOG).is_err(), "never replaced");
    w.finish().expect("finish");
    let mut f = std::fs::OpenOptions::new()
        .append(true)
        .open(dir.join(TRUTH_LOG))
        .expect("truth");
    f.write_all(b"{\"seq\":3,\"sec").expect("torn");
    let cap = Capture::open(&dir).expect("open");
    assert_eq!(cap.truth_path(), Some(dir.join(TRUTH_LOG)));
    assert_eq!(cap.read_truth_header().expect("header"), Some(header));
    let t = cap.read_truth().expect("truth").expect("some");
    assert_eq!(t.thread, "api-8rd");
    assert_eq!(t.frames.len(), 3);
    assert_eq!(t.frames[2].sections[0].points_mm[0][2], 2.0);
}

#[test]
fn batches_synced_at_once_or_file_by_file_give_the_same_capture() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let mut read_back = Vec::new();
    for by_file in [false, true] {
        let dir = tmp.path().join(if by_file { "by-file" } else { "batched" });
        let policy = SyncPolicy {
            every_frames: 4,
            every: std::time::Duration::from_secs(60),
        };
        let mut w =
            CaptureWriter::create_with(&dir, Manifest::new("record", camera(16, 8)), policy)
                .expect("create");
        if by_file {
            w.sync_file_by_file();
        }
        for i in 0..10 {
            w.add_frame(&image(i), record(i)).expect("frame");
            // Logged only once their batch is durable: 4, then 8, then the last 2 at the finish.
            assert_eq!(w.pending(), ((i + 1) % 4) as usize);
        }
        let m = w.finish().expect("finish");
        assert_eq!(m.frames_written, 10);
        let cap = Capture::open(&dir).expect("reads back");
        let px: Vec<(u64, u8)> = cap
            .manifest
            .frames
            .iter()
            .map(|r| (r.seq, pixel(&cap, r)))
            .collect();
        read_back.push(px);
    }
    assert_eq!(read_back[0], read_back[1]);
    assert_eq!(read_back[0].len(), 10);
}

#[test]
fn kernel_releases_are_compared_by_major_and_minor() {
    use super::writer::kernel_at_least;
    assert!(kernel_at_least("5.8.0", (5, 8)));
    assert!(kernel_at_least("6.1.0-23-amd64\n", (5, 8)));
    assert!(kernel_at_least("7.3.0-fc-v793", (5, 8)));
    assert!(!kernel_at_least("5.4.0-150-generic", (5, 8)));
    assert!(!kernel_at_least("4.19.0", (5, 8)));
    assert!(!kernel_at_least("", (5, 8)));
    assert!(!kernel_at_least("garbage", (5, 8)));
}

#[test]
fn frames_are_stored_uncompressed_while_the_encoders_are_behind_and_read_back_the_same() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = tmp.path().join("cap");
    // Large enough that one encoding (a few ms) outlasts all 16 pushes.
    let (w, h) = (1280u32, 960u32);
    let w_ = CaptureWriter::create(&dir, Manifest::new("record", camera(w, h))).expect("create");
    // A 16-frame queue and one encoder, fed 16 textured frames at once: the encoder finds the
    // queue over half full at its first frames and stores them.
    let bg = BackgroundWriter::start(w_, 16, 1).expect("start");
    let feeder = bg.feeder();
    let frame = |i: u64| {
        FrameImage::Mono8(image::GrayImage::from_fn(w, h, |x, y| {
            image::Luma([((x * 7 + y * 13 + i as u32 * 31) % 251) as u8])
        }))
    };
    let n = 16u64;
    // Made first, so that the 16 pushes come far faster than one encoding.
    let frames: Vec<FrameImage> = (0..n).map(frame).collect();
    for (i, f) in frames.into_iter().enumerate() {
        assert!(feeder.push(f, record(i as u64)), "the queue holds 16");
    }
    let (counts, m) = bg.finish(0).expect("finish");
    assert_eq!((counts.written, counts.dropped), (n, 0), "{counts:?}");
    assert!(
        counts.stored >= 1 && counts.stored < n,
        "stored while behind, compressed once caught up: {counts:?}"
    );
    assert_eq!(m.frames_written, n);
    let cap = Capture::open(&dir).expect("open");
    let mut sizes = Vec::new();
    for rec in &cap.manifest.frames {
        let got = cap.read_frame(rec).expect("frame reads");
        assert_eq!(
            got,
            frame(rec.seq),
            "frame {} reads back as written",
            rec.seq
        );
        sizes.push(std::fs::metadata(dir.join(&rec.file)).expect("file").len());
    }
    // Stored frames are the raw size plus PNG framing; compressed ones are smaller.
    let raw = u64::from(w * h);
    assert!(sizes.iter().any(|&s| s > raw), "{sizes:?}");
    assert!(sizes.iter().any(|&s| s < raw), "{sizes:?}");
}

//! `calib solve` and `calib verify` as a technician meets them: clear errors for a folder with
//! no images, a wrong pattern size, too few views and a file of the wrong kind; an existing
//! calibration kept unless --force; `verify --json` with its keys and the histogram PNG.
//! Real photographs from ../shared/reference-data/opencv-samples; dots rendered by the twin.

use crate::calib_common;

use std::path::{Path, PathBuf};
use std::process::Output;

use calib_common::{run, ROOT};

fn samples() -> PathBuf {
    Path::new(ROOT).join("../shared/reference-data/opencv-samples")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// Copies the named left-camera photographs into a new folder under `tmp`.
fn folder(tmp: &Path, name: &str, images: &[u32]) -> PathBuf {
    let d = tmp.join(name);
    std::fs::create_dir_all(&d).expect("mkdir");
    for i in images {
        let f = format!("left{i:02}.jpg");
        std::fs::copy(samples().join(&f), d.join(&f)).expect("copy sample photograph");
    }
    d
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

#[test]
fn solve_errors_name_what_was_found_and_keep_existing_files() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cal.json");
    let solve = |dir: &Path, pattern: &str, extra: &[&str]| {
        let mut a = vec![
            "calib",
            "solve",
            "--images",
            s(dir),
            "--checkerboard",
            pattern,
            "--square",
            "25",
            "--out",
            s(&out),
        ];
        a.extend_from_slice(extra);
        run(&a)
    };

    let empty = folder(tmp.path(), "empty", &[]);
    let o = solve(&empty, "9x6", &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains(s(&empty)) && stderr(&o).contains("no usable images"),
        "{}",
        stderr(&o)
    );

    let four = folder(tmp.path(), "four", &[1, 2, 3, 4]);
    let o = solve(&four, "8x6", &[]);
    assert!(!o.status.success());
    let e = stderr(&o);
    assert!(
        e.contains("found in 0 of 4")
            && e.contains("left01.jpg")
            && e.contains("wrong pattern size"),
        "{e}"
    );

    let two = folder(tmp.path(), "two", &[1, 2]);
    let o = solve(&two, "9x6", &[]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("found in 2 of 2") && stderr(&o).contains("at least 3"),
        "{}",
        stderr(&o)
    );
    assert!(!out.exists(), "nothing written on failure");

    let o = solve(&four, "9x6", &["--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
    assert_eq!(v["images_used"].as_u64(), Some(4), "{v}");
    let first = std::fs::read(&out).expect("calibration written");
    let file: serde_json::Value = serde_json::from_slice(&first).expect("calibration JSON");
    for key in ["intrinsics", "provenance"] {
        assert!(!file[key].is_null(), "{key} recorded: {file}");
    }
    for key in ["target", "images", "date"] {
        assert!(
            !file["provenance"][key].is_null(),
            "provenance.{key}: {file}"
        );
    }

    // An existing calibration is kept unless --force.
    let three = folder(tmp.path(), "three", &[5, 6, 7]);
    let o = solve(&three, "9x6", &[]);
    assert!(!o.status.success());
    assert!(stderr(&o).contains("--force"), "{}", stderr(&o));
    assert_eq!(std::fs::read(&out).expect("kept"), first);
    let o = solve(&three, "9x6", &["--force"]);
    assert!(o.status.success(), "{}", stderr(&o));
    assert_ne!(std::fs::read(&out).expect("replaced"), first);

    // A single-camera file is not the probe's stereo calibration: verify says so.
    let o = run(&[
        "calib",
        "verify",
        "--images",
        s(&four),
        "--target",
        "calib/targets/twin-dots-7x9-2mm.toml",
        "--calib",
        s(&out),
    ]);
    assert!(!o.status.success());
    assert!(
        stderr(&o).contains("single-camera") && stderr(&o).contains("--split-halves"),
        "{}",
        stderr(&o)
    );
}

#[test]
fn verify_json_reports_the_distances_and_writes_the_histogram() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let rig = threadgauge::optics::load_rig(&Path::new(ROOT).join("hw/rigs/reference.toml"))
        .expect("rig");
    let cap = calib_common::render_dots(&rig, 3, 31, 7, tmp.path());
    let plot = tmp.path().join("hist.png");
    // The capture records its target: no --target. The committed reference calibration.
    let o = run(&[
        "calib",
        "verify",
        "--images",
        s(&cap),
        "--calib",
        "calib/reference/reference-calib.json",
        "--plot",
        s(&plot),
        "--json",
    ]);
    assert!(o.status.success(), "{}", stderr(&o));
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
    let n = v["distances"].as_u64().expect("distances");
    let max = v["max_error_um"].as_f64().expect("max_error_um");
    let mean = v["mean_error_um"].as_f64().expect("mean_error_um");
    let rms = v["rms_error_um"].as_f64().expect("rms_error_um");
    // 3 views of 7x9 dots: 110 grid-adjacent distances each.
    assert!(n >= 300, "{n} distances");
    assert!(mean <= rms && rms <= max, "mean {mean} rms {rms} max {max}");
    assert!(mean <= 2.5 && max <= 5.0, "mean {mean} um, max {max} um");
    let png = image::open(&plot).expect("histogram PNG");
    assert!(png.width() > 100 && png.height() > 100);
}

#[test]
fn one_bad_image_is_skipped_and_named_not_the_end_of_the_solve() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let dir = folder(tmp.path(), "mixed", &[1, 2, 3, 4]);
    std::fs::write(dir.join("broken.png"), b"not a PNG at all").expect("write");
    image::GrayImage::new(32, 24)
        .save(dir.join("small.png"))
        .expect("write a small image");
    let out = tmp.path().join("cal.json");
    let o = run(&[
        "calib",
        "solve",
        "--images",
        s(&dir),
        "--checkerboard",
        "9x6",
        "--square",
        "25",
        "--out",
        s(&out),
        "--json",
    ]);
    let e = stderr(&o);
    assert!(o.status.success(), "{e}");
    assert!(e.contains("broken.png") && e.contains("skipped"), "{e}");
    assert!(e.contains("small.png") && e.contains("differs"), "{e}");
    let v: serde_json::Value = serde_json::from_slice(&o.stdout).expect("JSON report");
    assert_eq!(v["images_used"].as_u64(), Some(4), "{v}");
    assert!(out.exists());
}

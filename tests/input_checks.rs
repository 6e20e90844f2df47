//! Issue 10 §5, every number and file checked where it enters: each refusal of the list is
//! tried on the real binary, which must exit non-zero naming the flag, key or file, write
//! nothing and leave what was there unchanged.

use std::path::{Path, PathBuf};
use std::process::{Child, Command, Output, Stdio};
use std::time::{Duration, Instant};

const BIN: &str = env!("CARGO_BIN_EXE_threadgauge");
const ROOT: &str = env!("CARGO_MANIFEST_DIR");

fn rig_file() -> PathBuf {
    Path::new(ROOT).join("hw/rigs/reference.toml")
}

fn run(args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .current_dir(ROOT)
        .stdin(Stdio::null())
        .output()
        .expect("the binary runs")
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

fn s(p: &Path) -> &str {
    p.to_str().expect("utf-8 path")
}

/// Asserts a refusal: non-zero exit and every `needle` in stderr.
fn refused(o: &Output, needles: &[&str]) {
    let err = stderr(o);
    assert!(
        !o.status.success(),
        "expected a refusal, got success: {err}"
    );
    for n in needles {
        assert!(err.contains(n), "stderr does not name `{n}`:\n{err}");
    }
}

fn reference_rig() -> threadgauge::base::rig::Rig {
    threadgauge::optics::load_rig(&rig_file()).expect("reference rig")
}

/// The exact calibration of the reference rig, written to `dir/calib.json`.
fn write_calib(dir: &Path) -> PathBuf {
    let cal = threadgauge::optics::true_calibration(&reference_rig());
    let p = dir.join("calib.json");
    std::fs::write(&p, serde_json::to_string_pretty(&cal).expect("json")).expect("calib");
    p
}

/// A capture written by hand (today's format): the manifest with `rig` (JSON, or none) and
/// `camera` size, and `frames` black frames of that size (8-bit). Tiny unless asked otherwise.
fn write_capture(
    dir: &Path,
    rig: Option<serde_json::Value>,
    size: [u64; 2],
    frames: u64,
) -> PathBuf {
    std::fs::create_dir_all(dir.join("frames")).expect("frames dir");
    let mut recs = Vec::new();
    for seq in 0..frames {
        let file = format!("frames/{seq:06}.png");
        image::GrayImage::new(size[0] as u32, size[1] as u32)
            .save(dir.join(&file))
            .expect("frame");
        recs.push(serde_json::json!({
            "seq": seq, "file": file, "timestamp_us": seq * 33_333,
            "exposure_us": 2000.0, "laser": "on",
        }));
    }
    let m = serde_json::json!({
        "format_version": 1,
        "source": "input_checks",
        "created": "2026-01-01T00:00:00Z",
        "rig": rig,
        "camera": {"id": "test", "width_px": size[0], "height_px": size[1], "bit_depth": 8,
                   "exposure_us": 2000.0, "gain_db": 0.0},
        "thread": "api-10rd",
        "frames": recs,
        "frames_failed": 0,
        "complete": true,
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&m).expect("json"),
    )
    .expect("manifest");
    dir.to_path_buf()
}

/// A change to a valid rig's or calibration's JSON.
type JsonChange = fn(&mut serde_json::Value);

fn rig_json(change: impl FnOnce(&mut serde_json::Value)) -> serde_json::Value {
    let mut v = serde_json::to_value(reference_rig()).expect("rig json");
    change(&mut v);
    v
}

// ---- Numbers: refused by clap, the flag named, nothing run ----

#[test]
fn non_finite_and_out_of_range_numbers_are_refused_naming_the_flag() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("out");
    let o = s(&out);
    let rig = rig_file();
    let rig = s(&rig);
    let calib = tmp.path().join("missing-calib.json");
    let calib = s(&calib);
    let record = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = ["record", "--camera", "sim", "--frames", "1", "--out", o]
            .iter()
            .map(|x| x.to_string())
            .collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let simulate = |extra: &[&'static str]| -> Vec<String> {
        let mut v: Vec<String> = ["simulate", "--rig", rig, "--out", o]
            .iter()
            .map(|x| x.to_string())
            .collect();
        v.extend(extra.iter().map(|x| x.to_string()));
        v
    };
    let strings = |a: &[&str]| a.iter().map(|x| x.to_string()).collect::<Vec<_>>();
    let cases: Vec<(Vec<String>, &str)> = vec![
        (record(&["--fps", "NaN"]), "--fps"),
        (record(&["--fps", "0"]), "--fps"),
        (record(&["--fps", "1e-300"]), "--fps"),
        (record(&["--exposure-us", "NaN"]), "--exposure-us"),
        (record(&["--exposure-us", "-100"]), "--exposure-us"),
        (record(&["--gain-db", "inf"]), "--gain-db"),
        (record(&["--bit-depth", "7"]), "--bit-depth"),
        (
            strings(&["record", "--camera", "sim", "--frames", "0", "--out", o]),
            "--frames",
        ),
        (
            strings(&["record", "--camera", "", "--frames", "1", "--out", o]),
            "--camera",
        ),
        (
            strings(&["laser", "--port", "/nonexistent", "on", "--for", "inf"]),
            "--for",
        ),
        (
            strings(&["laser", "--port", "/nonexistent", "on", "--for", "NaN"]),
            "--for",
        ),
        (
            strings(&["laser", "--port", "/nonexistent", "pulse", "0"]),
            "DURATION_US",
        ),
        (
            simulate(&["--height-error-mm", "-100"]),
            "--height-error-mm",
        ),
        (simulate(&["--dent-mm", "NaN"]), "--dent-mm"),
        (simulate(&["--noise", "inf"]), "--noise"),
        (
            strings(&["laser-emulator", "--corrupt", "NaN"]),
            "--corrupt",
        ),
        (
            strings(&["laser-emulator", "--corrupt", "1.5"]),
            "--corrupt",
        ),
        (
            strings(&["laser-emulator", "--duration-s", "1e300"]),
            "--duration-s",
        ),
        (strings(&["laser-emulator", "--serial", ""]), "--serial"),
        (
            strings(&[
                "run",
                "--camera",
                "sim",
                "--laser",
                "emulator",
                "--rig",
                rig,
                "--calib",
                calib,
                "--strobe",
                "--trigger-delay-us",
                "1000001",
            ]),
            "--trigger-delay-us",
        ),
        (
            strings(&[
                "run", "--camera", "sim", "--laser", "emulator", "--rig", rig, "--calib", calib,
                "--fps", "inf",
            ]),
            "--fps",
        ),
        (
            strings(&["design", "--rig", rig, "--set", "beta=NaN"]),
            "--set beta=NaN",
        ),
    ];
    for (args, flag) in &cases {
        let t = Instant::now();
        let a: Vec<&str> = args.iter().map(String::as_str).collect();
        let out = run(&a);
        refused(&out, &[flag]);
        // Refused where it enters: before any device, file or rendering.
        assert!(
            t.elapsed() < Duration::from_secs(5),
            "{a:?} took {:?}",
            t.elapsed()
        );
    }
    assert!(!out.exists(), "a refused command wrote {}", out.display());
}

// ---- Rigs and calibrations: validated wherever they come from ----

#[test]
fn a_bad_rig_is_refused_from_a_file_and_from_a_manifest_naming_the_key() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let calib = write_calib(tmp.path());
    // --rig TOML.
    let text = std::fs::read_to_string(rig_file())
        .expect("rig")
        .replace("alpha_deg = 38.5", "alpha_deg = 95.0");
    let bad = tmp.path().join("bad.toml");
    assert!(
        text.contains("alpha_deg = 95.0"),
        "the reference rig's alpha changed"
    );
    std::fs::write(&bad, &text).expect("bad rig");
    {
        let frame = tmp.path().join("f.png");
        image::GrayImage::new(16, 16).save(&frame).expect("png");
        let o = run(&["measure", s(&frame), "--rig", s(&bad), "--calib", s(&calib)]);
        refused(&o, &["bad.toml", "stereo.alpha_deg"]);
    }
    // The manifest's embedded rig (replay uses it without --rig).
    let cases: [(&str, JsonChange, &str); 3] = [
        (
            "alpha",
            |v| v["stereo"]["alpha_deg"] = 95.0.into(),
            "stereo.alpha_deg",
        ),
        (
            "depth",
            |v| v["camera"]["bit_depth"] = 7.into(),
            "camera.bit_depth",
        ),
        (
            "width",
            |v| v["laser"]["line_width_mm"] = 1e308.into(),
            "laser.line_width_mm",
        ),
    ];
    for (name, change, key) in cases {
        let cap = write_capture(&tmp.path().join(name), Some(rig_json(change)), [16, 16], 0);
        let o = run(&["replay", s(&cap), "--calib", s(&calib)]);
        refused(&o, &[key, "manifest.json"]);
    }
}

#[test]
fn a_bad_calibration_is_refused_naming_the_field() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let good = write_calib(tmp.path());
    let base: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&good).expect("calib")).expect("json");
    let cap = write_capture(&tmp.path().join("cap"), Some(rig_json(|_| {})), [16, 16], 0);
    let cases: [(&str, JsonChange, &str); 4] = [
        (
            "columns",
            |v| v["left"]["columns"] = serde_json::json!([1000, 10]),
            "left.columns",
        ),
        (
            "fx",
            |v| v["right"]["intrinsics"]["fx"] = 0.0.into(),
            "right.intrinsics.fx",
        ),
        (
            "normal",
            |v| v["prism_faces"][0]["normal"] = serde_json::json!([0.0, 0.0, 0.0]),
            "prism_faces[0].normal",
        ),
        (
            "size",
            |v| v["image_size"] = serde_json::json!([4_000_000_000u64, 1]),
            "image_size[0]",
        ),
    ];
    for (name, change, field) in cases {
        let mut v = base.clone();
        change(&mut v);
        let p = tmp.path().join(format!("{name}.json"));
        std::fs::write(&p, serde_json::to_string(&v).expect("json")).expect("bad calib");
        let file = format!("{name}.json");
        let o = run(&["replay", s(&cap), "--calib", s(&p)]);
        refused(&o, &[field, &file]);
        assert!(!stderr(&o).contains("panicked"), "{}", stderr(&o));
        let frame = tmp.path().join("f.png");
        image::GrayImage::new(16, 16).save(&frame).expect("png");
        let o = run(&[
            "measure",
            s(&frame),
            "--rig",
            s(&rig_file()),
            "--calib",
            s(&p),
        ]);
        refused(&o, &[field, &file]);
    }
}

#[test]
fn a_replay_camera_refuses_a_huge_frame_size_before_allocating() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("cap");
    write_capture(&cap, None, [16, 16], 1);
    // 100000 x 40000 = 4e9 pixels declared in the manifest.
    let m = cap.join("manifest.json");
    let text = std::fs::read_to_string(&m).expect("manifest");
    let mut v: serde_json::Value = serde_json::from_str(&text).expect("json");
    v["camera"]["width_px"] = 100_000.into();
    v["camera"]["height_px"] = 40_000.into();
    std::fs::write(&m, v.to_string()).expect("manifest");
    let out = tmp.path().join("rec");
    let camera = format!("replay:{}", cap.display());
    let o = run(&[
        "record",
        "--camera",
        &camera,
        "--frames",
        "1",
        "--out",
        s(&out),
    ]);
    refused(&o, &["width_px", "100000", "100000000"]);
    assert!(!stderr(&o).contains("memory allocation"), "{}", stderr(&o));
}

#[test]
fn calib_capture_of_the_twin_needs_no_relative_rig_path() {
    // Run from a directory without hw/: the default rig of `--camera sim` is built in.
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("cap");
    let target = Path::new(ROOT).join("calib/targets/twin-dots-7x9-2mm.toml");
    let o = Command::new(BIN)
        .args(["calib", "capture", "--camera", "sim", "--target"])
        .arg(&target)
        .arg("--out")
        .arg(&out)
        .args(["--views", "1", "--max-frames", "2"])
        .current_dir(tmp.path())
        .stdin(Stdio::null())
        .output()
        .expect("the binary runs");
    assert!(o.status.success(), "{}", stderr(&o));
    assert!(out.join("manifest.json").is_file());
}

// ---- Nothing overwritten without --force ----

#[test]
fn calib_verify_keeps_an_existing_histogram() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let calib = write_calib(tmp.path());
    let plot = tmp.path().join("mine.png");
    std::fs::write(&plot, b"precious").expect("plot");
    let o = run(&[
        "calib",
        "verify",
        "--images",
        s(tmp.path()),
        "--calib",
        s(&calib),
        "--plot",
        s(&plot),
    ]);
    refused(&o, &["mine.png", "--force"]);
    assert_eq!(std::fs::read(&plot).expect("kept"), b"precious");
    // The default histogram beside the calibration is kept the same way.
    let default = tmp.path().join("verify-histogram.png");
    std::fs::write(&default, b"precious").expect("plot");
    let o = run(&[
        "calib",
        "verify",
        "--images",
        s(tmp.path()),
        "--calib",
        s(&calib),
    ]);
    refused(&o, &["verify-histogram.png", "--force"]);
    assert_eq!(std::fs::read(&default).expect("kept"), b"precious");
}

#[test]
fn demo_keeps_an_existing_out() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("demo");
    std::fs::create_dir_all(&out).expect("dir");
    let rig = out.join("reference-rig.toml");
    std::fs::write(&rig, b"my rig").expect("rig");
    let o = run(&["demo", "--out", s(&out)]);
    refused(&o, &["reference-rig.toml", "--force"]);
    assert_eq!(std::fs::read(&rig).expect("kept"), b"my rig");
    assert!(!out.join("capture").exists());
}

#[test]
fn record_and_run_keep_an_existing_emulator_json() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let log = tmp.path().join("emu.jsonl");
    std::fs::write(&log, b"earlier log\n").expect("log");
    let calib = write_calib(tmp.path());
    let out = tmp.path().join("rec");
    let o = run(&[
        "record",
        "--camera",
        "sim",
        "--laser",
        "emulator",
        "--frames",
        "1",
        "--out",
        s(&out),
        "--emulator-json",
        s(&log),
    ]);
    refused(&o, &["emu.jsonl", "--force"]);
    assert!(!out.exists());
    let o = run(&[
        "run",
        "--camera",
        "sim",
        "--laser",
        "emulator",
        "--rig",
        s(&rig_file()),
        "--calib",
        s(&calib),
        "--frames",
        "1",
        "--emulator-json",
        s(&log),
    ]);
    refused(&o, &["emu.jsonl", "--force"]);
    assert_eq!(std::fs::read(&log).expect("kept"), b"earlier log\n");
}

#[test]
fn laser_emulator_keeps_a_path_that_is_not_its_own_link() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let file = tmp.path().join("laser-file");
    std::fs::write(&file, b"not a link").expect("file");
    let o = run(&["laser-emulator", "--link", s(&file), "--duration-s", "0.2"]);
    refused(&o, &["laser-file", "a file", "--force"]);
    assert_eq!(std::fs::read(&file).expect("kept"), b"not a link");

    let other = tmp.path().join("laser-other");
    std::os::unix::fs::symlink("/etc/hostname", &other).expect("symlink");
    let o = run(&["laser-emulator", "--link", s(&other), "--duration-s", "0.2"]);
    refused(&o, &["laser-other", "/etc/hostname", "--force"]);
    assert_eq!(
        std::fs::read_link(&other).expect("kept"),
        Path::new("/etc/hostname")
    );

    // A stale link to a pty (an earlier emulator's) is replaced without --force.
    let stale = tmp.path().join("laser-stale");
    std::os::unix::fs::symlink("/dev/pts/999999", &stale).expect("symlink");
    let o = run(&["laser-emulator", "--link", s(&stale), "--duration-s", "0.2"]);
    assert!(o.status.success(), "{}", stderr(&o));
}

#[test]
fn a_refused_simulate_leaves_nothing_behind() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let out = tmp.path().join("sim");
    let rig = rig_file();
    for (extra, needle) in [
        (&["--offset-mm", "9"][..], "--offset-mm"),
        (&["--frames", "0"][..], "--frames"),
        (&["--ring", "1"][..], "--ring"),
        (&["--dent-mm", "NaN"][..], "--dent-mm"),
    ] {
        let mut args = vec!["simulate", "--rig", s(&rig), "--out", s(&out)];
        args.extend_from_slice(extra);
        let o = run(&args);
        refused(&o, &[needle]);
        assert!(!out.exists(), "{extra:?} left {}", out.display());
    }
}

// ---- Exit status: nothing measured or recorded is a failure ----

#[test]
fn nothing_measured_exits_non_zero_with_the_reason() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let calib = write_calib(tmp.path());
    let rig = reference_rig();
    let size = [rig.camera.width_px as u64, rig.camera.height_px as u64];
    let cap = write_capture(&tmp.path().join("dark"), Some(rig_json(|_| {})), size, 1);
    // replay: the capture's one frame is black.
    let o = run(&["replay", s(&cap), "--calib", s(&calib)]);
    refused(&o, &["no frame", "could be measured"]);
    // measure: the same frame.
    let frame = cap.join("frames/000000.png");
    let o = run(&[
        "measure",
        s(&frame),
        "--rig",
        s(&rig_file()),
        "--calib",
        s(&calib),
    ]);
    refused(&o, &["000000.png", "could not be measured"]);
    // run: the same capture as a camera.
    let camera = format!("replay:{}", cap.display());
    let o = run(&[
        "run",
        "--camera",
        &camera,
        "--laser",
        "emulator",
        "--rig",
        s(&rig_file()),
        "--calib",
        s(&calib),
        "--frames",
        "1",
        "--replay-pace",
        "fast",
    ]);
    refused(&o, &["no frame was measured"]);
}

/// A `laser-emulator` child serving on `link`, stopped (killed) when dropped.
struct EmulatorChild(Child);

impl Drop for EmulatorChild {
    fn drop(&mut self) {
        let _ = self.0.kill();
        let _ = self.0.wait();
    }
}

#[test]
fn a_repeatedly_refused_trigger_stops_run_with_the_reason() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let calib = write_calib(tmp.path());
    let link = tmp.path().join("laser");
    let _emu = EmulatorChild(
        Command::new(BIN)
            .args([
                "laser-emulator",
                "--interlock-open",
                "--link",
                s(&link),
                "--duration-s",
                "60",
            ])
            .stdin(Stdio::null())
            .stdout(Stdio::null())
            .stderr(Stdio::null())
            .spawn()
            .expect("emulator"),
    );
    let t = Instant::now();
    while !link.exists() {
        assert!(t.elapsed() < Duration::from_secs(10), "no emulator link");
        std::thread::sleep(Duration::from_millis(20));
    }
    let t = Instant::now();
    let o = run(&[
        "run",
        "--camera",
        "sim",
        "--laser",
        s(&link),
        "--rig",
        s(&rig_file()),
        "--calib",
        s(&calib),
        "--strobe",
        "--trigger",
        "software",
        "--frames",
        "3",
    ]);
    refused(&o, &["TRIGGER", "times in a row", "interlock open"]);
    assert!(
        t.elapsed() < Duration::from_secs(30),
        "took {:?}",
        t.elapsed()
    );
}

fn run_with_config(cfg: &Path, args: &[&str]) -> Output {
    Command::new(BIN)
        .args(args)
        .env("THREADGAUGE_CONFIG", cfg)
        .env_remove("THREADGAUGE_DB")
        .output()
        .expect("run threadgauge")
}

#[test]
fn config_check_names_every_entry_and_what_is_wrong_with_it() {
    let tmp = tempfile::tempdir().expect("tempdir");
    let cfg = tmp.path().join("threadgauge.toml");
    let good = format!(
        "units = \"inch\"\n[devices]\nrig = {:?}\ncalibration = {:?}\ncamera = \"sim\"\nlaser = \"emulator\"\nstage = \"sim\"\n[store]\ndb = \"data/tg.db\"\n[station]\nbind = \"127.0.0.1:8470\"\n",
        rig_file(),
        Path::new(ROOT).join("calib/reference/reference-calib.json")
    );
    std::fs::create_dir(tmp.path().join("data")).expect("mkdir");
    std::fs::write(&cfg, &good).expect("write");
    let o = run_with_config(&cfg, &["config", "check", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let r: serde_json::Value = serde_json::from_slice(&o.stdout).expect("json");
    assert_eq!(r["ok"], true, "{r}");
    let keys: Vec<&str> = r["items"]
        .as_array()
        .expect("items")
        .iter()
        .filter_map(|i| i["key"].as_str())
        .collect();
    for k in [
        "devices.rig",
        "devices.calibration",
        "devices.camera",
        "devices.laser",
        "devices.stage",
        "store.db",
        "station.bind",
    ] {
        assert!(keys.contains(&k), "{k} not checked: {r}");
    }
    // Checking creates nothing.
    assert!(!tmp.path().join("data/tg.db").exists());

    // A missing port and a foreign database: both named, exit status 1, the file untouched.
    let foreign = tmp.path().join("foreign.db");
    std::fs::write(&foreign, b"not a database at all, just text").expect("write");
    let bad = good
        .replace("laser = \"emulator\"", "laser = \"/dev/nonexistent-tty\"")
        .replace("db = \"data/tg.db\"", "db = \"foreign.db\"");
    std::fs::write(&cfg, &bad).expect("write");
    let o = run_with_config(&cfg, &["config", "check"]);
    assert_eq!(o.status.code(), Some(1));
    let out = String::from_utf8_lossy(&o.stdout);
    assert!(
        out.contains("FAIL devices.laser") && out.contains("/dev/nonexistent-tty"),
        "{out}"
    );
    assert!(
        out.contains("FAIL store.db") && out.contains("foreign.db"),
        "{out}"
    );
    assert_eq!(
        std::fs::read(&foreign).expect("read"),
        b"not a database at all, just text"
    );

    // A misspelt key is refused when the file is read, by any command that reads it.
    std::fs::write(&cfg, "[devices]\nriggg = \"x\"\n").expect("write");
    let o = run_with_config(&cfg, &["stage", "status"]);
    assert_eq!(o.status.code(), Some(1));
    let e = stderr(&o);
    assert!(e.contains("threadgauge.toml") && e.contains("riggg"), "{e}");

    // The config file's devices are used when no flag is given; a flag overrides.
    std::fs::write(&cfg, "[devices]\nstage = \"sim\"\n").expect("write");
    let o = run_with_config(&cfg, &["stage", "status", "--json"]);
    assert!(o.status.success(), "{}", stderr(&o));
    let o = run_with_config(
        &cfg,
        &["stage", "--stage", "grbl:/dev/nonexistent-tty", "status"],
    );
    assert_eq!(o.status.code(), Some(1));
    assert!(
        stderr(&o).contains("/dev/nonexistent-tty"),
        "{}",
        stderr(&o)
    );
}

//! The operator station in a real headless Chromium (Debian's chromium and chromium-driver,
//! driven over WebDriver by fantoccini): `serve` on the twin (sim camera, laser emulator, sim
//! stage) on 127.0.0.1 and a free port; the live view updates; an inspection started with a
//! pipe number typed as a barcode scanner does (the number, then Enter) runs to its verdict,
//! whose text matches the store; a disposition is recorded; the report link opens; a browser
//! that drops its connection does not disturb acquisition.
//!
//! With `units = "inch"` in the config file the page shows inches (in/in for taper) converted
//! from the API's millimetres: the result's elements, the live figures, the stage position and
//! the wall-profile charts' axes.
//!
//! With `STATION_SCREENSHOTS=DIR` the live view and the result page are saved there as
//! station-live.png and station-result.png (docs/img holds the committed ones), and the page in
//! inches as station-inch.png (for a look; not committed).

mod station_support;

use fantoccini::{ClientBuilder, Locator};
use station_support::Station;
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const CHROMIUM: &str = "/usr/bin/chromium";

/// One browser and one station at a time (the machine has 2 cores).
static ONE_AT_A_TIME: tokio::sync::Mutex<()> = tokio::sync::Mutex::const_new(());

struct Driver {
    child: Child,
    port: u16,
    _profile: tempfile::TempDir,
}

impl Drop for Driver {
    fn drop(&mut self) {
        let _ = self.child.kill();
        let _ = self.child.wait();
    }
}

fn free_port() -> u16 {
    TcpListener::bind("127.0.0.1:0")
        .and_then(|l| l.local_addr())
        .map(|a| a.port())
        .expect("a free port")
}

fn start_driver() -> Driver {
    let port = free_port();
    let child = Command::new(CHROMEDRIVER)
        .arg(format!("--port={port}"))
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .expect("chromedriver (apt-get install chromium-driver) starts");
    let t0 = Instant::now();
    while std::net::TcpStream::connect(("127.0.0.1", port)).is_err() {
        assert!(
            t0.elapsed() < Duration::from_secs(20),
            "chromedriver did not listen"
        );
        std::thread::sleep(Duration::from_millis(100));
    }
    Driver {
        child,
        port,
        _profile: tempfile::tempdir().expect("profile dir"),
    }
}

async fn browser(d: &Driver) -> fantoccini::Client {
    let mut caps = serde_json::Map::new();
    caps.insert(
        "goog:chromeOptions".into(),
        serde_json::json!({
            "binary": CHROMIUM,
            "args": [
                "--headless", "--no-sandbox", "--disable-gpu", "--disable-quic", "--no-first-run",
                "--disable-background-networking", "--disable-component-update", "--disable-sync",
                "--disable-dev-shm-usage", "--window-size=1500,1750",
                format!("--user-data-dir={}", d._profile.path().display()),
            ]
        }),
    );
    let connector = hyper_util::client::legacy::connect::HttpConnector::new();
    ClientBuilder::new(connector)
        .capabilities(caps)
        .connect(&format!("http://127.0.0.1:{}", d.port))
        .await
        .expect("a WebDriver session")
}

async fn text_of(c: &fantoccini::Client, id: &str) -> String {
    match c.find(Locator::Id(id)).await {
        Ok(e) => e.text().await.unwrap_or_default(),
        Err(_) => String::new(),
    }
}

async fn wait_text(
    c: &fantoccini::Client,
    id: &str,
    secs: u64,
    what: &str,
    f: impl Fn(&str) -> bool,
) -> String {
    let t0 = Instant::now();
    loop {
        let t = text_of(c, id).await;
        if f(&t) {
            return t;
        }
        assert!(
            t0.elapsed() < Duration::from_secs(secs),
            "waited {secs} s for {what}: #{id} is {t:?}"
        );
        tokio::time::sleep(Duration::from_millis(200)).await;
    }
}

async fn screenshot(c: &fantoccini::Client, name: &str) {
    let Some(dir) = std::env::var_os("STATION_SCREENSHOTS") else {
        return;
    };
    let png = c.screenshot().await.expect("screenshot");
    std::fs::write(std::path::Path::new(&dir).join(name), png).expect("write screenshot");
}

/// The axes a chart of the page drew (its canvas's data-axes: labels and tick values).
async fn chart_axes(c: &fantoccini::Client, id: &str) -> serde_json::Value {
    let v = c
        .execute(
            "const e = document.getElementById(arguments[0]); return e && e.dataset.axes ? e.dataset.axes : '';",
            vec![serde_json::json!(id)],
        )
        .await
        .expect("script");
    serde_json::from_str(v.as_str().unwrap_or(""))
        .unwrap_or_else(|e| panic!("#{id} axes: {e}: {v}"))
}

/// A number shown with its unit ("0.05561 in"): the number and the unit.
fn shown(t: &str) -> (f64, String) {
    let mut w = t.split_whitespace();
    let v = w
        .next()
        .and_then(|x| x.parse().ok())
        .unwrap_or_else(|| panic!("not a number: {t:?}"));
    (v, w.next().unwrap_or("").to_string())
}

fn store_list(st: &Station) -> Vec<serde_json::Value> {
    let o = Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args(["inspections", "list", "--json", "--db"])
        .arg(&st.db)
        .output()
        .expect("inspections list");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    String::from_utf8_lossy(&o.stdout)
        .lines()
        .map(|l| serde_json::from_str(l).expect("JSON line"))
        .collect()
}

fn drops(s: &serde_json::Value) -> u64 {
    let a = &s["live"]["accounting"];
    ["dropped", "lost_before_acquisition", "results_dropped"]
        .iter()
        .map(|k| a[*k].as_u64().unwrap_or(0))
        .sum()
}

#[tokio::test(flavor = "current_thread")]
async fn an_operator_inspects_a_connection_in_the_browser() {
    let _one = ONE_AT_A_TIME.lock().await;
    // The station's own default travel (30 to 51.2 mm: an inch and more of teeth, so every
    // element is judged), not the tests' shorter one.
    let st = Station::start(&["--scan-to", "51.2"], &[]);
    st.admit();
    let d = start_driver();
    let c = browser(&d).await;
    c.goto(&st.url("/")).await.expect("the page opens");

    // The live view updates: the frame drawn changes.
    let first = wait_text(&c, "frame-seq", 60, "a first frame", |t| {
        t.parse::<u64>().is_ok()
    })
    .await;
    let f0: u64 = first.parse().unwrap_or(0);
    wait_text(&c, "frame-seq", 30, "a newer frame", |t| {
        t.parse::<u64>().is_ok_and(|f| f > f0 + 1)
    })
    .await;
    let drawn: bool = c
        .execute(
            "const g = document.getElementById('live-img').getContext('2d');\
             const d = g.getImageData(0, 0, 360, 270).data; let n = 0;\
             for (let i = 0; i < d.length; i += 4) n += d[i] > 40 ? 1 : 0; return n > 100;",
            vec![],
        )
        .await
        .expect("script")
        .as_bool()
        .unwrap_or(false);
    assert!(drawn, "the live image shows lit pixels");
    wait_text(&c, "laser-state", 10, "the laser on", |t| t.contains("ON")).await;
    // Let the measurement panel fill before the picture.
    wait_text(&c, "figures", 20, "a live measurement", |t| {
        t.contains("pitch")
    })
    .await;
    // The wall-profile charts have axes with units and tick values.
    for face in 0..4 {
        let axes = chart_axes(&c, &format!("profile-{face}")).await;
        assert!(
            axes["x"]["label"].as_str().unwrap_or("").contains("(mm)")
                && axes["y"]["label"].as_str().unwrap_or("").contains("(mm)"),
            "face {face}: {axes}"
        );
        assert!(
            axes["x"]["ticks"].as_array().map_or(0, Vec::len) >= 2
                && axes["y"]["ticks"].as_array().map_or(0, Vec::len) >= 2,
            "face {face}: {axes}"
        );
    }
    let axes = chart_axes(&c, "histogram").await;
    assert!(
        axes["x"]["label"].as_str().unwrap_or("").contains("DN"),
        "{axes}"
    );
    screenshot(&c, "station-live.png").await;

    // The inspection: operator's name, then the pipe number and Enter, as a scanner types it.
    let op = c
        .find(Locator::Id("operator"))
        .await
        .expect("operator field");
    op.send_keys("Ana Operator").await.expect("type");
    let pipe = c.find(Locator::Id("pipe")).await.expect("pipe field");
    pipe.click().await.expect("focus");
    pipe.send_keys("J-1001\u{E007}").await.expect("scan");
    let verdict = wait_text(&c, "verdict", 150, "the verdict", |t| !t.is_empty()).await;
    let stored = store_list(&st);
    assert_eq!(stored.len(), 1, "{stored:?}");
    let rec = &stored[0];
    assert_eq!(rec["joint"]["pipe_number"], "J-1001");
    assert_eq!(rec["operator"], "Ana Operator");
    assert_eq!(
        verdict.to_lowercase(),
        rec["verdict"].as_str().unwrap_or("?"),
        "the page's verdict is the store's"
    );
    let id = rec["uuid"].as_str().expect("uuid").to_string();

    // The disposition, with the operator's name.
    let sel = c.find(Locator::Id("disp-select")).await.expect("select");
    sel.select_by_value("recheck").await.expect("select");
    let by = c.find(Locator::Id("disp-by")).await.expect("by");
    by.clear().await.expect("clear");
    by.send_keys("Ana Operator").await.expect("type");
    c.find(Locator::Id("disp-save"))
        .await
        .expect("button")
        .click()
        .await
        .expect("click");
    wait_text(&c, "disp-status", 20, "the disposition recorded", |t| {
        t.contains("disposition recorded")
    })
    .await;
    let stored = store_list(&st);
    assert_eq!(
        stored[0]["dispositions"][0]["disposition"], "recheck",
        "{stored:?}"
    );
    assert_eq!(stored[0]["dispositions"][0]["by"], "Ana Operator");
    // The history shows it.
    wait_text(&c, "hist-table", 20, "the history row", |t| {
        t.contains("J-1001")
    })
    .await;
    c.execute("window.scrollTo(0, 0)", vec![])
        .await
        .expect("scroll");
    // The live view back after the scan, in the picture too.
    st.wait_state(60, "live again after the scan", |s| {
        s["mode"] == "live" && s["live"]["accounting"]["processed"].as_u64().unwrap_or(0) >= 2
    });
    tokio::time::sleep(Duration::from_millis(1500)).await;
    screenshot(&c, "station-result.png").await;

    // The report link opens.
    let href = c
        .find(Locator::Id("report-link"))
        .await
        .expect("link")
        .attr("href")
        .await
        .expect("href")
        .expect("a report link");
    assert!(
        href.contains(&format!("/api/inspections/{id}/report")),
        "{href}"
    );
    c.goto(&href).await.expect("the report opens");
    let src = c.source().await.expect("source");
    assert!(src.contains(&id), "the report is the inspection's: {src}");
    assert!(
        src.contains("Thread inspection report") && src.contains("<svg"),
        "the report page, with its plots: {src}"
    );

    // A browser that drops its connection does not disturb acquisition.
    c.goto(&st.url("/")).await.expect("back to the page");
    let s0 = st.wait_state(60, "live after the scan", |s| {
        s["mode"] == "live" && s["live"]["accounting"]["processed"].as_u64().unwrap_or(0) >= 3
    });
    wait_text(&c, "frame-seq", 30, "frames in the page", |t| {
        t.parse::<u64>().is_ok()
    })
    .await;
    let (run, dropped0) = (s0["live"]["runs"].clone(), drops(&s0));
    let p0 = s0["live"]["accounting"]["processed"].as_u64().unwrap_or(0);
    // Navigating away mid-stream closes the event stream and any frame request in flight.
    c.goto("about:blank").await.expect("leave");
    c.close().await.expect("close the browser");
    drop(d);
    let s1 = st.wait_state(30, "acquisition going on", |s| {
        s["live"]["accounting"]["processed"].as_u64().unwrap_or(0) >= p0 + 8
    });
    assert_eq!(s1["live"]["runs"], run, "the live run was not restarted");
    assert_eq!(s1["mode"], "live");
    assert_eq!(drops(&s1), dropped0, "drops unchanged: {s1}");
}

#[tokio::test(flavor = "current_thread")]
async fn with_units_inch_the_page_shows_inches_converted_from_the_stores_mm() {
    let _one = ONE_AT_A_TIME.lock().await;
    let cfg_dir = tempfile::tempdir().expect("tempdir");
    let cfg = cfg_dir.path().join("threadgauge.toml");
    std::fs::write(&cfg, "units = \"inch\"\n").expect("config file");
    let cfg_s = cfg.display().to_string();
    let st = Station::start(&[], &[("THREADGAUGE_CONFIG", cfg_s.as_str())]);
    assert_eq!(st.get_json("/api/state")["units"], "inch");
    st.admit();
    // An inspection through the API (the workflow in the page is the other test's).
    let done = st.inspect("J-2002");
    let id = done["result"]["id"].as_str().expect("stored").to_string();
    let stored = st.get_json(&format!("/api/inspections/{id}"));
    let d = start_driver();
    let c = browser(&d).await;
    c.goto(&st.url("/")).await.expect("the page opens");
    wait_text(&c, "verdict", 60, "the verdict", |t| !t.is_empty()).await;

    // The result's elements: each value as the store has it (mm, mm/m), converted.
    let rows = c
        .execute(
            "return Array.from(document.querySelectorAll('#result-elements tr')).slice(1)\
             .map((r) => [r.cells[0].textContent, r.cells[1].textContent]);",
            vec![],
        )
        .await
        .expect("script");
    let rows = rows.as_array().expect("rows").clone();
    let summary: Vec<&serde_json::Value> = stored["elements"]
        .as_array()
        .expect("elements")
        .iter()
        .filter(|e| e["z_from_mm"].is_null() && e["position"].is_null())
        .collect();
    assert_eq!(rows.len(), summary.len(), "{rows:?}");
    assert!(!rows.is_empty());
    for (row, e) in rows.iter().zip(&summary) {
        let name = e["element"].as_str().expect("element");
        assert_eq!(row[0], name);
        let (v, unit) = shown(row[1].as_str().expect("text"));
        let mm = e["value"].as_f64().expect("value");
        let (want, want_unit) = if name.starts_with("taper") {
            (mm / 1000.0, "in/in")
        } else {
            (mm / 25.4, "in")
        };
        assert_eq!(unit, want_unit, "{name}: {row}");
        assert!(
            (v - want).abs() <= 0.5e-5 + 1e-12,
            "{name}: page {v} {unit}, store {mm} mm -> {want}"
        );
    }

    // The live figures: the frame's pitch (mm in the API) in inches.
    wait_text(&c, "figures", 60, "a live measurement", |t| {
        t.contains("pitch")
    })
    .await;
    let v = c
        .execute(
            "const r = document.querySelector('#figures tr:nth-child(2)');\
             return [r.cells[1].textContent, lastFrame.report.pitch_mm, lastFrame.profiles];",
            vec![],
        )
        .await
        .expect("script");
    let (pitch, unit) = shown(v[0].as_str().expect("pitch text"));
    let pitch_mm = v[1].as_f64().expect("pitch mm");
    assert_eq!(unit, "in");
    assert!(
        (pitch - pitch_mm / 25.4).abs() <= 0.5e-5 + 1e-12,
        "page {pitch} in, frame {pitch_mm} mm"
    );
    // The wall-profile charts: axes in inches, ticks within the points' span in inches.
    let axes = chart_axes(&c, "profile-0").await;
    assert!(
        axes["x"]["label"].as_str().unwrap_or("").contains("(in)")
            && axes["y"]["label"].as_str().unwrap_or("").contains("(in)"),
        "{axes}"
    );
    let pts = v[2][0]["points"].as_array().cloned().unwrap_or_default();
    if pts.len() > 2 {
        let zs: Vec<f64> = pts.iter().filter_map(|p| p[0].as_f64()).collect();
        let (z0, z1) = zs
            .iter()
            .fold((f64::MAX, f64::MIN), |(a, b), z| (a.min(*z), b.max(*z)));
        for t in axes["x"]["ticks"].as_array().expect("ticks") {
            let t: f64 = t.as_str().and_then(|x| x.parse().ok()).expect("tick");
            assert!(
                t >= z0 / 25.4 - 0.2 && t <= z1 / 25.4 + 0.2,
                "tick {t} in outside {z0}..{z1} mm"
            );
        }
    }
    // The stage position: moved to 30 mm through the API, shown as 1.1811 in.
    let (s, b) = st.http("POST", "/api/stage/home", None, &[]);
    assert_eq!(s, 200, "{b}");
    let (s, b) = st.http("POST", "/api/stage/move", Some(r#"{"z_mm": 30.0}"#), &[]);
    assert_eq!(s, 200, "{b}");
    let mm = st.get_json("/api/stage")["position_mm"]
        .as_f64()
        .expect("a homed stage's position");
    wait_text(&c, "stage-pos", 20, "the stage position in inches", |t| {
        let mut w = t.split_whitespace();
        let v: Option<f64> = w.next().and_then(|x| x.parse().ok());
        w.next() == Some("in") && v.is_some_and(|v| (v - mm / 25.4).abs() <= 0.5e-4 + 1e-12)
    })
    .await;
    c.execute("window.scrollTo(0, 0)", vec![])
        .await
        .expect("scroll");
    screenshot(&c, "station-inch.png").await;
    c.close().await.expect("close the browser");
}

//! The operator station in a real headless Chromium (Debian's chromium and chromium-driver,
//! driven over WebDriver by fantoccini): `serve` on the twin (sim camera, laser emulator, sim
//! stage) on 127.0.0.1 and a free port; the live view updates; an inspection started with a
//! pipe number typed as a barcode scanner does (the number, then Enter) runs to its verdict,
//! whose text matches the store; a disposition is recorded; the report link opens; a browser
//! that drops its connection does not disturb acquisition.
//!
//! With `STATION_SCREENSHOTS=DIR` the live view and the result page are saved there as
//! station-live.png and station-result.png (docs/img holds the committed ones).

mod station_support;

use fantoccini::{ClientBuilder, Locator};
use station_support::Station;
use std::net::TcpListener;
use std::process::{Child, Command, Stdio};
use std::time::{Duration, Instant};

const CHROMEDRIVER: &str = "/usr/bin/chromedriver";
const CHROMIUM: &str = "/usr/bin/chromium";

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
                "--disable-dev-shm-usage", "--window-size=1500,1500",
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
    let st = Station::start(&[], &[]);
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

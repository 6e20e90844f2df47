//! Bench mode (ignored by default): the station's rig loop at 100 fps on a looped replay of the
//! twin's reference frame, with no client and then with two clients pulling every live frame
//! (and each reading the event stream): the frame path's drops and the processing latency of
//! both runs. `STATION_BENCH_S` sets each run's length (default 20 s).
//!
//! `cargo test --all-features --test station_bench -- --ignored --nocapture`

use crate::station_support;

use station_support::{http, Station, RIG};
use std::io::Read;
use std::sync::atomic::{AtomicBool, AtomicU64, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

fn figures(s: &serde_json::Value) -> String {
    let a = &s["live"]["accounting"];
    format!(
        "acquired {}, processed {}, dropped {} (channel full {}, late {}), lost before acquisition {}, \
         results dropped {}; latency p50 {:.2} ms, p99 {:.2} ms, mean {:.2} ms; {:.1} fps",
        a["acquired"],
        a["processed"],
        a["dropped"],
        a["dropped_channel_full"],
        a["dropped_late"],
        a["lost_before_acquisition"],
        a["results_dropped"],
        s["live"]["latency_p50_us"].as_f64().unwrap_or(f64::NAN) / 1e3,
        s["live"]["latency_p99_us"].as_f64().unwrap_or(f64::NAN) / 1e3,
        s["live"]["latency_mean_us"].as_f64().unwrap_or(f64::NAN) / 1e3,
        a["fps"].as_f64().unwrap_or(0.0)
    )
}

/// Restarts the live run (laser on again) so the next figures are the next run's alone.
fn restart(st: &Station) -> u64 {
    let before = st.get_json("/api/state")["live"]["runs"]
        .as_u64()
        .unwrap_or(0);
    let (s, b) = st.http("POST", "/api/laser", Some(r#"{"mode": "on"}"#), &[]);
    assert_eq!(s, 200, "{b}");
    st.wait_state(30, "the run restarted", |s| {
        s["live"]["runs"].as_u64().unwrap_or(0) > before
            && s["live"]["accounting"]["processed"].as_u64().unwrap_or(0) > 0
    })["live"]["runs"]
        .as_u64()
        .unwrap_or(0)
}

#[test]
#[ignore]
fn rig_loop_at_100_fps_with_and_without_two_clients() {
    let secs: u64 = std::env::var("STATION_BENCH_S")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(20);
    let tmp = tempfile::tempdir().expect("tempdir");
    let cap = tmp.path().join("cap");
    let o = std::process::Command::new(env!("CARGO_BIN_EXE_threadgauge"))
        .args([
            "simulate", "--rig", RIG, "--thread", "api-10rd", "--frames", "4", "--seed", "3",
            "--out",
        ])
        .arg(&cap)
        .output()
        .expect("simulate");
    assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
    let camera = format!("replay:{}", cap.display());
    let calib = cap.join("calib.json");
    let calib = calib.to_string_lossy();
    let st = Station::start(
        &["--camera", &camera, "--calib", &calib, "--fps", "100"],
        &[],
    );
    st.wait_state(60, "live", |s| s["mode"] == "live");
    let mut rows = Vec::new();
    for clients in [0usize, 2] {
        restart(&st);
        let stop = Arc::new(AtomicBool::new(false));
        let got = Arc::new(AtomicU64::new(0));
        let mut threads = Vec::new();
        for _ in 0..clients {
            let (addr, halt, got) = (st.addr.clone(), stop.clone(), got.clone());
            threads.push(std::thread::spawn(move || {
                let mut after: Option<u64> = None;
                while !halt.load(Ordering::Relaxed) {
                    let path = match after {
                        Some(a) => format!("/api/frame?after={a}"),
                        None => "/api/frame".into(),
                    };
                    let (s, b) = http(&addr, "GET", &path, None, &[]);
                    if s == 200 {
                        let v: serde_json::Value = serde_json::from_str(&b).unwrap_or_default();
                        after = v["seq"].as_u64();
                        got.fetch_add(1, Ordering::Relaxed);
                    }
                }
            }));
            let (addr, halt) = (st.addr.clone(), stop.clone());
            threads.push(std::thread::spawn(move || {
                use std::io::Write;
                let Ok(mut s) = std::net::TcpStream::connect(&addr) else {
                    return;
                };
                let _ = s.set_read_timeout(Some(Duration::from_millis(500)));
                let _ = s.write_all(
                    format!("GET /api/events HTTP/1.1\r\nHost: {addr}\r\n\r\n").as_bytes(),
                );
                let mut buf = [0u8; 65536];
                while !halt.load(Ordering::Relaxed) {
                    let _ = s.read(&mut buf);
                }
            }));
        }
        let t0 = Instant::now();
        std::thread::sleep(Duration::from_secs(secs));
        let s = st.get_json("/api/state");
        stop.store(true, Ordering::Relaxed);
        for t in threads {
            let _ = t.join();
        }
        let line = format!(
            "{clients} clients, {:.0} s: {}; frames sent to the clients {}",
            t0.elapsed().as_secs_f64(),
            figures(&s),
            got.load(Ordering::Relaxed)
        );
        println!("{line}");
        rows.push((clients, s));
    }
    let load = std::fs::read_to_string("/proc/loadavg").unwrap_or_default();
    println!("load average: {load}");
    // Both runs acquired frames at the asked rate's order and measured them.
    for (clients, s) in &rows {
        let processed = s["live"]["accounting"]["processed"].as_u64().unwrap_or(0);
        assert!(processed > 10 * secs, "{clients} clients: {}", figures(s));
    }
}

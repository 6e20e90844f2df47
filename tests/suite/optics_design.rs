//! The design tool: printed closed forms against numerical ray tracing for the paper's Fig. 4
//! (a)(b)(c) and Fig. 10 (a)(b)(c) configurations; documented slips only.

use threadgauge::optics::design::{evaluate, DesignInput, Quantity, PRINTED_SLIPS};

fn fig4(alpha: f64, beta: f64, d: f64, l: f64, sx: f64, sy: f64, f: f64) -> DesignInput {
    DesignInput {
        alpha_deg: alpha,
        beta_deg: beta,
        d_mm: d,
        l_mm: l,
        sx_mm: sx,
        sy_mm: sy,
        f_mm: f,
        ..DesignInput::paper_sec3()
    }
}

fn fig10(gamma: f64, theta: f64) -> DesignInput {
    DesignInput {
        gamma_deg: gamma,
        theta_deg: theta,
        ..DesignInput::paper_sec3()
    }
}

fn configs() -> Vec<(&'static str, DesignInput)> {
    vec![
        ("fig4a", fig4(45.0, 55.0, 20.0, 40.0, 12.0, 12.0, 20.0)),
        ("fig4b", fig4(44.0, 52.0, 10.0, 40.0, 8.0, 12.0, 20.0)),
        ("fig4c", fig4(44.0, 52.0, 10.0, 40.0, 12.0, 12.0, 40.0)),
        ("fig10a", fig10(45.0, 0.0)),
        ("fig10b", fig10(35.0, 0.0)),
        ("fig10c", fig10(45.0, 30.0)),
    ]
}

fn documented(key: &str) -> bool {
    PRINTED_SLIPS
        .iter()
        .any(|(k, _)| *k == key || (k.ends_with('*') && key.starts_with(&k[..k.len() - 1])))
}

/// Closed forms that have no documented slip agree with the ray trace to 1e-6 relative; the
/// documented slips disagree (so the list stays honest) and their corrected closed forms agree.
#[test]
fn closed_forms_match_the_ray_trace_or_the_slip_is_documented() {
    for (name, inp) in configs() {
        for q in evaluate(&inp) {
            let printed = Quantity::rel_diff(q.closed_form, q.ray_traced);
            if documented(q.key) {
                if let Some(c) = q.corrected {
                    let d = Quantity::rel_diff(Some(c), q.ray_traced)
                        .unwrap_or_else(|| panic!("{name} {}: no ray-traced value", q.key));
                    assert!(
                        d < 1e-6,
                        "{name} {}: corrected {c} vs traced {:?}",
                        q.key,
                        q.ray_traced
                    );
                }
            } else {
                let d = printed.unwrap_or_else(|| {
                    panic!(
                        "{name} {}: closed {:?} traced {:?}",
                        q.key, q.closed_form, q.ray_traced
                    )
                });
                assert!(
                    d < 1e-6,
                    "{name} {}: printed {:?} vs traced {:?}",
                    q.key,
                    q.closed_form,
                    q.ray_traced
                );
            }
        }
    }
}

#[test]
fn documented_slips_really_disagree_somewhere() {
    for (key, _) in PRINTED_SLIPS {
        let disagrees = configs().iter().any(|(_, inp)| {
            evaluate(inp).iter().any(|q| {
                (q.key == key || (key.ends_with('*') && q.key.starts_with(&key[..key.len() - 1])))
                    && !q.printed_agrees(1e-6)
            })
        });
        assert!(
            disagrees,
            "slip {key} is listed but the printed formula agrees everywhere"
        );
    }
}

#[test]
fn ray_traced_values_are_the_geometry_of_the_optics_room() {
    // The traced baseline is the distance of the virtual centres of the Probe's own cameras.
    let inp = DesignInput::paper_sec3();
    let qs = evaluate(&inp);
    let ba = qs
        .iter()
        .find(|q| q.key == "baseline_mm")
        .and_then(|q| q.ray_traced);
    let [o_r, o_l] = threadgauge::optics::design::virtual_centres(&inp);
    assert!((ba.expect("traced baseline") - (o_r - o_l).norm()).abs() < 1e-9);
    // Phi: the axis of O_r against the baseline, 102 deg at alpha 45, beta 51.
    let phi = qs
        .iter()
        .find(|q| q.key == "phi_deg")
        .and_then(|q| q.ray_traced);
    assert!((phi.expect("traced phi") - 102.0).abs() < 1e-9);
}

fn bin() -> std::process::Command {
    std::process::Command::new(env!("CARGO_BIN_EXE_threadgauge"))
}

fn rig(name: &str) -> String {
    format!("{}/hw/rigs/{name}", env!("CARGO_MANIFEST_DIR"))
}

#[test]
fn design_json_gives_both_values_and_their_difference() {
    let out = bin()
        .args([
            "design",
            "--rig",
            &rig("paper-sec3.toml"),
            "--set",
            "beta=52",
            "--json",
        ])
        .output()
        .expect("run threadgauge");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).expect("JSON");
    assert_eq!(v["inputs"]["beta_deg"], 52.0);
    for key in [
        "fov_m_mm",
        "h_d_mm",
        "baseline_mm",
        "object_distance_mm",
        "phi_deg",
        "inner_mirror_short_mm",
        "mir_vl1_mm",
    ] {
        let q = &v[key];
        assert!(
            q["ray_traced"].is_f64() && q["closed_form"].is_f64(),
            "{key}: {q}"
        );
        let d = q["closed_form"].as_f64().unwrap_or(f64::NAN)
            - q["ray_traced"].as_f64().unwrap_or(f64::NAN);
        assert!(
            (q["difference"].as_f64().unwrap_or(f64::NAN) - d).abs() < 1e-9,
            "{key}"
        );
    }
    assert_eq!(v["baseline_mm"]["agrees"], false);
    assert_eq!(v["fov_m_mm"]["agrees"], true);
    let c = v["virtual_camera_right_center_mm"]
        .as_array()
        .expect("centre");
    assert!(c.len() == 3 && c[0].as_f64().unwrap_or(0.0) < 0.0);
}

#[test]
fn design_text_says_where_they_disagree_and_rejects_unknown_names() {
    let out = bin()
        .args(["design", "--rig", &rig("reference.toml")])
        .output()
        .expect("run threadgauge");
    assert!(out.status.success());
    let text = String::from_utf8_lossy(&out.stdout);
    assert!(
        text.contains("DISAGREES") && text.contains("Ba = 2 d sin(2b-2a) + 4 L sin^2 b"),
        "{text}"
    );
    let out = bin()
        .args(["design", "--rig", &rig("reference.toml"), "--set", "zeta=3"])
        .output()
        .expect("run threadgauge");
    assert!(!out.status.success());
    assert!(String::from_utf8_lossy(&out.stderr).contains("unknown design parameter `zeta`"));
}

#[test]
fn sweep_prints_a_csv_table_of_change_rates() {
    let out = bin()
        .args([
            "design",
            "--rig",
            &rig("paper-sec3.toml"),
            "sweep",
            "--param",
            "beta",
            "--from",
            "47",
            "--to",
            "59",
            "--steps",
            "6",
        ])
        .output()
        .expect("run threadgauge");
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let text = String::from_utf8_lossy(&out.stdout);
    let lines: Vec<&str> = text.lines().collect();
    assert_eq!(lines.len(), 1 + 7 + 1);
    let header: Vec<&str> = lines[0].split(',').collect();
    let col = header
        .iter()
        .position(|h| *h == "d_phi_deg_per_beta")
        .expect("phi rate column");
    // Phi = 90 + 2 beta - 2 alpha: its change rate per degree of beta is 2.
    for row in &lines[1..8] {
        let rate: f64 = row
            .split(',')
            .nth(col)
            .and_then(|x| x.parse().ok())
            .expect("rate");
        assert!((rate - 2.0).abs() < 1e-6, "{row}");
    }
    assert!(lines[8].starts_with("mean_abs_rate"));
}

#[test]
fn optimize_writes_a_valid_rig_and_never_overwrites() {
    let dir = tempfile::tempdir().expect("temp dir");
    let out_path = dir.path().join("opt.toml");
    let run = |force: bool| {
        let mut c = bin();
        c.args([
            "design",
            "--rig",
            &rig("reference.toml"),
            "optimize",
            "--free",
            "alpha,beta,d,L,l",
            "--out",
        ]);
        c.arg(&out_path);
        if force {
            c.arg("--force");
        }
        c.output().expect("run threadgauge")
    };
    let first = run(false);
    assert!(
        first.status.success(),
        "{}",
        String::from_utf8_lossy(&first.stderr)
    );
    let rig = threadgauge::optics::load_rig(&out_path).expect("optimised rig loads");
    // The constraints the optimiser enforces hold for what it wrote.
    assert!(rig.prism.base_mm / 2.0 * 2f64.sqrt() + 2.5 <= 35.0 + 0.05);
    let second = run(false);
    assert!(!second.status.success());
    assert!(String::from_utf8_lossy(&second.stderr).contains("refusing to overwrite"));
    assert!(run(true).status.success());
}

#[test]
fn a_closed_stdout_ends_the_command_quietly() {
    // `threadgauge design sweep ... | head -1`: the reader goes away after the first line.
    use std::io::{BufRead, BufReader};
    let mut child = bin()
        .args([
            "design",
            "sweep",
            "--rig",
            &rig("reference.toml"),
            "--param",
            "beta",
            "--from",
            "40",
            "--to",
            "60",
            "--steps",
            "4000",
        ])
        .stdout(std::process::Stdio::piped())
        .stderr(std::process::Stdio::piped())
        .spawn()
        .expect("run threadgauge");
    let stdout = child.stdout.take().expect("piped stdout");
    let mut first = String::new();
    BufReader::new(stdout)
        .read_line(&mut first)
        .expect("first line");
    assert!(first.contains("beta"), "CSV header: {first}");
    // The reader (and with it the pipe's read end) is dropped here.
    let out = child.wait_with_output().expect("wait");
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!err.contains("panicked"), "{err}");
    assert!(out.status.success(), "{:?}: {err}", out.status);
}

//! Accuracy evaluation against the digital twin's truth on the reference rig (noise 2 DN,
//! speckle, radial offset up to 0.5 mm, tilt up to 0.3 deg, 8-round and 10-round).
//! Too slow for the test suite; the tests run a representative subset.
//!
//! Modes (`cargo bench --bench measure_eval -- MODE`):
//! - (none) or `single`: 20 captures (seeds 100..119), one frame each: mean absolute errors
//!   of pitch, height and taper.
//! - `multi [detail]`: 12 captures (seeds 300..311) of 8 frames with the probe turned 5 deg
//!   between frames: per capture the combined errors of the capture combination
//!   (`combine_frames`) and of the alternatives compared with it, then mean and max absolute
//!   error of each; `detail` adds every frame's sections.
//! - `diag`: where the per-frame taper scatter comes from: the same 8-frame captures rendered
//!   with and without speckle, noise and blur, and the twin's exact wall profiles fitted
//!   without any image in between.

#[path = "../tests/measure_common/mod.rs"]
mod measure_common;

use measure_common::{render_and_measure_with, Measured};
use threadgauge::capture::FrameTruth;
use threadgauge::sim::SimOptions;
use threadgauge::thread::params::{
    combine_frames, combine_sections, combine_weighted, fit_section, SectionParams, SectionScratch,
    ThreadNominal, ThreadParams, U_FLOOR,
};
use threadgauge::thread::spec::{ThreadErrors, ThreadForm};

fn main() {
    let args: Vec<String> = std::env::args()
        .skip(1)
        .filter(|a| !a.starts_with("--"))
        .collect();
    let detail = args.iter().any(|a| a == "detail");
    match args.first().map(String::as_str) {
        None | Some("single") => single(),
        Some("multi") => multi(detail),
        Some("diag") => diag(),
        Some("multi8") => multi_n(detail, 8),
        Some(other) => {
            eprintln!("unknown mode {other}: single, multi [detail] or diag");
            std::process::exit(2);
        }
    }
}

/// The 20 single-frame captures (unchanged since session 1).
fn single() {
    let (mut ep, mut eh, mut et, mut n, mut failed) = (0.0, 0.0, 0.0, 0usize, 0usize);
    println!("seed form      offset  tilt   d_pitch_mm d_height_mm d_taper_mm_per_m");
    for i in 0..20u64 {
        let seed = 100 + i;
        let form = if i % 2 == 0 {
            ThreadForm::Api10Rd
        } else {
            ThreadForm::Api8Rd
        };
        // Deterministic spread of placements over the allowed range.
        let offset = 0.5 * (((i * 7) % 11) as f64 / 10.0) * if i % 3 == 0 { -1.0 } else { 1.0 };
        let tilt = 0.3 * (((i * 5) % 7) as f64 / 6.0) * if i % 4 < 2 { 1.0 } else { -1.0 };
        let opts = SimOptions {
            seed,
            ..SimOptions::default()
        };
        let m = render_and_measure_with(form, ThreadErrors::default(), offset, tilt, opts, 1);
        match m.frames[0].params.as_ref() {
            Some(p) => {
                let (dp, dh, dt) = (
                    p.pitch_mm - m.truth.pitch_mm,
                    p.thread_height_mm - m.truth.thread_height_mm,
                    p.taper_mm_per_m - m.truth.taper_mm_per_m,
                );
                println!(
                    "{seed:<4} {:<9} {offset:>6.2} {tilt:>6.2} {dp:>+11.5} {dh:>+11.5} {dt:>+11.3}",
                    form.name()
                );
                ep += dp.abs();
                eh += dh.abs();
                et += dt.abs();
                n += 1;
            }
            None => {
                println!(
                    "{seed:<4} {:<9} {offset:>6.2} {tilt:>6.2} not measured",
                    form.name()
                );
                failed += 1;
            }
        }
    }
    let nf = n.max(1) as f64;
    println!(
        "MAE over {n} captures ({failed} not measured): pitch {:.5} mm, height {:.5} mm, taper {:.3} mm/m (targets 0.002, 0.010, 1.5)",
        ep / nf,
        eh / nf,
        et / nf
    );
}

/// One 8-frame capture of the multi-frame evaluation.
#[derive(Clone, Copy)]
struct Case {
    seed: u64,
    form: ThreadForm,
    offset_mm: f64,
    tilt_deg: f64,
}

/// Frames per capture and the turn between them.
const FRAMES: u64 = 8;
const TURN_DEG: f64 = 5.0;

/// The multi-frame captures: both forms, offsets up to 0.5 mm, tilts up to 0.3 deg.
fn cases(n: u64) -> Vec<Case> {
    (0..n)
        .map(|i| Case {
            seed: 300 + i,
            form: if i % 2 == 0 {
                ThreadForm::Api10Rd
            } else {
                ThreadForm::Api8Rd
            },
            offset_mm: 0.1 * (i % 6) as f64 * if i % 3 == 1 { -1.0 } else { 1.0 },
            tilt_deg: 0.3 * (((i * 5) % 7) as f64 / 6.0) * if i % 4 >= 2 { -1.0 } else { 1.0 },
        })
        .collect()
}

fn render(c: &Case, opts: SimOptions) -> Measured {
    render_and_measure_with(
        c.form,
        ThreadErrors::default(),
        c.offset_mm,
        c.tilt_deg,
        SimOptions {
            seed: c.seed,
            rotate_deg_per_frame: TURN_DEG,
            ..opts
        },
        FRAMES,
    )
}

/// The sections of the twin's exact wall profiles of one frame (no image in between), faces
/// paired (0, 2) and (1, 3) as the pipeline pairs them.
fn truth_sections(ft: &FrameTruth, nominal: &ThreadNominal) -> Vec<SectionParams> {
    let wall = |face: u8| -> Option<Vec<[f64; 2]>> {
        let s = ft.sections.iter().find(|s| s.face == face)?;
        let (sx, sy) = s
            .points_mm
            .iter()
            .fold((0.0, 0.0), |(a, b), p| (a + p[0], b + p[1]));
        let (sn, cs) = sy.atan2(sx).sin_cos();
        Some(
            s.points_mm
                .iter()
                .map(|p| [p[2], p[0] * cs + p[1] * sn])
                .collect(),
        )
    };
    let mut scratch = SectionScratch::default();
    [(0u8, 2u8), (1, 3)]
        .iter()
        .filter_map(|&(a, b)| {
            let (wa, wb) = (wall(a)?, wall(b)?);
            fit_section([a, b], &wa, &wb, nominal, &mut scratch).ok()
        })
        .collect()
}

/// A way of combining a capture's frames into one value per parameter.
struct Candidate {
    name: &'static str,
    combine: fn(&Measured, &ThreadNominal) -> Option<[f64; 3]>,
}

fn frame_params(m: &Measured) -> Vec<Option<ThreadParams>> {
    m.frames.iter().map(|f| f.params.clone()).collect()
}

fn candidates() -> Vec<Candidate> {
    vec![
        Candidate {
            name: "combine_frames",
            combine: |m, nom| {
                let s = combine_frames(&frame_params(m), nom)?;
                Some([s.pitch.value, s.thread_height.value, s.taper.value])
            },
        },
        Candidate {
            name: "plain mean of frames",
            combine: |m, _| {
                let p: Vec<ThreadParams> =
                    m.frames.iter().filter_map(|f| f.params.clone()).collect();
                if p.is_empty() {
                    return None;
                }
                let n = p.len() as f64;
                Some([
                    p.iter().map(|q| q.pitch_mm).sum::<f64>() / n,
                    p.iter().map(|q| q.thread_height_mm).sum::<f64>() / n,
                    p.iter().map(|q| q.taper_mm_per_m).sum::<f64>() / n,
                ])
            },
        },
        Candidate {
            name: "plain mean of sections",
            combine: |m, _| {
                let s: Vec<&SectionParams> = m.frames.iter().flat_map(|f| &f.sections).collect();
                if s.is_empty() {
                    return None;
                }
                let n = s.len() as f64;
                Some([
                    s.iter().map(|q| q.pitch_mm).sum::<f64>() / n,
                    s.iter().map(|q| q.thread_height_mm).sum::<f64>() / n,
                    s.iter().map(|q| q.taper_mm_per_m).sum::<f64>() / n,
                ])
            },
        },
        Candidate {
            name: "weighted, all sections",
            combine: |m, _| {
                let s: Vec<&SectionParams> = m.frames.iter().flat_map(|f| &f.sections).collect();
                let c = |g: fn(&SectionParams) -> (f64, f64), floor: f64| {
                    combine_weighted(&s.iter().map(|q| g(q)).collect::<Vec<_>>(), floor)
                        .map(|c| c.value)
                };
                Some([
                    c(|q| (q.pitch_mm, q.u_pitch_mm), U_FLOOR.0)?,
                    c(|q| (q.thread_height_mm, q.u_thread_height_mm), U_FLOOR.1)?,
                    c(|q| (q.taper_mm_per_m, q.u_taper_mm_per_m), U_FLOOR.2)?,
                ])
            },
        },
    ]
}

fn multi(detail: bool) {
    multi_n(detail, 12)
}

fn multi_n(detail: bool, n: u64) {
    let cs = cases(n);
    let cands = candidates();
    let mut errs: Vec<Vec<[f64; 3]>> = vec![Vec::new(); cands.len()];
    println!(
        "{} captures x {FRAMES} frames turned {TURN_DEG} deg; errors pitch mm, height mm, taper mm/m",
        cs.len()
    );
    for c in &cs {
        let m = render(c, SimOptions::default());
        let nominal = ThreadNominal::from_spec(c.form.spec());
        let truth = [
            m.truth.pitch_mm,
            m.truth.thread_height_mm,
            m.truth.taper_mm_per_m,
        ];
        println!(
            "seed {} {:<8} offset {:+.2} tilt {:+.2}:",
            c.seed,
            c.form.name(),
            c.offset_mm,
            c.tilt_deg
        );
        if detail {
            print_detail(&m, &nominal);
        }
        for (k, cand) in cands.iter().enumerate() {
            match (cand.combine)(&m, &nominal) {
                Some(v) => {
                    let e = [v[0] - truth[0], v[1] - truth[1], v[2] - truth[2]];
                    println!("  {:<24} {:+.5} {:+.5} {:+.3}", cand.name, e[0], e[1], e[2]);
                    errs[k].push(e);
                }
                None => println!("  {:<24} not measured", cand.name),
            }
        }
    }
    println!("summary over {} captures (mean abs / max abs):", cs.len());
    for (k, cand) in cands.iter().enumerate() {
        let n = errs[k].len().max(1) as f64;
        let stat = |j: usize| {
            let a: Vec<f64> = errs[k].iter().map(|e| e[j].abs()).collect();
            (
                a.iter().sum::<f64>() / n,
                a.iter().cloned().fold(0.0, f64::max),
            )
        };
        let (p, h, t) = (stat(0), stat(1), stat(2));
        println!(
            "  {:<24} pitch {:.5}/{:.5} mm, height {:.5}/{:.5} mm, taper {:.3}/{:.3} mm/m ({} of {} measured)",
            cand.name,
            p.0,
            p.1,
            h.0,
            h.1,
            t.0,
            t.1,
            errs[k].len(),
            cs.len()
        );
    }
}

/// Every frame's sections: taper error and u, meridian tilt, each wall's slope u, RMS, points;
/// and the taper error of the same section fitted on the twin's exact profiles.
fn print_detail(m: &Measured, nominal: &ThreadNominal) {
    let t = m.truth.taper_mm_per_m;
    for (i, (f, ft)) in m.frames.iter().zip(&m.truth.frames).enumerate() {
        let exact = truth_sections(ft, nominal);
        let fp = f
            .params
            .as_ref()
            .map(|p| (p.taper_mm_per_m - t, p.u_taper_mm_per_m));
        println!("    frame {i} taper {fp:?}");
        for s in &f.sections {
            let ex = exact
                .iter()
                .find(|e| e.faces == s.faces)
                .map(|e| e.taper_mm_per_m - t);
            println!(
                "      section {:?} dt {:+.3} u {:.3} tilt {:+.4} dh {:+.5} u_slope {:.2e}/{:.2e} rms {:.1}/{:.1} um pts {}/{} len {:.2}/{:.2} exact_dt {}",
                s.faces,
                s.taper_mm_per_m - t,
                s.u_taper_mm_per_m,
                s.meridian_tilt_deg,
                s.thread_height_mm - m.truth.thread_height_mm,
                s.walls[0].u_slope,
                s.walls[1].u_slope,
                s.walls[0].rms_um,
                s.walls[1].rms_um,
                s.walls[0].points_used,
                s.walls[1].points_used,
                s.walls[0].length_mm,
                s.walls[1].length_mm,
                ex.map_or("-".into(), |e| format!("{e:+.3}")),
            );
        }
    }
}

/// Per-frame taper scatter under each rendering variant: SD and mean absolute taper error of
/// the sections and of the frames (sections combined as the pipeline does), and the combined
/// capture error; `exact` fits the twin's exact profiles.
fn diag() {
    let cs = cases(4);
    let variants: [(&str, SimOptions); 5] = [
        ("default", SimOptions::default()),
        (
            "no speckle",
            SimOptions {
                speckle_contrast: 0.0,
                ..SimOptions::default()
            },
        ),
        (
            "no noise",
            SimOptions {
                noise_dn: 0.0,
                shot_noise: false,
                ..SimOptions::default()
            },
        ),
        ("no speckle, no noise", SimOptions::noise_free(0)),
        (
            "no speckle/noise/blur",
            SimOptions {
                blur_sigma_px: Some(0.0),
                ..SimOptions::noise_free(0)
            },
        ),
    ];
    println!(
        "taper errors mm/m over {} captures x {FRAMES} frames",
        cs.len()
    );
    println!(
        "{:<24} {:>9} {:>9} {:>9} {:>9} {:>11}",
        "variant", "sect SD", "sect MAE", "frame SD", "frame MAE", "sect A-B SD"
    );
    let mut exact_done = false;
    for (name, opts) in variants {
        let (mut sect, mut frame, mut diff, mut exact) = (vec![], vec![], vec![], vec![]);
        for c in &cs {
            let m = render(c, opts);
            let nominal = ThreadNominal::from_spec(c.form.spec());
            let t = m.truth.taper_mm_per_m;
            for (f, ft) in m.frames.iter().zip(&m.truth.frames) {
                let e: Vec<f64> = f.sections.iter().map(|s| s.taper_mm_per_m - t).collect();
                if e.len() == 2 {
                    diff.push(e[0] - e[1]);
                }
                sect.extend(&e);
                if let Some(p) = &f.params {
                    frame.push(p.taper_mm_per_m - t);
                }
                if !exact_done {
                    let ex = truth_sections(ft, &nominal);
                    let refs: Vec<&SectionParams> = ex.iter().collect();
                    if let Some(p) = combine_sections(&refs, &nominal) {
                        exact.push(p.taper_mm_per_m - t);
                    }
                }
            }
        }
        if !exact_done {
            println!(
                "{:<24} {:>9} {:>9} {:>9.3} {:>9.3}",
                "exact profiles",
                "",
                "",
                sd(&exact),
                mae(&exact)
            );
            exact_done = true;
        }
        println!(
            "{name:<24} {:>9.3} {:>9.3} {:>9.3} {:>9.3} {:>11.3}",
            sd(&sect),
            mae(&sect),
            sd(&frame),
            mae(&frame),
            sd(&diff)
        );
    }
}

fn sd(v: &[f64]) -> f64 {
    if v.len() < 2 {
        return 0.0;
    }
    let n = v.len() as f64;
    let m = v.iter().sum::<f64>() / n;
    (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / (n - 1.0)).sqrt()
}

fn mae(v: &[f64]) -> f64 {
    v.iter().map(|x| x.abs()).sum::<f64>() / v.len().max(1) as f64
}

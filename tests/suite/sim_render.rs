//! Rendered reference frames: eight laser profiles (four faces per sensor half), every true
//! centreline on an intensity maximum across its line, determinism, laser-off frames.

use std::collections::HashMap;
use std::sync::OnceLock;
use threadgauge::base::rig::Rig;
use threadgauge::base::View;
use threadgauge::capture::FrameTruth;
use threadgauge::sim::{SimOptions, Simulator};
use threadgauge::thread::spec::{InternalThread, PipeSize, ThreadErrors, ThreadForm};

const W: usize = 1440;
const H: usize = 1080;

fn reference_rig() -> Rig {
    let path = concat!(env!("CARGO_MANIFEST_DIR"), "/hw/rigs/reference.toml");
    threadgauge::optics::load_rig(std::path::Path::new(path))
        .unwrap_or_else(|e| panic!("reference rig hw/rigs/reference.toml missing or bad: {e}"))
}

fn simulator(opts: SimOptions) -> Simulator {
    let thread = InternalThread::new(
        ThreadForm::Api10Rd,
        PipeSize::Tubing2_7_8,
        ThreadErrors::default(),
    )
    .expect("nominal thread");
    Simulator::new(&reference_rig(), thread, opts).expect("simulator")
}

/// One noise-free, speckle-free render of the reference frame (signal before quantisation).
fn clean() -> &'static (Vec<f32>, FrameTruth) {
    static F: OnceLock<(Vec<f32>, FrameTruth)> = OnceLock::new();
    F.get_or_init(|| simulator(SimOptions::noise_free(1)).render_signal(0, true))
}

#[test]
fn reference_frame_shows_eight_laser_profiles() {
    let (img, truth) = clean();
    let sim = simulator(SimOptions::noise_free(1));
    let probe = sim.probe();
    // Region of every pixel: (view, face) it looks through.
    let peak = img.iter().cloned().fold(0f32, f32::max);
    assert!(peak > 100.0, "laser peak only {peak} DN");
    // Above the brightest ambient wall (3.5 % of full scale), below the dimmest lit flank.
    let thr = 0.12 * peak;
    let region = |x: usize, y: usize| -> Option<(View, u8)> {
        let pr = probe.cast(x as f64, y as f64, true)?;
        Some((pr.view, pr.face?))
    };
    // Connected bright components (8-connected) inside each (view, face) region.
    let mut label = vec![0u32; W * H];
    let mut comps: HashMap<(View, u8), Vec<usize>> = HashMap::new();
    let mut next = 0u32;
    for start in 0..W * H {
        if img[start] < thr || label[start] != 0 {
            continue;
        }
        let Some(reg) = region(start % W, start / W) else {
            continue;
        };
        next += 1;
        let mut stack = vec![start];
        label[start] = next;
        let mut area = 0usize;
        while let Some(i) = stack.pop() {
            area += 1;
            let (x, y) = ((i % W) as i64, (i / W) as i64);
            for dy in -1..=1 {
                for dx in -1..=1 {
                    let (nx, ny) = (x + dx, y + dy);
                    if nx < 0 || ny < 0 || nx >= W as i64 || ny >= H as i64 {
                        continue;
                    }
                    let j = ny as usize * W + nx as usize;
                    if label[j] == 0
                        && img[j] >= thr
                        && region(nx as usize, ny as usize) == Some(reg)
                    {
                        label[j] = next;
                        stack.push(j);
                    }
                }
            }
        }
        comps.entry(reg).or_default().push(area);
    }
    let mut profiles = 0;
    for view in [View::Right, View::Left] {
        for face in 0..4u8 {
            let big: Vec<usize> = comps
                .get(&(view, face))
                .map(|v| v.iter().copied().filter(|&a| a >= 50).collect())
                .unwrap_or_default();
            assert_eq!(
                big.len(),
                1,
                "{view:?} face {face}: bright components {:?}",
                comps.get(&(view, face))
            );
            profiles += 1;
            // The truth lists this profile too.
            assert!(truth
                .centrelines
                .iter()
                .any(|c| c.view == view && c.face == face));
        }
    }
    assert_eq!(profiles, 8);
}

/// The laser light alone: the clean frame minus the same frame with the laser off.
fn laser_only() -> &'static Vec<f32> {
    static F: OnceLock<Vec<f32>> = OnceLock::new();
    F.get_or_init(|| {
        let off = simulator(SimOptions::noise_free(1))
            .render_signal(0, false)
            .0;
        clean().0.iter().zip(&off).map(|(a, b)| a - b).collect()
    })
}

#[test]
fn true_centrelines_lie_on_intensity_maxima_across_the_line() {
    let (_, truth) = clean();
    let img = laser_only();
    let mut offsets = Vec::new();
    for c in &truth.centrelines {
        let pts = &c.points_px;
        for k in (3..pts.len().saturating_sub(3)).step_by(7) {
            let (a, b) = (pts[k - 3], pts[k + 3]);
            let (tu, tv) = (b[0] - a[0], b[1] - a[1]);
            let n = (tu * tu + tv * tv).sqrt();
            if n < 0.5 {
                continue;
            }
            let (tu, tv) = (tu / n, tv / n);
            let (nu, nv) = (-tv, tu);
            let [u, v] = pts[k];
            if u < 6.0 || v < 6.0 || u > (W - 7) as f64 || v > (H - 7) as f64 {
                continue;
            }
            // Pixels in a short strip across the line: (signed distance across, intensity).
            let mut prof: Vec<(f64, f64)> = Vec::new();
            for y in (v.round() as i64 - 5)..=(v.round() as i64 + 5) {
                for x in (u.round() as i64 - 5)..=(u.round() as i64 + 5) {
                    let (du, dv) = (x as f64 - u, y as f64 - v);
                    let (s, t) = (du * nu + dv * nv, du * tu + dv * tv);
                    if t.abs() <= 0.6 && s.abs() <= 4.0 {
                        prof.push((s, img[y as usize * W + x as usize] as f64));
                    }
                }
            }
            let peak = prof.iter().map(|p| p.1).fold(0.0, f64::max);
            if peak < 30.0 {
                continue; // end of a profile
            }
            // The line's maximum across: Gaussian fit (parabola on log intensity) to the
            // pixels above a fifth of the local peak.
            let (mut sw, mut s1, mut s2, mut s3, mut s4) = (0.0, 0.0, 0.0, 0.0, 0.0);
            let (mut l0, mut l1, mut l2) = (0.0, 0.0, 0.0);
            for &(s, i) in &prof {
                if i < 0.2 * peak {
                    continue;
                }
                let wgt = i * i;
                let li = i.ln();
                sw += wgt;
                s1 += wgt * s;
                s2 += wgt * s * s;
                s3 += wgt * s * s * s;
                s4 += wgt * s * s * s * s;
                l0 += wgt * li;
                l1 += wgt * li * s;
                l2 += wgt * li * s * s;
            }
            let m = nalgebra::Matrix3::new(sw, s1, s2, s1, s2, s3, s2, s3, s4);
            let Some(sol) = m.lu().solve(&nalgebra::Vector3::new(l0, l1, l2)) else {
                continue;
            };
            if sol[2] >= 0.0 {
                continue;
            }
            offsets.push(-sol[1] / (2.0 * sol[2]));
        }
    }
    assert!(offsets.len() > 500, "only {} checked points", offsets.len());
    let mut abs: Vec<f64> = offsets.iter().map(|o| o.abs()).collect();
    abs.sort_by(f64::total_cmp);
    let median = abs[abs.len() / 2];
    let p95 = abs[abs.len() * 95 / 100];
    let bias = offsets.iter().sum::<f64>() / offsets.len() as f64;
    eprintln!(
        "{} points: |offset| median {median:.4} px, 95% {p95:.4} px, max {:.4} px, bias {bias:.4} px",
        offsets.len(),
        abs[abs.len() - 1]
    );
    assert!(median < 0.03, "median offset {median}");
    assert!(p95 < 0.1, "95th percentile offset {p95}");
}

#[test]
fn rendering_is_deterministic_per_seed_and_laser_off_has_no_lines() {
    // A small, fast variant: coarse supersampling is enough to compare frames.
    let opts = SimOptions {
        seed: 5,
        supersample: 1,
        ..SimOptions::default()
    };
    let sim = simulator(opts);
    let (a, ta) = sim.render_frame(0, true);
    let (b, tb) = sim.render_frame(0, true);
    assert_eq!(a, b, "same seed and frame must give the same image");
    assert_eq!(ta, tb);
    let other = simulator(SimOptions { seed: 6, ..opts })
        .render_frame(0, true)
        .0;
    assert_ne!(a, other, "another seed must change noise and speckle");
    let (off, toff) = sim.render_frame(0, false);
    let max_off = off.to_f32().into_iter().fold(0f32, f32::max);
    let max_on = a.to_f32().into_iter().fold(0f32, f32::max);
    assert!(
        max_on > 150.0 && max_off < 60.0,
        "laser on max {max_on}, off max {max_off}"
    );
    assert!(toff.centrelines.is_empty());
    assert_eq!(toff.sections.len(), 4);
}

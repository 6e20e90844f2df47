//! Calibration targets in the twin: checkerboard and dot-grid images rendered at given poses
//! through the probe's own pixel ray casting (`optics::Probe::cast`, without the prism, as the
//! paper calibrates the stereo pair with the target in front of the mirror adapter), with
//! supersampling (local affine footprint of each pixel on the target), Gaussian blur and
//! sensor noise, deterministic per seed; and whole calibration captures on disk.

use crate::base::rig::Rig;
use crate::base::RigidTransform;
use crate::base::{FrameImage, LaserState};
use crate::calib::target::Target;
use crate::capture::{CameraInfo, CaptureError, CaptureWriter, FrameRecord, Manifest};
use crate::optics::Probe;
use nalgebra::{Point3, Rotation3, Vector3};
use rand::SeedableRng;
use rand_distr::{Distribution, Normal};
use serde::{Deserialize, Serialize};
use std::path::Path;

/// Rendering settings.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct TargetRenderOptions {
    /// Sub-samples per pixel along each axis.
    pub supersample: u32,
    /// Gaussian blur (lens + pixel) sigma, pixels.
    pub blur_sigma_px: f64,
    /// Sensor noise, 1-sigma, DN.
    pub noise_dn: f64,
    /// Grey level of the target's dark parts, DN.
    pub dark_dn: f64,
    /// Grey level of the target's light parts, DN.
    pub light_dn: f64,
    /// Grey level where the pixel sees past the target, DN.
    pub background_dn: f64,
}

impl Default for TargetRenderOptions {
    fn default() -> Self {
        Self {
            supersample: 4,
            blur_sigma_px: 0.7,
            noise_dn: 1.0,
            dark_dn: 30.0,
            light_dn: 210.0,
            background_dn: 80.0,
        }
    }
}

/// The probe's pixel rays (pixel centres, cast without the prism), computed once per rig.
#[derive(Debug, Clone)]
pub struct RayField {
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    rays: Vec<Option<([f64; 3], [f64; 3])>>,
}

impl RayField {
    /// Casts every pixel centre of the probe's sensor.
    pub fn new(probe: &Probe) -> RayField {
        let (w, h) = (probe.width_px as usize, probe.height_px as usize);
        let mut rays = Vec::with_capacity(w * h);
        for v in 0..h {
            for u in 0..w {
                rays.push(probe.cast(u as f64, v as f64, false).map(|r| {
                    (
                        [r.ray.origin.x, r.ray.origin.y, r.ray.origin.z],
                        [r.ray.dir.x, r.ray.dir.y, r.ray.dir.z],
                    )
                }));
            }
        }
        RayField {
            width: w,
            height: h,
            rays,
        }
    }
}

/// Reflectance (0 dark .. 1 light) of the target at target-frame point (x, y) mm; `None` off
/// the target's substrate.
fn reflectance(target: &Target, x: f64, y: f64) -> Option<f64> {
    match target {
        Target::Checkerboard(c) => {
            let s = c.square_mm;
            let (xmax, ymax) = (f64::from(c.cols) * s, f64::from(c.rows) * s);
            if x < -2.0 * s || y < -2.0 * s || x > xmax + s || y > ymax + s {
                return None;
            }
            if x < -s || y < -s || x >= xmax || y >= ymax {
                return Some(1.0);
            }
            // The square diagonally outside corner 0 is dark.
            let (i, j) = ((x / s).floor() as i64, (y / s).floor() as i64);
            Some(if (i + j).rem_euclid(2) == 0 { 0.0 } else { 1.0 })
        }
        Target::Dots(d) => {
            let p = d.pitch_mm;
            let (xmax, ymax) = (f64::from(d.cols - 1) * p, f64::from(d.rows - 1) * p);
            if x < -p || y < -p || x > xmax + p || y > ymax + p {
                return None;
            }
            let (i, j) = ((x / p).round(), (y / p).round());
            let inside = i >= 0.0
                && j >= 0.0
                && i <= f64::from(d.cols - 1)
                && j <= f64::from(d.rows - 1)
                && (x - i * p).hypot(y - j * p) <= d.dot_diameter_mm / 2.0;
            Some(if inside { 0.0 } else { 1.0 })
        }
    }
}

/// Renders the target at pose `probe_from_target` (target frame: X, Y on the target, Z = 0,
/// Z pointing away from the camera) as an 8-bit frame; deterministic for a given `seed`.
pub fn render_target(
    field: &RayField,
    target: &Target,
    probe_from_target: &RigidTransform,
    opts: &TargetRenderOptions,
    seed: u64,
) -> FrameImage {
    let (w, h) = (field.width, field.height);
    let r = probe_from_target.r();
    let t = probe_from_target.t();
    let n = r.column(2).into_owned();
    let rt = r.transpose();
    // Target coordinates of every pixel centre.
    let xy: Vec<Option<[f64; 2]>> = field
        .rays
        .iter()
        .map(|ray| {
            let (o, d) = ray.as_ref()?;
            let (o, d) = (Vector3::from(*o), Vector3::from(*d));
            let den = n.dot(&d);
            if den.abs() < 1e-12 {
                return None;
            }
            let s = n.dot(&(t - o)) / den;
            if s <= 0.0 {
                return None;
            }
            let q = rt * (o + d * s - t);
            Some([q.x, q.y])
        })
        .collect();
    let ss = opts.supersample.max(1) as usize;
    let mut img = vec![0f64; w * h];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let Some(c) = xy[i] else {
                img[i] = if field.rays[i].is_some() {
                    opts.background_dn
                } else {
                    0.0
                };
                continue;
            };
            // Local affine footprint from neighbouring pixel centres.
            let diff = |a: Option<[f64; 2]>, b: Option<[f64; 2]>, k: f64| -> Option<[f64; 2]> {
                let (a, b) = (a?, b?);
                Some([(a[0] - b[0]) / k, (a[1] - b[1]) / k])
            };
            let get = |uu: isize, vv: isize| -> Option<[f64; 2]> {
                if uu < 0 || vv < 0 || uu >= w as isize || vv >= h as isize {
                    return None;
                }
                xy[vv as usize * w + uu as usize]
            };
            let (ui, vi) = (u as isize, v as isize);
            let ju = diff(get(ui + 1, vi), get(ui - 1, vi), 2.0)
                .or_else(|| diff(get(ui + 1, vi), Some(c), 1.0))
                .or_else(|| diff(Some(c), get(ui - 1, vi), 1.0))
                .unwrap_or([0.0, 0.0]);
            let jv = diff(get(ui, vi + 1), get(ui, vi - 1), 2.0)
                .or_else(|| diff(get(ui, vi + 1), Some(c), 1.0))
                .or_else(|| diff(Some(c), get(ui, vi - 1), 1.0))
                .unwrap_or([0.0, 0.0]);
            let mut acc = 0.0;
            for a in 0..ss {
                for b in 0..ss {
                    // Rotated grid (n-rooks): every one of the ss^2 sub-samples has its own
                    // column and row offset, so an edge near the pixel axes is located to
                    // 1/ss^2 px instead of 1/ss px (a square grid aliases such edges by up
                    // to 1/(2 ss) px, a bias the corner detector then inherits).
                    let du = ((a * ss + b) as f64 + 0.5) / (ss * ss) as f64 - 0.5;
                    let dv = ((b * ss + a) as f64 + 0.5) / (ss * ss) as f64 - 0.5;
                    let x = c[0] + ju[0] * du + jv[0] * dv;
                    let y = c[1] + ju[1] * du + jv[1] * dv;
                    acc += match reflectance(target, x, y) {
                        Some(rf) => opts.dark_dn + (opts.light_dn - opts.dark_dn) * rf,
                        None => opts.background_dn,
                    };
                }
            }
            img[i] = acc / (ss * ss) as f64;
        }
    }
    let grey = crate::calib::detect::GreyImage::new(w, h, img.iter().map(|v| *v as f32).collect());
    let blurred = grey.gaussian(opts.blur_sigma_px);
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let noise = Normal::new(0.0, opts.noise_dn.max(1e-12)).ok();
    let px: Vec<u8> = blurred
        .data
        .iter()
        .map(|v| {
            let e = match (&noise, opts.noise_dn > 0.0) {
                (Some(nd), true) => nd.sample(&mut rng),
                _ => 0.0,
            };
            (f64::from(*v) + e).round().clamp(0.0, 255.0) as u8
        })
        .collect();
    match image::GrayImage::from_raw(w as u32, h as u32, px) {
        Some(g) => FrameImage::Mono8(g),
        None => FrameImage::Mono8(image::GrayImage::new(w as u32, h as u32)),
    }
}

/// Where both virtual cameras' central rays pass closest (probe frame), and the distance to it.
pub fn convergence_point(probe: &Probe) -> (Point3<f64>, f64) {
    let (w, h) = (f64::from(probe.width_px), f64::from(probe.height_px));
    let rays: Vec<_> = [w * 0.25, w * 0.75]
        .iter()
        .filter_map(|u| probe.cast(*u, (h - 1.0) / 2.0, false))
        .collect();
    if rays.len() < 2 {
        return (Point3::new(0.0, 0.0, 150.0), 150.0);
    }
    let (a, b) = (rays[0].ray, rays[1].ray);
    let w0 = a.origin - b.origin;
    let (aa, bb, cc) = (a.dir.dot(&a.dir), a.dir.dot(&b.dir), b.dir.dot(&b.dir));
    let (dd, ee) = (a.dir.dot(&w0), b.dir.dot(&w0));
    let den = aa * cc - bb * bb;
    let s = (bb * ee - cc * dd) / den;
    let u = (aa * ee - bb * dd) / den;
    let p = Point3::from((a.at(s).coords + b.at(u).coords) * 0.5);
    (p, (p - probe.left.centre()).norm())
}

/// The camera record of a twin target capture (8-bit, the probe's sensor).
pub fn sim_camera_info(probe: &Probe) -> CameraInfo {
    CameraInfo {
        id: "sim".into(),
        width_px: probe.width_px,
        height_px: probe.height_px,
        bit_depth: 8,
        exposure_us: 1000.0,
        gain_db: 0.0,
    }
}

/// `n` varied target poses (position across the common field, tilts 28-45 deg, depth
/// +-12 %), deterministic per seed, for a target centred on its grid.
pub fn calibration_poses(
    probe: &Probe,
    target: &Target,
    n: usize,
    seed: u64,
) -> Vec<RigidTransform> {
    poses_with_tilt(probe, target, n, seed, [28.0, 45.0])
}

/// Like [`calibration_poses`] with the tilt range [min, max] in degrees (verification views
/// of a dot target are usually near fronto-parallel).
pub fn poses_with_tilt(
    probe: &Probe,
    target: &Target,
    n: usize,
    seed: u64,
    tilt_deg: [f64; 2],
) -> Vec<RigidTransform> {
    use rand::Rng;
    let (c, dist) = convergence_point(probe);
    let (cols, rows) = target.grid();
    let p = target.pitch_mm();
    let centre = Vector3::new(
        f64::from(cols - 1) * p / 2.0,
        f64::from(rows - 1) * p / 2.0,
        0.0,
    );
    let half_w = dist * 0.5 * f64::from(probe.width_px / 2) / probe.intrinsics.fx;
    let half_h = dist * 0.5 * f64::from(probe.height_px) / probe.intrinsics.fy;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    (0..n)
        .map(|k| {
            // Alternate tilt directions so every view adds a different perspective.
            let ang = std::f64::consts::TAU * (k as f64 + rng.gen::<f64>() * 0.3) / n as f64;
            let tilt = (tilt_deg[0] + (tilt_deg[1] - tilt_deg[0]) * rng.gen::<f64>()).to_radians();
            let axis = Vector3::new(ang.cos(), ang.sin(), 0.0);
            let spin = (rng.gen::<f64>() - 0.5) * 30f64.to_radians();
            let rot = Rotation3::from_axis_angle(&nalgebra::Unit::new_normalize(axis), tilt)
                * Rotation3::from_axis_angle(&Vector3::z_axis(), spin);
            let off = Vector3::new(
                (rng.gen::<f64>() - 0.5) * 0.5 * half_w,
                (rng.gen::<f64>() - 0.5) * 0.6 * half_h,
                (rng.gen::<f64>() - 0.5) * 0.24 * dist,
            );
            let r = rot.into_inner();
            let t = c.coords + off - r * centre;
            RigidTransform::from_parts(&r, &t)
        })
        .collect()
}

/// Truth of a rendered target capture (`target_truth.json`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TargetTruth {
    /// Probe-from-target pose of every frame, in manifest order.
    pub probe_from_target: Vec<RigidTransform>,
    /// Rendering settings.
    pub options: TargetRenderOptions,
    /// Seed of frame 0 (frame k uses seed + k).
    pub seed: u64,
}

/// Renders a whole calibration capture into `out`: frames, a manifest recording the rig and
/// the target TOML (so `calib solve` needs no --target), `calib.json` (the true calibration)
/// and `target_truth.json` (the true poses). Never overwrites an existing capture.
pub fn render_target_capture(
    rig: &Rig,
    target: &Target,
    poses: &[RigidTransform],
    opts: &TargetRenderOptions,
    seed: u64,
    out: &Path,
) -> Result<Manifest, CaptureError> {
    let probe = Probe::new(rig);
    let field = RayField::new(&probe);
    let manifest = Manifest {
        rig: Some(rig.clone()),
        target: Some(target.to_toml()),
        ..Manifest::new("simulate", sim_camera_info(&probe))
    };
    let mut w = CaptureWriter::create(out, manifest)?;
    for (k, pose) in poses.iter().enumerate() {
        let img = render_target(&field, target, pose, opts, seed + k as u64);
        w.add_frame(
            &img,
            FrameRecord {
                seq: k as u64,
                file: String::new(),
                timestamp_us: k as u64 * 100_000,
                device_timestamp_ns: None,
                exposure_us: 1000.0,
                laser: LaserState::Off,
                probe_rotation_deg: None,
                stage: None,
            },
        )?;
    }
    w.write_json("calib.json", &crate::optics::true_calibration(rig))?;
    w.write_json(
        "target_truth.json",
        &TargetTruth {
            probe_from_target: poses.to_vec(),
            options: *opts,
            seed,
        },
    )?;
    w.finish()
}

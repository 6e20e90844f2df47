//! Regions of interest: one per (virtual camera, prism face), computed once from the
//! calibration alone. Each pixel's ray is cast against the four face planes (the prism is the
//! convex pyramid they bound, seen from the mirror side), so a pixel belongs to the face its
//! ray enters through; optionally the region is narrowed to the band where the face's laser
//! plane meets the wall at a plausible radius.

use crate::base::View;
use crate::base::{Calibration, Intrinsics};
use nalgebra::{Matrix3, Vector3};

/// One region: a rectangle in full-sensor pixels and a mask over it (non-zero = search here).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct FaceRegion {
    /// Left column.
    pub x: usize,
    /// Top row.
    pub y: usize,
    /// Width, pixels.
    pub width: usize,
    /// Height, pixels.
    pub height: usize,
    /// Row-major mask over the rectangle.
    pub mask: Vec<u8>,
    /// Pixels in the mask.
    pub area_px: usize,
}

/// The eight regions of a calibrated probe.
#[derive(Debug, Clone)]
pub struct FaceRegions {
    /// Regions indexed [view (0 = left, 1 = right)][face].
    pub regions: [[FaceRegion; 4]; 2],
    /// Laser plane normal of each face in the probe frame (plane through the probe axis).
    pub laser_normals: [Vector3<f64>; 4],
    /// Azimuth of each face's laser half-plane about the probe axis, radians.
    pub azimuth_rad: [f64; 4],
}

/// Index of a view in [`FaceRegions::regions`].
pub fn view_index(view: View) -> usize {
    match view {
        View::Left => 0,
        View::Right => 1,
    }
}

/// Face geometry of a calibration, shared by the region builder and the pipeline.
#[derive(Debug, Clone)]
pub struct FaceGeometry {
    /// Unit normals of the face planes in the left frame.
    pub normals: [Vector3<f64>; 4],
    /// Plane offsets (n . x = d).
    pub d: [f64; 4],
    /// Probe-from-left rotation.
    pub probe_r: Matrix3<f64>,
    /// Probe-from-left translation.
    pub probe_t: Vector3<f64>,
}

impl FaceGeometry {
    /// From a calibration.
    pub fn new(calib: &Calibration) -> FaceGeometry {
        let normals = calib
            .prism_faces
            .map(|p| Vector3::from(p.normal).normalize());
        FaceGeometry {
            normals,
            d: calib.prism_faces.map(|p| p.d),
            probe_r: calib.probe_from_left.r(),
            probe_t: calib.probe_from_left.t(),
        }
    }

    /// The face a ray (left frame) enters the prism through, and where: the entry into the
    /// intersection of the four half-spaces is the largest entry parameter.
    pub fn face_of_ray(&self, o: &Vector3<f64>, dir: &Vector3<f64>) -> Option<(u8, f64)> {
        let mut best: Option<(u8, f64)> = None;
        for k in 0..4 {
            let n = &self.normals[k];
            let side = n.dot(o) - self.d[k];
            let nd = n.dot(dir);
            // The camera is on the mirror side; the ray must cross towards the prism.
            if side == 0.0 || nd == 0.0 || (side > 0.0) == (nd > 0.0) {
                return None;
            }
            let t = -side / nd;
            if best.is_none_or(|(_, bt)| t > bt) {
                best = Some((k as u8, t));
            }
        }
        best
    }

    /// Laser plane normal (probe frame) of a face: the plane through the probe axis that
    /// contains the face normal (the design puts each face normal in its fan plane).
    pub fn laser_normal(&self, face: u8) -> (Vector3<f64>, f64) {
        let n = self.probe_r * self.normals[face as usize];
        let az = n.y.atan2(n.x);
        // The lit wall lies opposite the direction the reflected view looks: the azimuth of the
        // half-plane is that of the outward face normal projected on the XY plane, or its
        // opposite; the pipeline resolves the sign from the data.
        (Vector3::new(-az.sin(), az.cos(), 0.0), az)
    }
}

impl FaceRegions {
    /// Builds the regions; `radius_band_mm` narrows each to where the face's laser plane meets
    /// radii in that range (None = whole face).
    pub fn new(calib: &Calibration, radius_band_mm: Option<(f64, f64)>) -> FaceRegions {
        let geo = FaceGeometry::new(calib);
        let [w, h] = calib.image_size;
        let (w, h) = (w as usize, h as usize);
        let r = calib.right_from_left.r();
        let t = calib.right_from_left.t();
        let rt = r.transpose();
        let c_right = -(rt * t);
        let mut laser_normals = [Vector3::zeros(); 4];
        let mut azimuth = [0.0; 4];
        for k in 0..4u8 {
            let (n, az) = geo.laser_normal(k);
            laser_normals[k as usize] = n;
            azimuth[k as usize] = az;
        }
        let mut regions: [[FaceRegion; 4]; 2] = Default::default();
        for (vi, cam) in [(0usize, &calib.left), (1usize, &calib.right)] {
            let [c0, c1] = cam.columns;
            // Columns outside the sensor or reversed give an empty region, never a panic
            // (`Calibration::validate` refuses them in a file).
            let (c0, c1) = ((c0 as usize).min(w), (c1 as usize).min(w));
            let c1 = c1.max(c0);
            let labels = label_half(
                &geo,
                &cam.intrinsics,
                vi,
                &rt,
                &c_right,
                c0,
                c1,
                h,
                |k, o, dir| {
                    match radius_band_mm {
                        None => true,
                        Some((lo, hi)) => {
                            let k = k as usize;
                            let n = geo.normals[k];
                            let tt = (geo.d[k] - n.dot(o)) / n.dot(dir);
                            let hit = o + dir * tt;
                            let refl = dir - n * (2.0 * n.dot(dir));
                            // To the probe frame.
                            let p = geo.probe_r * hit + geo.probe_t;
                            let q = geo.probe_r * refl;
                            let ln = laser_normals[k];
                            let den = ln.dot(&q);
                            if den.abs() < 1e-12 {
                                return false;
                            }
                            let s = -ln.dot(&p) / den;
                            if s <= 0.0 {
                                return false;
                            }
                            let x = p + q * s;
                            let rad = (x.x * x.x + x.y * x.y).sqrt();
                            rad >= lo && rad <= hi
                        }
                    }
                },
            );
            for (k, reg) in regions[vi].iter_mut().enumerate() {
                *reg = region_of(&labels, c1 - c0, h, c0, k as u8 + 1);
            }
        }
        FaceRegions {
            regions,
            laser_normals,
            azimuth_rad: azimuth,
        }
    }

    /// The region of one view and face.
    pub fn get(&self, view: View, face: u8) -> &FaceRegion {
        &self.regions[view_index(view)][face as usize % 4]
    }
}

/// Labels the pixels of one sensor half with face + 1 (0 = no face or outside the band).
#[allow(clippy::too_many_arguments)]
fn label_half(
    geo: &FaceGeometry,
    intr: &Intrinsics,
    view: usize,
    rt: &Matrix3<f64>,
    c_right: &Vector3<f64>,
    c0: usize,
    c1: usize,
    h: usize,
    keep: impl Fn(u8, &Vector3<f64>, &Vector3<f64>) -> bool + Sync + Send,
) -> Vec<u8> {
    let wh = c1.saturating_sub(c0);
    let mut labels = vec![0u8; wh * h];
    let origin = if view == 0 {
        Vector3::zeros()
    } else {
        *c_right
    };
    let rows_per = h.div_ceil(2).max(1);
    let fill = |chunk_i: usize, chunk: &mut [u8]| {
        // Rays on a 2-pixel grid (cells of 2x2 pixels share a label): face edges are
        // eroded afterwards, so this costs nothing in the regions.
        let rows = chunk.len() / wh.max(1);
        for vr in (0..rows).step_by(2) {
            for ur in (0..wh).step_by(2) {
                let v = chunk_i * rows_per + vr;
                let u = c0 + ur;
                let d = intr.pixel_ray(u as f64 + 0.5, v as f64 + 0.5);
                let dir = if view == 0 { d } else { rt * d };
                let lab = match geo.face_of_ray(&origin, &dir) {
                    Some((k, _)) if keep(k, &origin, &dir) => k + 1,
                    _ => 0,
                };
                for dv in 0..2.min(rows - vr) {
                    for du in 0..2.min(wh - ur) {
                        chunk[(vr + dv) * wh + ur + du] = lab;
                    }
                }
            }
        }
    };
    let chunk_len = rows_per * wh.max(1);
    match crate::base::par::shared() {
        Some(pool) => pool.for_each_chunk_mut(&mut labels, chunk_len, fill),
        None => labels
            .chunks_mut(chunk_len)
            .enumerate()
            .for_each(|(k, c)| fill(k, c)),
    }
    labels
}

/// Bounding rectangle and mask of one label, with the mask eroded by 2 pixels off the face
/// edges (the prism edges blur into both faces).
fn region_of(labels: &[u8], wh: usize, h: usize, c0: usize, label: u8) -> FaceRegion {
    let (mut x0, mut y0, mut x1, mut y1) = (usize::MAX, usize::MAX, 0, 0);
    for v in 0..h {
        for u in 0..wh {
            if labels[v * wh + u] == label {
                x0 = x0.min(u);
                x1 = x1.max(u);
                y0 = y0.min(v);
                y1 = y1.max(v);
            }
        }
    }
    if x0 == usize::MAX {
        return FaceRegion::default();
    }
    let (rw, rh) = (x1 - x0 + 1, y1 - y0 + 1);
    let mut mask = vec![0u8; rw * rh];
    let e = 2isize;
    let mut area = 0;
    for y in 0..rh {
        for x in 0..rw {
            let (gu, gv) = ((x0 + x) as isize, (y0 + y) as isize);
            let mut ok = true;
            'n: for dy in -e..=e {
                for dx in -e..=e {
                    let (qu, qv) = (gu + dx, gv + dy);
                    if qu < 0 || qv < 0 || qu as usize >= wh || qv as usize >= h {
                        continue;
                    }
                    if labels[qv as usize * wh + qu as usize] != label {
                        ok = false;
                        break 'n;
                    }
                }
            }
            if ok {
                mask[y * rw + x] = 1;
                area += 1;
            }
        }
    }
    FaceRegion {
        x: c0 + x0,
        y: y0,
        width: rw,
        height: rh,
        mask,
        area_px: area,
    }
}

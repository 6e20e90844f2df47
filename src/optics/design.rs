//! The paper's optical design parameters (Sec. 3-4, Eq. 8-12), each twice: by the printed closed
//! form and by numerical ray tracing through the same geometry (`Plane`, `VirtualCamera`).
//! Where the printed formula slips, a corrected closed form is given too (docs/optics.md).
//!
//! Sensor corners: the printed r3, r4 (and l3, l4) carry the wrong sign of x; the corrected
//! corners used here are r1 = (0, -Sy/2), r2 = (0, Sy/2), r3 = (Sx/2, Sy/2), r4 = (Sx/2, -Sy/2)
//! on the sensor plane z = -d - f (the printed O_r r'3 = M Oc r3 already uses them).

use super::prism::{apex_z, base_corners};
use super::stereo::VirtualCamera;
use crate::base::rig::Rig;
use crate::base::View;
use crate::base::{Plane, Ray};
use nalgebra::{Point3, Vector3};

/// Structural parameters of one design (mm, degrees).
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct DesignInput {
    /// Inner mirror angle alpha, degrees.
    pub alpha_deg: f64,
    /// Outer mirror angle beta, degrees.
    pub beta_deg: f64,
    /// Pinhole to inner mirror apex d, mm.
    pub d_mm: f64,
    /// Axis to outer mirror L, mm.
    pub l_mm: f64,
    /// Sensor width Sx, mm.
    pub sx_mm: f64,
    /// Sensor height Sy, mm.
    pub sy_mm: f64,
    /// Focal length f, mm.
    pub f_mm: f64,
    /// Prism base side l = 2w, mm.
    pub base_mm: f64,
    /// Prism base height h, mm.
    pub h_mm: f64,
    /// Prism face angle gamma, degrees.
    pub gamma_deg: f64,
    /// Prism rotation theta, degrees.
    pub theta_deg: f64,
    /// Thread cone angle delta (full angle), degrees.
    pub delta_deg: f64,
    /// Thread radius R at the prism apex plane, mm.
    pub r_mm: f64,
}

/// Names accepted by [`DesignInput::set`] (`--set name=value`, `--param`, `--free`).
pub const PARAM_NAMES: [&str; 13] = [
    "alpha", "beta", "d", "L", "Sx", "Sy", "f", "l", "h", "gamma", "theta", "delta", "R",
];

/// Full cone angle of the API 62.5 mm/m taper on diameter, degrees.
pub fn api_taper_delta_deg() -> f64 {
    2.0 * (0.0625f64 / 2.0).atan().to_degrees()
}

impl DesignInput {
    /// The design of a rig file, with the thread radius `r_mm` and cone angle `delta_deg`.
    pub fn from_rig(rig: &Rig, r_mm: f64, delta_deg: f64) -> DesignInput {
        DesignInput {
            alpha_deg: rig.stereo.alpha_deg,
            beta_deg: rig.stereo.beta_deg,
            d_mm: rig.stereo.d_mm,
            l_mm: rig.stereo.l_mm,
            sx_mm: rig.sensor_width_mm(),
            sy_mm: rig.sensor_height_mm(),
            f_mm: rig.camera.focal_length_mm,
            base_mm: rig.prism.base_mm,
            h_mm: rig.prism.height_mm,
            gamma_deg: rig.prism.gamma_deg,
            theta_deg: rig.prism.theta_deg,
            delta_deg,
            r_mm,
        }
    }

    /// The paper's Sec. 3 constants with the Fig. 10 (a) prism (l 40, h 64, gamma 45, theta 0,
    /// delta 4, R 55).
    pub fn paper_sec3() -> DesignInput {
        DesignInput {
            alpha_deg: 45.0,
            beta_deg: 51.0,
            d_mm: 8.0,
            l_mm: 35.0,
            sx_mm: 12.0,
            sy_mm: 12.0,
            f_mm: 24.0,
            base_mm: 40.0,
            h_mm: 64.0,
            gamma_deg: 45.0,
            theta_deg: 0.0,
            delta_deg: 4.0,
            r_mm: 55.0,
        }
    }

    /// Mutable access to a parameter by its paper symbol.
    pub fn param_mut(&mut self, name: &str) -> Option<&mut f64> {
        Some(match name {
            "alpha" => &mut self.alpha_deg,
            "beta" => &mut self.beta_deg,
            "d" => &mut self.d_mm,
            "L" => &mut self.l_mm,
            "Sx" => &mut self.sx_mm,
            "Sy" => &mut self.sy_mm,
            "f" => &mut self.f_mm,
            "l" => &mut self.base_mm,
            "h" => &mut self.h_mm,
            "gamma" => &mut self.gamma_deg,
            "theta" => &mut self.theta_deg,
            "delta" => &mut self.delta_deg,
            "R" => &mut self.r_mm,
            _ => return None,
        })
    }

    /// Value of a parameter by its paper symbol.
    pub fn param(&self, name: &str) -> Option<f64> {
        let mut c = *self;
        c.param_mut(name).map(|v| *v)
    }

    /// Sets a parameter by its paper symbol; errors name the accepted symbols.
    pub fn set(&mut self, name: &str, value: f64) -> Result<(), String> {
        match self.param_mut(name) {
            Some(v) => {
                *v = value;
                Ok(())
            }
            None => Err(format!(
                "unknown design parameter `{name}`: expected one of {}",
                PARAM_NAMES.join(", ")
            )),
        }
    }
}

/// One imaging parameter: printed closed form, corrected closed form (where the print slips)
/// and the ray-traced value.
#[derive(Debug, Clone, PartialEq, serde::Serialize)]
pub struct Quantity {
    /// snake_case key with unit suffix.
    pub key: &'static str,
    /// The paper's symbol.
    pub symbol: &'static str,
    /// Unit.
    pub unit: &'static str,
    /// The printed closed form, `None` where it is undefined for this design.
    pub closed_form: Option<f64>,
    /// The corrected closed form where the printed one slips (else equal to `closed_form`).
    pub corrected: Option<f64>,
    /// Numerical ray tracing through the geometry.
    pub ray_traced: Option<f64>,
}

impl Quantity {
    /// Relative difference |closed - traced| / max(|traced|, 1e-9).
    pub fn rel_diff(a: Option<f64>, b: Option<f64>) -> Option<f64> {
        match (a, b) {
            (Some(a), Some(b)) => Some((a - b).abs() / b.abs().max(1e-9)),
            _ => None,
        }
    }

    /// Whether the printed closed form agrees with the ray trace to `tol` relative.
    pub fn printed_agrees(&self, tol: f64) -> bool {
        matches!(Self::rel_diff(self.closed_form, self.ray_traced), Some(d) if d <= tol)
    }
}

/// Printed formulas known to slip, with the corrected formula (also in docs/optics.md).
pub const PRINTED_SLIPS: [(&str, &str); 9] = [
    ("h_d_mm", "Hd = |2 Sy K / (Sx cos(2a-2b) - 2f sin(2b-2a))| (the printed denominator is negative when the outer-edge rays converge, e.g. Fig. 4)"),
    ("baseline_mm", "Ba = 2 d sin(2b-2a) + 4 L sin^2 b (printed: - 4 L sin^2 b)"),
    ("phi_deg", "Phi = 90 + 2b - 2a (printed 2a + 2b - 90 equals it only at a = 45)"),
    ("inner_mirror_short_mm", "InS = Sy d / f (printed: 4 f d / Sy)"),
    ("inner_mirror_height_mm", "InH = Sx d / (2 f cos a - Sx sin a) (printed: its negative)"),
    ("prism_base_max_mm", "l_max = 2 min(|Hx|, |Hy|) (printed: min(|Hx|, |Hy|), i.e. w_max)"),
    ("mir_vl1_mm", "E1 from the printed vectors: A_theta B_theta = (-2w sin t, 2w cos t, 0) (printed -2w cos t), O_l1 S with (g - z) (printed (z + g) in (a, b, c))"),
    ("mir_vl2_mm", "E2 from the definition: line O_r2 B_theta with plane O_l2 C_theta S, O_r2/O_l2 mirrored by face S-B-C"),
    ("mir_fov_*", "P_i^j from the corrected E_i (the quadratic of Eq. 12 itself holds)"),
];

fn rad(x: f64) -> f64 {
    x.to_radians()
}

/// Forward ray directions (from Oc) of the corrected sensor corners r1..r4 of `view`.
fn corner_dirs(inp: &DesignInput, view: View) -> [Vector3<f64>; 4] {
    let s = match view {
        View::Right => 1.0,
        View::Left => -1.0,
    };
    let (hx, hy, f) = (inp.sx_mm / 2.0, inp.sy_mm / 2.0, inp.f_mm);
    // Sensor point (xs, ys, -d - f) images along Oc - it = (-xs, -ys, f).
    [
        Vector3::new(0.0, hy, f),
        Vector3::new(0.0, -hy, f),
        Vector3::new(-s * hx, -hy, f),
        Vector3::new(-s * hx, hy, f),
    ]
}

struct Traced {
    inner_hit: Point3<f64>,
    outer_hit: Point3<f64>,
    out: Ray,
}

fn trace(cam: &VirtualCamera, dir: &Vector3<f64>) -> Option<Traced> {
    let ray = Ray {
        origin: cam.pinhole,
        dir: dir.normalize(),
    };
    let t1 = cam.inner.intersect(&ray)?;
    let r1 = cam.inner.reflect_ray(&ray, t1);
    let t2 = cam.outer.intersect(&r1)?;
    let r2 = cam.outer.reflect_ray(&r1, t2);
    Some(Traced {
        inner_hit: ray.at(t1),
        outer_hit: r1.at(t2),
        out: r2,
    })
}

/// Midpoint of the closest points of two lines (their intersection when they meet).
fn closest_midpoint(a: &Ray, b: &Ray) -> Option<Point3<f64>> {
    let w0 = a.origin - b.origin;
    let (aa, bb, cc) = (a.dir.dot(&a.dir), a.dir.dot(&b.dir), b.dir.dot(&b.dir));
    let (dd, ee) = (a.dir.dot(&w0), b.dir.dot(&w0));
    let den = aa * cc - bb * bb;
    if den.abs() < 1e-15 {
        return None;
    }
    let s = (bb * ee - cc * dd) / den;
    let t = (aa * ee - bb * dd) / den;
    Some(Point3::from((a.at(s).coords + b.at(t).coords) / 2.0))
}

/// Point where a line reaches the given x (or z) coordinate.
fn at_coord(r: &Ray, axis: usize, value: f64) -> Option<Point3<f64>> {
    (r.dir[axis].abs() > 1e-15).then(|| r.at((value - r.origin[axis]) / r.dir[axis]))
}

/// Least-squares meeting point of back-extended lines (the virtual camera centre).
fn lines_centre(rays: &[Ray]) -> Option<Point3<f64>> {
    let mut a = nalgebra::Matrix3::zeros();
    let mut b = Vector3::zeros();
    for r in rays {
        let d = r.dir.normalize();
        let p = nalgebra::Matrix3::identity() - d * d.transpose();
        a += p;
        b += p * r.origin.coords;
    }
    a.try_inverse().map(|ai| Point3::from(ai * b))
}

/// Intersection parameter k in [0, 1] of E + k v with the thread cone
/// x^2 + y^2 = (tan(delta/2) (t' + z))^2, t' = R / tan(delta/2) - g, found numerically.
fn cone_hit_numeric(
    e: &Point3<f64>,
    v: &Vector3<f64>,
    inp: &DesignInput,
    g: f64,
) -> Option<Point3<f64>> {
    let tk = (rad(inp.delta_deg) / 2.0).tan();
    let tp = inp.r_mm / tk - g;
    let f = |k: f64| {
        let p = e + v * k;
        p.x * p.x + p.y * p.y - (tk * (tp + p.z)).powi(2)
    };
    let n = 400;
    let mut k0 = 0.0;
    let mut f0 = f(k0);
    for i in 1..=n {
        let k1 = i as f64 / n as f64;
        let f1 = f(k1);
        if f0 == 0.0 {
            return Some(e + v * k0);
        }
        if f0.signum() != f1.signum() {
            let (mut lo, mut hi, mut flo) = (k0, k1, f0);
            for _ in 0..200 {
                let mid = 0.5 * (lo + hi);
                let fm = f(mid);
                if fm.signum() == flo.signum() {
                    lo = mid;
                    flo = fm;
                } else {
                    hi = mid;
                }
            }
            return Some(e + v * (0.5 * (lo + hi)));
        }
        k0 = k1;
        f0 = f1;
    }
    None
}

/// The printed quadratic of Eq. 12 for E + k v on the cone; root with k in [0, 1].
fn cone_hit_closed(
    e: &Point3<f64>,
    v: &Vector3<f64>,
    inp: &DesignInput,
    g: f64,
) -> Option<Point3<f64>> {
    let n = Vector3::z();
    let hp = inp.r_mm / (rad(inp.delta_deg) / 2.0).tan();
    let tp = hp - g;
    let q = inp.r_mm.powi(2) / hp.powi(2);
    let (vn, en) = (v.dot(&n), e.coords.dot(&n));
    let a = v.dot(v) - vn * vn - q * vn * vn;
    let b = 2.0 * e.coords.dot(v) - 2.0 * en * vn - 2.0 * q * tp * vn - 2.0 * q * en * vn;
    let c = e.coords.dot(&e.coords) - en * en - q * tp * tp - 2.0 * q * tp * en - q * en * en;
    let disc = b * b - 4.0 * a * c;
    if disc < 0.0 || a.abs() < 1e-15 {
        return None;
    }
    [
        (-b - disc.sqrt()) / (2.0 * a),
        (-b + disc.sqrt()) / (2.0 * a),
    ]
    .into_iter()
    .filter(|k| (-1e-12..=1.0 + 1e-12).contains(k))
    .min_by(|x, y| x.total_cmp(y))
    .map(|k| e + v * k)
}

fn plane_line(p0: &Point3<f64>, normal: &Vector3<f64>, line: &Ray) -> Option<Point3<f64>> {
    let m = Plane::through(p0, *normal);
    let den = m.normal.dot(&line.dir);
    (den.abs() > 1e-15).then(|| line.at((m.d - m.normal.dot(&line.origin.coords)) / den))
}

/// Evaluates every imaging parameter of `inp`.
pub fn evaluate(inp: &DesignInput) -> Vec<Quantity> {
    let (a, b) = (rad(inp.alpha_deg), rad(inp.beta_deg));
    let (d, l, sx, sy, f) = (inp.d_mm, inp.l_mm, inp.sx_mm, inp.sy_mm, inp.f_mm);
    let right = VirtualCamera::new(View::Right, a, b, d, l);
    let left = VirtualCamera::new(View::Left, a, b, d, l);
    let tr: Vec<Option<Traced>> = corner_dirs(inp, View::Right)
        .iter()
        .map(|v| trace(&right, v))
        .collect();
    let tl: Vec<Option<Traced>> = corner_dirs(inp, View::Left)
        .iter()
        .map(|v| trace(&left, v))
        .collect();
    let out = |t: &[Option<Traced>], i: usize| t[i].as_ref().map(|x| x.out);

    // ---- Closed forms of Sec. 3.1 (Eq. 6-8) with s = sin(2b - 2a), c = cos(2a - 2b).
    let s = (2.0 * b - 2.0 * a).sin();
    let c = (2.0 * a - 2.0 * b).cos();
    let s_ab = (2.0 * a - 2.0 * b).sin();
    let k = d * s + 2.0 * l * b.sin().powi(2);
    let oz = -d * c - l * (2.0 * b).sin();
    let f1z = oz + k / (2.0 * b - 2.0 * a).tan();
    let f3z = oz + (sx * s_ab - 2.0 * f * c) * k / (sx * c - 2.0 * f * s);
    let t1 = -((4.0 * f * c - 2.0 * sx * s_ab) * (d * s_ab - l + l * (2.0 * b).cos()))
        / (f * (sx * (4.0 * a - 4.0 * b).cos() + 2.0 * f * (4.0 * a - 4.0 * b).sin()));
    let fm1 = Point3::new(-k + (-f * s) * t1, -sy / 2.0 * t1, oz + (-f * c) * t1);
    let hd = 2.0 * sy * k / (sx * c - 2.0 * f * s);
    let ld = sy * k / (f * s);
    let md = -sy * t1;
    let dof = f3z - f1z;
    let ba_printed = 2.0 * d * s - 4.0 * l * b.sin().powi(2);
    let ba = 2.0 * d * s + 4.0 * l * b.sin().powi(2);
    let phi_printed = inp.alpha_deg * 2.0 + inp.beta_deg * 2.0 - 90.0;
    let phi = 90.0 + 2.0 * inp.beta_deg - 2.0 * inp.alpha_deg;

    // ---- Ray traced counterparts.
    let f1_t = out(&tr, 0)
        .zip(out(&tl, 0))
        .and_then(|(x, y)| closest_midpoint(&x, &y));
    let f3_t = out(&tr, 2)
        .zip(out(&tl, 2))
        .and_then(|(x, y)| closest_midpoint(&x, &y));
    // F_M1: inner-edge line of O_r with outer-edge line of O_l in the XZ plane, on O_r's line.
    let fm1_t = out(&tr, 0).zip(out(&tl, 2)).and_then(|(x, y)| {
        let xz = |r: &Ray| Ray {
            origin: Point3::new(r.origin.x, 0.0, r.origin.z),
            dir: Vector3::new(r.dir.x, 0.0, r.dir.z),
        };
        let m = closest_midpoint(&xz(&x), &xz(&y))?;
        at_coord(&x, 0, m.x)
    });
    let centre = |t: &[Option<Traced>]| -> Option<Point3<f64>> {
        let rays: Option<Vec<Ray>> = t.iter().map(|x| x.as_ref().map(|x| x.out)).collect();
        lines_centre(&rays?)
    };
    let (or_t, ol_t) = (centre(&tr), centre(&tl));
    let axis_r = out(&tr, 0)
        .zip(out(&tr, 1))
        .map(|(x, y)| (x.dir + y.dir).normalize());
    let phi_t = axis_r.zip(or_t.zip(ol_t)).map(|(ax, (o_r, o_l))| {
        ax.dot(&(o_r - o_l).normalize())
            .clamp(-1.0, 1.0)
            .acos()
            .to_degrees()
    });

    // ---- Plane effective sizes (Sec. 3.2, Eq. 9, 10).
    let ins_printed = 4.0 * f * d / sy;
    let ins = sy * d / f;
    let inl = -2.0 * sy * d * a.cos() / (sx * a.sin() - 2.0 * f * a.cos());
    let inh_printed = sx * d / (sx * a.sin() - 2.0 * f * a.cos());
    let inh = sx * d / (2.0 * f * a.cos() - sx * a.sin());
    let bm = b - 2.0 * a;
    let exs = (sy * (d * bm.cos() + l * b.sin()) / (f * bm.cos())).abs();
    let exl = 2.0 * sy * (d * bm.cos() + l * b.sin()) / (sx * bm.sin() + 2.0 * f * bm.cos());
    let exh = (sx * d * bm.cos() + sx * l * b.sin())
        / (sx * bm.sin() * bm.cos() + 2.0 * f * bm.cos().powi(2));
    let sizes = |hit: &dyn Fn(&Traced) -> Point3<f64>| -> Option<[f64; 3]> {
        let p: Option<Vec<Point3<f64>>> = tr.iter().map(|t| t.as_ref().map(hit)).collect();
        let p = p?;
        let m12 = Point3::from((p[0].coords + p[1].coords) / 2.0);
        let m34 = Point3::from((p[2].coords + p[3].coords) / 2.0);
        Some([
            (p[0] - p[1]).norm(),
            (p[2] - p[3]).norm(),
            (m12 - m34).norm(),
        ])
    };
    let in_t = sizes(&|t: &Traced| t.inner_hit);
    let ex_t = sizes(&|t: &Traced| t.outer_hit);

    // ---- Suitable prism base (Sec. 4.1, Eq. 11).
    let h = inp.h_mm;
    let hcl = if h <= fm1.z {
        // Inner edge binds (the print labels this case F_M1z <= h <= F_1z).
        let hx = -k + (2.0 * b - 2.0 * a).tan() * (h + d * c + l * (2.0 * b).sin());
        let hy = sy * (h + d * c + l * (2.0 * b).sin()) / (2.0 * f * c);
        (hx, hy)
    } else {
        let den = sx * s_ab - 2.0 * f * c;
        let hx = -k + (sx * c - 2.0 * f * s) * (h + d * c + l * (2.0 * b).sin()) / den;
        let hy = -sy * (h + d * c + l * (2.0 * b).sin()) / den;
        (hx, hy)
    };
    let h_t = out(&tr, 0).zip(out(&tr, 3)).and_then(|(inner, outer)| {
        let pi = at_coord(&inner, 2, h)?;
        let po = at_coord(&outer, 2, h)?;
        Some(if pi.x.abs() <= po.x.abs() {
            (pi.x, pi.y)
        } else {
            (po.x, po.y)
        })
    });

    // ---- Prism imaging parameters (Sec. 4.2, Eq. 12).
    let prism = prism_params(inp, &right, &left);

    let q =
        |key, symbol, unit, closed: Option<f64>, corrected: Option<f64>, traced: Option<f64>| {
            Quantity {
                key,
                symbol,
                unit,
                closed_form: closed.filter(|x| x.is_finite()),
                corrected: corrected.filter(|x| x.is_finite()),
                ray_traced: traced.filter(|x| x.is_finite()),
            }
        };
    let same = |x: f64| (Some(x), Some(x));
    let mut v = Vec::new();
    let (c0, c1) = same(2.0 * fm1.x.abs());
    v.push(q(
        "fov_m_mm",
        "FovM",
        "mm",
        c0,
        c1,
        fm1_t.map(|p| 2.0 * p.x.abs()),
    ));
    v.push(q(
        "h_d_mm",
        "Hd",
        "mm",
        Some(hd),
        Some(hd.abs()),
        f3_t.and_then(|p| at_coord(&out(&tr, 2)?, 2, p.z))
            .map(|p| 2.0 * p.y.abs()),
    ));
    let (c0, c1) = same(ld);
    v.push(q(
        "l_d_mm",
        "Ld",
        "mm",
        c0,
        c1,
        f1_t.and_then(|p| at_coord(&out(&tr, 0)?, 2, p.z))
            .map(|p| 2.0 * p.y.abs()),
    ));
    let (c0, c1) = same(md);
    v.push(q(
        "m_d_mm",
        "Md",
        "mm",
        c0.map(f64::abs),
        c1.map(f64::abs),
        fm1_t.map(|p| 2.0 * p.y.abs()),
    ));
    let (c0, c1) = same(dof);
    v.push(q(
        "dof_mm",
        "Dof",
        "mm",
        c0,
        c1,
        f1_t.zip(f3_t).map(|(p1, p3)| p3.z - p1.z),
    ));
    v.push(q(
        "baseline_mm",
        "Ba",
        "mm",
        Some(ba_printed),
        Some(ba),
        or_t.zip(ol_t).map(|(x, y)| (x - y).norm()),
    ));
    let (c0, c1) = same(fm1.z.abs());
    v.push(q(
        "object_distance_mm",
        "ObD",
        "mm",
        c0,
        c1,
        fm1_t.map(|p| p.z.abs()),
    ));
    v.push(q(
        "phi_deg",
        "Phi",
        "deg",
        Some(phi_printed),
        Some(phi),
        phi_t,
    ));
    v.push(q(
        "inner_mirror_short_mm",
        "InS",
        "mm",
        Some(ins_printed),
        Some(ins),
        in_t.map(|s| s[0]),
    ));
    let (c0, c1) = same(inl);
    v.push(q(
        "inner_mirror_long_mm",
        "InL",
        "mm",
        c0,
        c1,
        in_t.map(|s| s[1]),
    ));
    v.push(q(
        "inner_mirror_height_mm",
        "InH",
        "mm",
        Some(inh_printed),
        Some(inh),
        in_t.map(|s| s[2]),
    ));
    let (c0, c1) = same(exs);
    v.push(q(
        "outer_mirror_short_mm",
        "ExS",
        "mm",
        c0,
        c1,
        ex_t.map(|s| s[0]),
    ));
    let (c0, c1) = same(exl);
    v.push(q(
        "outer_mirror_long_mm",
        "ExL",
        "mm",
        c0,
        c1,
        ex_t.map(|s| s[1]),
    ));
    let (c0, c1) = same(exh);
    v.push(q(
        "outer_mirror_height_mm",
        "ExH",
        "mm",
        c0,
        c1,
        ex_t.map(|s| s[2]),
    ));
    let (c0, c1) = same(2.0 * hcl.0.abs());
    v.push(q(
        "prism_base_x_mm",
        "2|Hx|",
        "mm",
        c0,
        c1,
        h_t.map(|h| 2.0 * h.0.abs()),
    ));
    let (c0, c1) = same(2.0 * hcl.1.abs());
    v.push(q(
        "prism_base_y_mm",
        "2|Hy|",
        "mm",
        c0,
        c1,
        h_t.map(|h| 2.0 * h.1.abs()),
    ));
    let m = hcl.0.abs().min(hcl.1.abs());
    v.push(q(
        "prism_base_max_mm",
        "min(|Hx|,|Hy|)",
        "mm",
        Some(m),
        Some(2.0 * m),
        h_t.map(|h| 2.0 * h.0.abs().min(h.1.abs())),
    ));
    for (key, symbol, closed, traced) in prism {
        // No separate corrected closed form for Sec. 4.2: the ray-traced definition is the truth.
        v.push(q(key, symbol, "mm", closed, None, traced));
    }
    let o = paper_centre(a, b, d, l);
    v.push(q(
        "virtual_camera_right_center_x_mm",
        "O_r x",
        "mm",
        Some(o.x),
        Some(o.x),
        or_t.map(|p| p.x),
    ));
    v.push(q(
        "virtual_camera_right_center_z_mm",
        "O_r z",
        "mm",
        Some(o.z),
        Some(o.z),
        or_t.map(|p| p.z),
    ));
    v
}

fn paper_centre(a: f64, b: f64, d: f64, l: f64) -> Point3<f64> {
    super::stereo::paper_o_r(a, b, d, l)
}

/// Virtual camera centres [O_r, O_l] of a design, mm.
pub fn virtual_centres(inp: &DesignInput) -> [Point3<f64>; 2] {
    let (a, b) = (rad(inp.alpha_deg), rad(inp.beta_deg));
    [
        VirtualCamera::new(View::Right, a, b, inp.d_mm, inp.l_mm).centre(),
        VirtualCamera::new(View::Left, a, b, inp.d_mm, inp.l_mm).centre(),
    ]
}

type PrismRow = (&'static str, &'static str, Option<f64>, Option<f64>);

/// MirVL1/2, MirFovL1/2, MirFovH1/2: printed closed forms and ray-traced values.
fn prism_params(inp: &DesignInput, right: &VirtualCamera, left: &VirtualCamera) -> Vec<PrismRow> {
    let w = inp.base_mm / 2.0;
    let h = inp.h_mm;
    let (gm, th) = (rad(inp.gamma_deg), rad(inp.theta_deg));
    let g = apex_z(w, h, gm);
    let prism = super::prism::Prism::new(inp.base_mm, h, gm, th);
    let s_pt = Point3::new(0.0, 0.0, g);
    let [ca, cb, cc, _cd] = base_corners(w, h, th);
    let o_r = right.centre();
    let o_l = left.centre();
    // Ray traced (by definition): O_r1, O_l1 mirrored by face S-A-B; E1 = line O_l1 S with
    // plane (O_r1, A, B). Face S-B-C: E2 = line O_r2 B with plane (O_l2, C, S).
    let f1 = &prism.faces[0].mirror;
    let f2 = &prism.faces[1].mirror;
    let (or1, ol1) = (f1.reflect_point(&o_r), f1.reflect_point(&o_l));
    let (or2, ol2) = (f2.reflect_point(&o_r), f2.reflect_point(&o_l));
    let e1_t = plane_line(
        &or1,
        &(ca - or1).cross(&(cb - ca)),
        &Ray {
            origin: ol1,
            dir: s_pt - ol1,
        },
    );
    let e2_t = plane_line(
        &ol2,
        &(s_pt - ol2).cross(&(cc - s_pt)),
        &Ray {
            origin: or2,
            dir: cb - or2,
        },
    );
    // Printed closed forms (Sec. 4.2), literally.
    let (x, z) = (o_r.x, o_r.z);
    let (sg2, s2g, c2g) = (gm.sin().powi(2), (2.0 * gm).sin(), (2.0 * gm).cos());
    let (ct, st, s2t) = (th.cos(), th.sin(), (2.0 * th).sin());
    let e1_c = {
        let (a, b, c) = (
            x * (1.0 - 2.0 * sg2 * ct * ct) - (z + g) * s2g * ct,
            -x * sg2 * s2t - (z + g) * s2g * st,
            -x * s2g * ct - (z + g) * c2g,
        );
        let u = Vector3::new(
            x * (2.0 * sg2 * ct * ct - 1.0) - (g - z) * s2g * ct - w * (ct - st),
            x * sg2 * s2t - (g - z) * s2g * st - w * (ct + st),
            (x * ct + w) * s2g - (h - z) * c2g,
        );
        let nn = u.cross(&Vector3::new(-2.0 * w * ct, 2.0 * w * ct, 0.0));
        let (m, n, p) = (nn.x, nn.y, nn.z);
        let fden = m * a + n * b + p * c;
        let common = m * w * (st - ct) - n * w * (ct + st);
        Point3::new(
            a * (common + p * (h - g)) / fden,
            b * (common + p * (h - g)) / fden,
            (g * (m * a + n * b) + c * (p * h + common)) / fden,
        )
    };
    let e2_c = {
        let (a, b, c) = (
            x * (2.0 * sg2 * ct * ct - 1.0) + (z - g) * s2g * ct - w * (ct + st),
            -x * sg2 * s2t + (g - z) * s2g * st + w * (ct - st),
            x * s2g * ct + (z - g) * c2g - w * gm.tan(),
        );
        let u = Vector3::new(
            x * (1.0 - 2.0 * sg2 * st * st) + (z - g) * s2g * st,
            x * sg2 * s2t + (g - z) * s2g * ct,
            -x * s2g * st + (z - g) * c2g,
        );
        let nn = u.cross(&Vector3::new(w * (ct - st), w * (ct + st), h - g));
        let (m, n, p) = (nn.x, nn.y, nn.z);
        let fden = m * a + n * b + p * c;
        Point3::new(
            (-w * (ct + st) * (n * b + p * c) + a * (-n * w * (ct - st) + p * (g - h))) / fden,
            (w * (ct - st) * (m * a + p * c) + b * (m * w * (ct + st) + p * (g - h))) / fden,
            (h * (m * a + n * b) + c * (p * g + m * w * (ct + st) - n * w * (ct - st))) / fden,
        )
    };
    let radial = |e: &Point3<f64>| (e.x * e.x + e.y * e.y).sqrt();
    type Hit = fn(&Point3<f64>, &Vector3<f64>, &DesignInput, f64) -> Option<Point3<f64>>;
    let fov =
        |e: Option<Point3<f64>>, p: [Point3<f64>; 3], hit: Hit| -> (Option<f64>, Option<f64>) {
            let Some(e) = e.filter(|e| e.coords.iter().all(|x| x.is_finite())) else {
                return (None, None);
            };
            let pts: Option<Vec<Point3<f64>>> =
                p.iter().map(|q| hit(&e, &(q - e), inp, g)).collect();
            match pts {
                Some(v) => {
                    let mid = Point3::from((v[0].coords + v[1].coords) / 2.0);
                    (Some((v[0] - v[1]).norm()), Some((mid - v[2]).norm()))
                }
                None => (None, None),
            }
        };
    let (l1c, h1c) = fov(Some(e1_c), [ca, cb, s_pt], cone_hit_closed);
    let (l1t, h1t) = fov(e1_t, [ca, cb, s_pt], cone_hit_numeric);
    let (l2c, h2c) = fov(Some(e2_c), [cb, cc, s_pt], cone_hit_closed);
    let (l2t, h2t) = fov(e2_t, [cb, cc, s_pt], cone_hit_numeric);
    vec![
        (
            "mir_vl1_mm",
            "MirVL1",
            Some(radial(&e1_c)),
            e1_t.map(|e| radial(&e)),
        ),
        ("mir_fov_l1_mm", "MirFovL1", l1c, l1t),
        ("mir_fov_h1_mm", "MirFovH1", h1c, h1t),
        (
            "mir_vl2_mm",
            "MirVL2",
            Some(radial(&e2_c)),
            e2_t.map(|e| radial(&e)),
        ),
        ("mir_fov_l2_mm", "MirFovL2", l2c, l2t),
        ("mir_fov_h2_mm", "MirFovH2", h2c, h2t),
    ]
}

/// Largest distance from the axis of any outer-mirror footprint corner (both channels), mm:
/// what must pass through the pipe.
pub fn outer_mirror_max_radius_mm(inp: &DesignInput) -> Option<f64> {
    let (a, b) = (rad(inp.alpha_deg), rad(inp.beta_deg));
    let mut r: f64 = 0.0;
    for view in [View::Right, View::Left] {
        let cam = VirtualCamera::new(view, a, b, inp.d_mm, inp.l_mm);
        for dir in corner_dirs(inp, view) {
            let t = trace(&cam, &dir)?;
            r = r.max((t.outer_hit.x.powi(2) + t.outer_hit.y.powi(2)).sqrt());
        }
    }
    Some(r)
}

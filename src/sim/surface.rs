//! The wall in the pipe frame (a thread, or a plain setting ring) and the exact first hit of a
//! ray on it (with shadowing).

use crate::thread::spec::InternalThread;
use nalgebra::{Isometry3, Point3, Translation3, UnitQuaternion, Vector3};

/// Where the probe sits in the pipe: probe frame (paper frame, Z along the probe axis) to pipe
/// frame (Z along the pipe axis from the box face).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ProbePose {
    /// Axial position of the prism base plane from the box face, mm.
    pub axial_position_mm: f64,
    /// Z coordinate of the prism base plane in the probe frame (the prism height h), mm.
    pub prism_base_z_mm: f64,
    /// Radial offset of the probe axis from the pipe axis (along pipe +X), mm.
    pub radial_offset_mm: f64,
    /// Tilt of the probe axis against the pipe axis (about pipe +Y), degrees.
    pub tilt_deg: f64,
    /// Rotation of the probe about its own axis, degrees.
    pub rotation_deg: f64,
    /// Offset of the probe axis along pipe +Y, mm (the carriage's `offset_y_mm`).
    pub offset_y_mm: f64,
    /// Tilt of the probe axis about pipe +X, degrees (the carriage's `tilt_x_deg`), applied
    /// after the tilt about +Y.
    pub tilt_x_deg: f64,
}

impl ProbePose {
    /// The rigid transform x_pipe = T x_probe.
    ///
    /// The probe is first turned about its own axis, then tilted about the axis through the
    /// prism base centre (about +Y, then about +X), then offset radially and placed axially.
    pub fn pipe_from_probe(&self) -> Isometry3<f64> {
        let spin =
            UnitQuaternion::from_axis_angle(&Vector3::z_axis(), self.rotation_deg.to_radians());
        let mut tilt =
            UnitQuaternion::from_axis_angle(&Vector3::y_axis(), self.tilt_deg.to_radians());
        if self.tilt_x_deg != 0.0 {
            tilt =
                UnitQuaternion::from_axis_angle(&Vector3::x_axis(), self.tilt_x_deg.to_radians())
                    * tilt;
        }
        let to_base = Translation3::new(0.0, 0.0, -self.prism_base_z_mm);
        let place = Translation3::new(
            self.radial_offset_mm,
            self.offset_y_mm,
            self.axial_position_mm,
        );
        Isometry3::from_parts(place, tilt) * Isometry3::from_parts(to_base, spin)
    }
}

/// A hit of a ray on the wall.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct WallHit {
    /// Ray parameter (distance along the unit direction), mm.
    pub t_mm: f64,
    /// Hit point in the pipe frame, mm.
    pub point: Point3<f64>,
}

/// Options of the ray marcher.
const MAX_STEPS: usize = 400;
/// Convergence: |rho - r_wall| below this, mm.
const HIT_TOLERANCE_MM: f64 = 1e-7;

/// A plain setting ring: a smooth cylindrical bore of known diameter, its axis the pipe
/// frame's Z axis, from z = 0 to `length_mm` (the usual reference of bore gauging).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct SettingRing {
    /// Bore diameter, mm.
    pub diameter_mm: f64,
    /// Length of the bore along its axis, mm.
    pub length_mm: f64,
}

/// The surface a ray can hit.
#[derive(Debug, Clone, Copy)]
enum Wall<'a> {
    Thread(&'a InternalThread),
    Ring(SettingRing),
}

impl WallMarcher<'_> {
    /// A marcher over `thread`.
    pub fn new(thread: &InternalThread) -> WallMarcher<'_> {
        WallMarcher {
            wall: Wall::Thread(thread),
        }
    }

    /// A marcher over a setting ring's bore.
    pub fn ring(ring: SettingRing) -> WallMarcher<'static> {
        WallMarcher {
            wall: Wall::Ring(ring),
        }
    }
}

/// Casts rays (in the pipe frame) onto the wall.
#[derive(Debug, Clone, Copy)]
pub struct WallMarcher<'a> {
    wall: Wall<'a>,
}

impl WallMarcher<'_> {
    /// Signed gap rho - r_wall at a point (negative inside the bore).
    pub fn gap_mm(&self, p: &Point3<f64>) -> f64 {
        let rho = (p.x * p.x + p.y * p.y).sqrt();
        match self.wall {
            Wall::Thread(th) => rho - th.wall_radius_mm(p.z, p.y.atan2(p.x)),
            Wall::Ring(r) => rho - 0.5 * r.diameter_mm,
        }
    }

    /// Length of the wall along the axis, mm.
    fn length_mm(&self) -> f64 {
        match self.wall {
            Wall::Thread(th) => th.length_mm,
            Wall::Ring(r) => r.length_mm,
        }
    }

    /// Lipschitz bound of the gap along a ray of direction `dir` at radius `rho`.
    fn lipschitz(&self, dir: &Vector3<f64>, rho: f64) -> f64 {
        let th = match self.wall {
            Wall::Thread(th) => th,
            Wall::Ring(_) => return 1.0 + 1e-9,
        };
        if let Some(c) = th.connection_wall() {
            let dxy = (dir.x * dir.x + dir.y * dir.y).sqrt();
            return c.gap_lipschitz(dir.z.abs(), dxy, rho);
        }
        let slope = th.max_section_slope();
        let dent = th.max_dent_slope();
        let dz = dir.z.abs();
        let dxy = (dir.x * dir.x + dir.y * dir.y).sqrt();
        let helix = th.pitch_mm() / (2.0 * std::f64::consts::PI);
        let r_min = th.crest_radius_mm(th.length_mm) - 2.0;
        1.0 + (slope + dent) * dz
            + 0.5 * th.taper_mm_per_m() * 1e-3 * dz
            + (slope * helix + dent * rho) * dxy / rho.max(r_min.max(1.0))
            + 1e-9
    }

    /// Smallest radius the wall can have (bounds the Lipschitz estimate), mm.
    fn min_radius_mm(&self) -> f64 {
        match self.wall {
            Wall::Thread(th) => match th.connection_wall() {
                Some(c) => c.min_radius_mm(),
                None => th.crest_radius_mm(th.length_mm) - 2.0,
            },
            Wall::Ring(r) => 0.5 * r.diameter_mm,
        }
    }

    /// First intersection of the ray `origin + t dir` (dir unit, t in (0, t_max]) with the wall.
    ///
    /// Sphere tracing with a Lipschitz bound of the gap along the ray, so no tooth is skipped
    /// (the first hit is the visible one: shadowing by the teeth is exact), then a bracketed
    /// secant polish. `None` if the ray leaves the threaded length or never reaches the wall;
    /// for a whole box also if it meets the wall's continuation in front of the box face
    /// (z < 0: open air, the face annulus itself is not modelled).
    pub fn first_hit(
        &self,
        origin: &Point3<f64>,
        dir: &Vector3<f64>,
        t_max: f64,
    ) -> Option<WallHit> {
        let hit = self.march(origin, dir, t_max)?;
        match self.wall {
            Wall::Thread(th) if th.connection_wall().is_some() && hit.point.z < 0.0 => None,
            _ => Some(hit),
        }
    }

    fn march(&self, origin: &Point3<f64>, dir: &Vector3<f64>, t_max: f64) -> Option<WallHit> {
        // Lipschitz bound of g(t) = rho(t) - r_wall(z(t), phi(t)).
        let r_min = self.min_radius_mm();
        let length = self.length_mm();
        let lip = |rho: f64| self.lipschitz(dir, rho);
        let mut t = 0.0;
        let mut g = self.gap_mm(origin);
        if g >= 0.0 {
            return None; // starts inside the metal
        }
        // A whole box's bound is looser (lead, height and chatter terms): allow more steps.
        let max_steps = match self.wall {
            Wall::Thread(th) if th.connection_wall().is_some() => 10 * MAX_STEPS,
            _ => MAX_STEPS,
        };
        for _ in 0..max_steps {
            let p = origin + dir * t;
            if p.z < 0.0 && dir.z <= 0.0 || p.z > length && dir.z >= 0.0 {
                return None;
            }
            let rho = (p.x * p.x + p.y * p.y).sqrt();
            let step = -g / lip(rho.max(r_min));
            if -g < HIT_TOLERANCE_MM {
                return Some(self.polish(origin, dir, t, step.max(1e-6)));
            }
            t += step;
            if t > t_max {
                return None;
            }
            g = self.gap_mm(&(origin + dir * t));
            if g >= 0.0 {
                // Cannot happen with a valid bound; stay robust.
                return Some(self.polish(origin, dir, t - step, step));
            }
        }
        None
    }

    /// Refines a hit known to lie in [t0, t0 + 2 h] where g(t0) < 0.
    fn polish(&self, origin: &Point3<f64>, dir: &Vector3<f64>, t0: f64, h: f64) -> WallHit {
        let g = |t: f64| self.gap_mm(&(origin + dir * t));
        let (mut a, mut ga) = (t0, g(t0));
        let mut b = t0 + h;
        let mut gb = g(b);
        let mut k = 0;
        while gb < 0.0 && k < 60 {
            a = b;
            ga = gb;
            b += h;
            gb = g(b);
            k += 1;
        }
        for _ in 0..60 {
            if (b - a) < 1e-10 {
                break;
            }
            let s = if gb > ga {
                a - ga * (b - a) / (gb - ga)
            } else {
                0.5 * (a + b)
            };
            let m = if s > a && s < b { s } else { 0.5 * (a + b) };
            // Alternate secant and bisection for guaranteed shrinkage.
            let m = if k % 2 == 0 { m } else { 0.5 * (a + b) };
            k += 1;
            let gm = g(m);
            if gm < 0.0 {
                a = m;
                ga = gm;
            } else {
                b = m;
                gb = gm;
            }
            if gm.abs() < 1e-10 {
                break;
            }
        }
        let t = if ga.abs() < gb.abs() { a } else { b };
        WallHit {
            t_mm: t,
            point: origin + dir * t,
        }
    }

    /// Outward unit normal of the wall (pointing into the bore) at a point on it.
    pub fn normal(&self, p: &Point3<f64>) -> Vector3<f64> {
        let h = 1e-5;
        let gx = self.gap_mm(&Point3::new(p.x + h, p.y, p.z))
            - self.gap_mm(&Point3::new(p.x - h, p.y, p.z));
        let gy = self.gap_mm(&Point3::new(p.x, p.y + h, p.z))
            - self.gap_mm(&Point3::new(p.x, p.y - h, p.z));
        let gz = self.gap_mm(&Point3::new(p.x, p.y, p.z + h))
            - self.gap_mm(&Point3::new(p.x, p.y, p.z - h));
        -Vector3::new(gx, gy, gz).normalize()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::thread::spec::{PipeSize, ThreadErrors, ThreadForm};

    fn brute_first_hit(
        m: &WallMarcher,
        o: &Point3<f64>,
        d: &Vector3<f64>,
        t_max: f64,
    ) -> Option<f64> {
        let n = 400_000;
        let mut prev = m.gap_mm(o);
        for i in 1..=n {
            let t = t_max * i as f64 / n as f64;
            let g = m.gap_mm(&(o + d * t));
            if prev < 0.0 && g >= 0.0 {
                return Some(t);
            }
            prev = g;
        }
        None
    }

    #[test]
    fn first_hit_matches_a_brute_force_scan_including_grazing_rays() {
        for form in [ThreadForm::Api10Rd, ThreadForm::Buttress] {
            let th = InternalThread::new(form, PipeSize::Tubing2_7_8, ThreadErrors::default())
                .expect("ok");
            let m = WallMarcher::new(&th);
            let mut worst: f64 = 0.0;
            for k in 0..40 {
                let a = k as f64 * 0.37;
                // From near the axis, outward, with axial slopes up to grazing the flanks.
                let o = Point3::new(1.0 * a.cos(), 2.0 * a.sin(), 60.0 + k as f64 * 0.1);
                let axial = -0.9 + 1.8 * k as f64 / 39.0;
                let d = Vector3::new(a.cos(), a.sin(), axial).normalize();
                let hit = m.first_hit(&o, &d, 200.0).expect("hits the wall");
                let brute = brute_first_hit(&m, &o, &d, 200.0).expect("brute hit");
                assert!(m.gap_mm(&hit.point).abs() < 1e-7);
                worst = worst.max((hit.t_mm - brute).abs());
            }
            // Scan resolution is 200 mm / 4e5 = 0.5 um.
            assert!(worst < 1e-3, "{form:?}: worst {worst}");
        }
    }

    #[test]
    fn pose_places_the_prism_base_at_the_axial_position() {
        let pose = ProbePose {
            axial_position_mm: 30.0,
            prism_base_z_mm: 100.0,
            radial_offset_mm: 0.5,
            tilt_deg: 0.3,
            rotation_deg: 40.0,
            offset_y_mm: 0.0,
            tilt_x_deg: 0.0,
        };
        let t = pose.pipe_from_probe();
        let c = t * Point3::new(0.0, 0.0, 100.0);
        assert!((c - Point3::new(0.5, 0.0, 30.0)).norm() < 1e-12);
        let axis = t * Vector3::z();
        assert!((axis.x - 0.3f64.to_radians().sin()).abs() < 1e-12);
        // The carriage's y offset and tilt about x move the base centre and the axis too.
        let p = ProbePose {
            offset_y_mm: -0.2,
            tilt_x_deg: 0.5,
            ..pose
        };
        let t = p.pipe_from_probe();
        let c = t * Point3::new(0.0, 0.0, 100.0);
        assert!((c - Point3::new(0.5, -0.2, 30.0)).norm() < 1e-12);
        let axis = t * Vector3::z();
        // A tilt about +X turns +Z towards -Y.
        assert!(axis.y < -0.5f64.to_radians().sin() * 0.99, "{axis:?}");
        assert!(axis.x > 0.0);
    }
}

//! Calibration capture sessions: which views of a target add coverage (position in the image,
//! tilt, distance), and a text summary of what has been collected. The camera loop itself is
//! in `cli::calib`; this is the decision part, independent of where frames come from.

use super::camera::{homography_dlt, pose_from_homography};
use crate::base::Intrinsics;
use nalgebra::{Matrix3, Point2, Point3};

/// Image regions per axis (a 3 x 3 grid over the detection area).
pub const REGION_GRID: usize = 3;
/// Tilt bins: [`TILT_NAMES`].
pub const TILT_BINS: usize = 9;
/// Names of the tilt bins: roughly fronto-parallel, then 4 tilt directions x 2 magnitudes.
pub const TILT_NAMES: [&str; TILT_BINS] = [
    "flat", "left", "right", "up", "down", "LEFT", "RIGHT", "UP", "DOWN",
];
/// Distance bins by apparent board size (fraction of the detection area's diagonal).
pub const DISTANCE_NAMES: [&str; 3] = ["far", "mid", "near"];

/// Where one view of the target falls in the coverage bins.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewBins {
    /// Regions the board's features fall in: bit r set for region r, row-major in the
    /// [`REGION_GRID`] grid.
    pub regions: u16,
    /// Tilt bin ([`TILT_NAMES`]).
    pub tilt: usize,
    /// Distance bin ([`DISTANCE_NAMES`]).
    pub distance: usize,
    /// Board extent in the image (bounding-box diagonal over the area's diagonal).
    pub size: f64,
}

/// Thresholds of the coverage bins and of "enough views".
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CoverageRules {
    /// Tilt (deg) below which a view is "flat".
    pub flat_tilt_deg: f64,
    /// Tilt (deg) from which a view is strongly tilted (upper-case bins).
    pub strong_tilt_deg: f64,
    /// Views wanted per region, per tilt bin and per distance bin.
    pub per_bin: usize,
    /// Views a session needs at least.
    pub min_views: usize,
    /// Largest over smallest board extent that counts as depth coverage when the views
    /// stay in one distance bin (a probe's working volume is shallow).
    pub min_size_ratio: f64,
}

impl Default for CoverageRules {
    fn default() -> Self {
        Self {
            flat_tilt_deg: 12.0,
            strong_tilt_deg: 30.0,
            per_bin: 2,
            min_views: 12,
            min_size_ratio: 1.2,
        }
    }
}

/// Views kept so far, counted per bin.
#[derive(Debug, Clone, PartialEq)]
pub struct Coverage {
    /// Thresholds.
    pub rules: CoverageRules,
    /// Views touching each region (row-major [`REGION_GRID`]^2).
    pub regions: [usize; REGION_GRID * REGION_GRID],
    /// Views per tilt bin.
    pub tilts: [usize; TILT_BINS],
    /// Views per distance bin.
    pub distances: [usize; 3],
    /// Views kept.
    pub views: usize,
    /// Smallest and largest board extent kept.
    pub size_range: Option<(f64, f64)>,
}

impl Coverage {
    /// Empty coverage.
    pub fn new(rules: CoverageRules) -> Self {
        Self {
            rules,
            regions: [0; REGION_GRID * REGION_GRID],
            tilts: [0; TILT_BINS],
            distances: [0; 3],
            views: 0,
            size_range: None,
        }
    }

    /// True if a view in these bins fills a bin that still wants views.
    pub fn adds(&self, b: &ViewBins) -> bool {
        let n = self.rules.per_bin;
        let region_wanted = (0..REGION_GRID * REGION_GRID)
            .any(|r| b.regions & (1 << r) != 0 && self.regions[r] < n);
        region_wanted
            || self.tilts[b.tilt] < n
            || self.distances[b.distance] < n
            || (!self.depth_covered() && self.widens_size_range(b.size))
    }

    /// True if a board of extent `size` widens the kept range by more than 5 %.
    fn widens_size_range(&self, size: f64) -> bool {
        match self.size_range {
            None => true,
            Some((lo, hi)) => size < lo / 1.05 || size > hi * 1.05,
        }
    }

    /// Depth coverage: two distance bins, or a spread of board extents of `min_size_ratio`.
    fn depth_covered(&self) -> bool {
        let ratio = self.size_range.map_or(1.0, |(lo, hi)| hi / lo.max(1e-9));
        self.distances.iter().filter(|&&c| c > 0).count() >= 2 || ratio >= self.rules.min_size_ratio
    }

    /// Counts a kept view.
    pub fn add(&mut self, b: &ViewBins) {
        for (r, c) in self.regions.iter_mut().enumerate() {
            if b.regions & (1 << r) != 0 {
                *c += 1;
            }
        }
        self.tilts[b.tilt] += 1;
        self.distances[b.distance] += 1;
        self.views += 1;
        self.size_range = Some(match self.size_range {
            None => (b.size, b.size),
            Some((lo, hi)) => (lo.min(b.size), hi.max(b.size)),
        });
    }

    /// Enough for a calibration: every region seen, at least five tilt bins (both axes
    /// tilted), depth coverage (two distances or a spread of board sizes), and the minimum
    /// number of views.
    pub fn enough(&self) -> bool {
        let tilts = self.tilts.iter().filter(|&&c| c > 0).count();
        let both_axes = (self.tilts[1] + self.tilts[2] + self.tilts[5] + self.tilts[6] > 0)
            && (self.tilts[3] + self.tilts[4] + self.tilts[7] + self.tilts[8] > 0);
        self.regions.iter().all(|&c| c > 0)
            && tilts >= 5
            && both_axes
            && self.depth_covered()
            && self.views >= self.rules.min_views
    }

    /// A few lines of text: views per region (as the grid), per tilt and per distance bin.
    pub fn summary(&self) -> Vec<String> {
        let mut out = vec![format!(
            "views kept: {}{}",
            self.views,
            if self.enough() {
                " (enough for a calibration)"
            } else {
                ""
            }
        )];
        for r in 0..REGION_GRID {
            let row: Vec<String> = (0..REGION_GRID)
                .map(|c| format!("{:>3}", self.regions[r * REGION_GRID + c]))
                .collect();
            let label = if r == 0 { "regions " } else { "        " };
            out.push(format!("  {label}[{} ]", row.join("")));
        }
        let tilt: Vec<String> = TILT_NAMES
            .iter()
            .zip(self.tilts)
            .map(|(n, c)| format!("{n} {c}"))
            .collect();
        out.push(format!("  tilt     {}", tilt.join(", ")));
        let dist: Vec<String> = DISTANCE_NAMES
            .iter()
            .zip(self.distances)
            .map(|(n, c)| format!("{n} {c}"))
            .collect();
        let spread = self.size_range.map_or(1.0, |(lo, hi)| hi / lo.max(1e-9));
        out.push(format!(
            "  distance {}; board size spread x{spread:.2} (wanted x{:.2} or two distances)",
            dist.join(", "),
            self.rules.min_size_ratio
        ));
        out
    }
}

/// Coverage bins of a detected board (the regions its features fall in): `image_points` (target order) of `object_points` (Z = 0),
/// found in the detection area `area` = [u0, v0, u1, v1] (pixels); `guess` gives the camera
/// matrix used for the tilt (a rough focal length is enough for binning).
pub fn view_bins(
    image_points: &[Point2<f64>],
    object_points: &[Point3<f64>],
    area: [f64; 4],
    guess: &Intrinsics,
    rules: &CoverageRules,
) -> Option<ViewBins> {
    if image_points.len() < 4 || image_points.len() != object_points.len() {
        return None;
    }
    let (w, h) = (area[2] - area[0], area[3] - area[1]);
    let cell = |x: f64, len: f64| {
        ((x / len * REGION_GRID as f64).floor().max(0.0) as usize).min(REGION_GRID - 1)
    };
    let regions = image_points.iter().fold(0u16, |m, p| {
        m | 1 << (cell(p.y - area[1], h) * REGION_GRID + cell(p.x - area[0], w))
    });
    // Distance: the board's extent (bounding-box diagonal) against the area's diagonal.
    let (lo, hi) = image_points.iter().fold(
        (
            (f64::INFINITY, f64::INFINITY),
            (f64::NEG_INFINITY, f64::NEG_INFINITY),
        ),
        |(lo, hi), p| {
            (
                (lo.0.min(p.x), lo.1.min(p.y)),
                (hi.0.max(p.x), hi.1.max(p.y)),
            )
        },
    );
    let size = (hi.0 - lo.0).hypot(hi.1 - lo.1) / w.hypot(h);
    let distance = if size < 0.35 {
        0
    } else if size < 0.6 {
        1
    } else {
        2
    };
    let obj: Vec<Point2<f64>> = object_points
        .iter()
        .map(|p| Point2::new(p.x, p.y))
        .collect();
    let hm = homography_dlt(&obj, image_points)?;
    let k = Matrix3::new(
        guess.fx, 0.0, guess.cx, 0.0, guess.fy, guess.cy, 0.0, 0.0, 1.0,
    );
    let pose = pose_from_homography(&k, &hm)?;
    // Board normal in the camera frame; tilt = angle from the optical axis.
    let nrm = pose.rotation().column(2).into_owned();
    let nrm = if nrm.z < 0.0 { -nrm } else { nrm };
    let tilt_deg = nrm.z.clamp(-1.0, 1.0).acos().to_degrees();
    let tilt = if tilt_deg < rules.flat_tilt_deg {
        0
    } else {
        let strong = if tilt_deg >= rules.strong_tilt_deg {
            4
        } else {
            0
        };
        let dir = if nrm.x.abs() >= nrm.y.abs() {
            if nrm.x < 0.0 {
                1
            } else {
                2
            }
        } else if nrm.y < 0.0 {
            3
        } else {
            4
        };
        dir + strong
    };
    Some(ViewBins {
        regions,
        tilt,
        distance,
        size,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn coverage_wants_every_bin_then_is_enough() {
        let mut c = Coverage::new(CoverageRules {
            per_bin: 1,
            min_views: 9,
            ..CoverageRules::default()
        });
        let tilts = [1, 3, 5, 7, 0, 2, 4, 6, 8];
        for (r, &tilt) in tilts.iter().enumerate() {
            let b = ViewBins {
                regions: 1 << r,
                tilt,
                distance: r % 3,
                size: 0.45,
            };
            assert!(c.adds(&b), "view {r} adds a region");
            c.add(&b);
        }
        assert!(c.enough(), "{:?}", c.summary());
        let again = ViewBins {
            regions: 1 << 4,
            tilt: 0,
            distance: 1,
            size: 0.45,
        };
        assert!(!c.adds(&again), "every bin full");
    }

    #[test]
    fn a_spread_of_board_sizes_counts_as_depth_within_one_distance_bin() {
        let rules = CoverageRules {
            per_bin: 1,
            min_views: 9,
            ..CoverageRules::default()
        };
        let tilts = [1, 3, 5, 7, 0, 2, 4, 6, 8];
        let fill = |sizes: &dyn Fn(usize) -> f64| {
            let mut c = Coverage::new(rules);
            for (r, &tilt) in tilts.iter().enumerate() {
                c.add(&ViewBins {
                    regions: 1 << r,
                    tilt,
                    distance: 1,
                    size: sizes(r),
                });
            }
            c
        };
        let flat = fill(&|_| 0.45);
        assert!(!flat.enough(), "one board size is no depth coverage");
        let probe = ViewBins {
            regions: 1 << 4,
            tilt: 0,
            distance: 1,
            size: 0.55,
        };
        assert!(flat.adds(&probe), "a larger board adds depth coverage");
        let spread = fill(&|r| 0.40 + 0.01 * r as f64);
        assert!(spread.enough(), "{:?}", spread.summary());
    }

    #[test]
    fn a_tilted_board_is_binned_by_its_tilt() {
        // A synthetic camera looking at a board turned 40 deg about the vertical axis.
        let k = Intrinsics {
            fx: 800.0,
            fy: 800.0,
            cx: 320.0,
            cy: 240.0,
            skew: 0.0,
            dist: [0.0; 5],
        };
        let obj: Vec<Point3<f64>> = (0..6)
            .flat_map(|r| {
                (0..9).map(move |c| Point3::new(f64::from(c) * 10.0, f64::from(r) * 10.0, 0.0))
            })
            .collect();
        let rot =
            nalgebra::Rotation3::from_axis_angle(&nalgebra::Vector3::y_axis(), 40f64.to_radians());
        let img: Vec<Point2<f64>> = obj
            .iter()
            .map(|p| {
                let q = rot * (p.coords - nalgebra::Vector3::new(40.0, 25.0, 0.0))
                    + nalgebra::Vector3::new(0.0, 0.0, 300.0);
                Point2::new(k.fx * q.x / q.z + k.cx, k.fy * q.y / q.z + k.cy)
            })
            .collect();
        let b = view_bins(
            &img,
            &obj,
            [0.0, 0.0, 640.0, 480.0],
            &k,
            &CoverageRules::default(),
        )
        .expect("bins");
        assert!(b.regions & (1 << 4) != 0, "centred board covers the centre");
        assert!(
            b.tilt == 5 || b.tilt == 6,
            "strong left/right tilt, got {}",
            TILT_NAMES[b.tilt]
        );
    }
}

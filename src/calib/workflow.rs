//! Calibration workflows on image folders and capture directories: load the images (and the
//! target / rig a capture's manifest records), detect the target, solve, and build the
//! [`Calibration`] file with its provenance.

use super::camera::{calibrate_camera, MonoCalibration, SolveOptions, View};
use super::detect::checkerboard::{detect_checkerboard, CheckerboardOptions};
use super::detect::dots::{detect_dots, DotOptions};
use super::detect::{DetectError, GreyImage};
use super::stereo::{calibrate_stereo, StereoCalibration, StereoView};
use super::target::Target;
use super::CalibError;
use crate::base::rig::Rig;
use crate::base::{
    Calibration, Intrinsics, Plane, Provenance, RigidTransform, VirtualCameraCalib,
    CALIBRATION_FORMAT_VERSION,
};
use crate::capture::Capture;
use nalgebra::Point2;
use std::path::{Path, PathBuf};

/// Images of one folder or capture, with what the capture recorded about them.
#[derive(Debug, Clone)]
pub struct ImageSet {
    /// The folder.
    pub dir: PathBuf,
    /// Image names (file names relative to `dir`).
    pub names: Vec<String>,
    /// The images.
    pub images: Vec<GreyImage>,
    /// Target recorded in the capture manifest, if any.
    pub target: Option<Target>,
    /// Rig recorded in the capture manifest, if any.
    pub rig: Option<Rig>,
    /// Image size [width, height].
    pub size: [u32; 2],
    /// Images that could not be used (unreadable, or another size than the first): (name,
    /// reason). Each keeps its place in `names` with an empty image, so left and right sets
    /// still pair by position; detection reports them as rejected.
    pub unreadable: Vec<(String, String)>,
}

impl ImageSet {
    /// Why image `name` could not be used, if it could not.
    pub fn unreadable_reason(&self, name: &str) -> Option<&str> {
        self.unreadable
            .iter()
            .find(|(n, _)| n == name)
            .map(|(_, r)| r.as_str())
    }

    /// Keeps `name` in its place without an image, for `reason`.
    fn skip(&mut self, name: String, reason: String) {
        tracing::warn!("{}: {name} skipped: {reason}", self.dir.display());
        self.names.push(name.clone());
        self.images.push(GreyImage::new(0, 0, Vec::new()));
        self.unreadable.push((name, reason));
    }
}

const EXTS: [&str; 5] = ["png", "jpg", "jpeg", "bmp", "tif"];

/// Loads every image of a folder (sorted by name) or every frame of a capture directory.
pub fn load_image_set(dir: &Path) -> Result<ImageSet, CalibError> {
    let mut set = ImageSet {
        dir: dir.to_path_buf(),
        names: Vec::new(),
        images: Vec::new(),
        target: None,
        rig: None,
        size: [0, 0],
        unreadable: Vec::new(),
    };
    if dir.join("manifest.json").exists() {
        let cap = Capture::open(dir).map_err(|e| CalibError::NoUsableImages {
            dir: dir.to_path_buf(),
            detail: format!("capture manifest unreadable: {e}"),
        })?;
        if let Some(t) = &cap.manifest.target {
            set.target = Some(Target::parse(t, &dir.join("manifest.json"))?);
        }
        set.rig = cap.manifest.rig.clone();
        for rec in &cap.manifest.frames {
            let img = match cap.read_frame(rec) {
                Ok(img) => img,
                Err(e) => {
                    set.skip(rec.file.clone(), e.to_string());
                    continue;
                }
            };
            let (w, h) = (img.width() as usize, img.height() as usize);
            let scale = if img.is_16bit() { 255.0 / 65535.0 } else { 1.0 };
            set.images.push(GreyImage::new(
                w,
                h,
                img.to_f32().into_iter().map(|v| v * scale).collect(),
            ));
            set.names.push(rec.file.clone());
        }
    } else {
        let rd = std::fs::read_dir(dir).map_err(|e| CalibError::NoUsableImages {
            dir: dir.to_path_buf(),
            detail: format!("cannot read the folder: {e}"),
        })?;
        let mut files: Vec<PathBuf> = rd
            .filter_map(|e| e.ok().map(|e| e.path()))
            .filter(|p| {
                p.extension()
                    .and_then(|x| x.to_str())
                    .is_some_and(|x| EXTS.contains(&x.to_ascii_lowercase().as_str()))
            })
            .collect();
        files.sort();
        for f in files {
            let name = f
                .file_name()
                .map(|n| n.to_string_lossy().into_owned())
                .unwrap_or_default();
            match GreyImage::load(&f) {
                Ok(img) => {
                    set.images.push(img);
                    set.names.push(name);
                }
                // One bad image does not end the session: it is skipped, named and counted.
                Err(e) => set.skip(name, e.to_string()),
            }
        }
    }
    let Some(first) = set.images.iter().find(|i| i.width > 0) else {
        let detail = match set.unreadable.first() {
            Some((n, r)) => format!(
                "none of {} images could be read (first: {n}: {r})",
                set.unreadable.len()
            ),
            None => {
                "no image files (.png, .jpg, .jpeg, .bmp, .tif) and no capture manifest.json".into()
            }
        };
        return Err(CalibError::NoUsableImages {
            dir: dir.to_path_buf(),
            detail,
        });
    };
    set.size = [first.width as u32, first.height as u32];
    let mut other_size = Vec::new();
    for (k, i) in set.images.iter().enumerate() {
        if i.width > 0 && [i.width as u32, i.height as u32] != set.size {
            other_size.push((
                k,
                format!(
                    "size {}x{} differs from the first image's {}x{}",
                    i.width, i.height, set.size[0], set.size[1]
                ),
            ));
        }
    }
    for (k, reason) in other_size {
        tracing::warn!("{}: {} skipped: {reason}", dir.display(), set.names[k]);
        set.images[k] = GreyImage::new(0, 0, Vec::new());
        set.unreadable.push((set.names[k].clone(), reason));
    }
    Ok(set)
}

/// Detects the target's features in an image (or in sensor columns [start, end) of it),
/// returned in full-image pixels, target order.
pub fn detect_target(
    img: &GreyImage,
    target: &Target,
    columns: Option<[u32; 2]>,
) -> Result<Vec<Point2<f64>>, DetectError> {
    let (sub, off) = match columns {
        Some([a, b]) => (img.crop_columns(a as usize, b as usize), f64::from(a)),
        None => (img.clone(), 0.0),
    };
    let (cols, rows) = target.grid();
    let det = match target {
        Target::Checkerboard(_) => detect_checkerboard(
            &sub,
            cols as usize,
            rows as usize,
            &CheckerboardOptions::default(),
        )?,
        Target::Dots(d) => detect_dots(&sub, d, &DotOptions::default())?,
    };
    Ok(det
        .points
        .into_iter()
        .map(|p| Point2::new(p.x + off, p.y))
        .collect())
}

/// Views found in a set, and the images rejected with the reason.
pub fn detect_views(
    set: &ImageSet,
    target: &Target,
    columns: Option<[u32; 2]>,
) -> (Vec<View>, Vec<(String, String)>) {
    let obj = target.object_points();
    let mut views = Vec::new();
    let mut rejected = Vec::new();
    for (n, img) in set.names.iter().zip(&set.images) {
        if let Some(why) = set.unreadable_reason(n) {
            rejected.push((n.clone(), why.to_string()));
            continue;
        }
        match detect_target(img, target, columns) {
            Ok(p) => views.push(View {
                name: n.clone(),
                image_points: p,
                object_points: obj.clone(),
            }),
            Err(e) => rejected.push((n.clone(), e.to_string())),
        }
    }
    (views, rejected)
}

fn too_few(dir: &Path, found: usize, rejected: &[(String, String)], total: usize) -> CalibError {
    let mut detail = format!(
        "target found in {found} of {total} images, need at least {}",
        super::camera::MIN_VIEWS
    );
    for (n, r) in rejected.iter().take(5) {
        detail.push_str(&format!("; {n}: {r}"));
    }
    if rejected.len() > 5 {
        detail.push_str(&format!("; ... {} more", rejected.len() - 5));
    }
    CalibError::NoUsableImages {
        dir: dir.to_path_buf(),
        detail,
    }
}

/// Images rejected by detection: (image name, reason).
pub type Rejected = Vec<(String, String)>;

/// Single-camera calibration of a folder.
pub fn solve_mono(
    set: &ImageSet,
    target: &Target,
    opts: &SolveOptions,
) -> Result<(MonoCalibration, Vec<View>, Rejected), CalibError> {
    let (views, rejected) = detect_views(set, target, None);
    if views.len() < super::camera::MIN_VIEWS {
        return Err(too_few(&set.dir, views.len(), &rejected, set.images.len()));
    }
    let centre = [
        (f64::from(set.size[0]) - 1.0) / 2.0,
        (f64::from(set.size[1]) - 1.0) / 2.0,
    ];
    let cal = calibrate_camera(&views, set.size, centre, opts)?;
    Ok((cal, views, rejected))
}

/// Stereo calibration from paired views (left/right folders, or two column ranges of one).
pub fn solve_stereo(
    left: (&ImageSet, Option<[u32; 2]>),
    right: (&ImageSet, Option<[u32; 2]>),
    target: &Target,
    opts: &SolveOptions,
) -> Result<(StereoCalibration, Vec<StereoView>, Rejected), CalibError> {
    let (vl, mut rej) = detect_views(left.0, target, left.1);
    let (vr, rej_r) = detect_views(right.0, target, right.1);
    rej.extend(rej_r);
    let mut pairs = Vec::new();
    for (i, n) in left.0.names.iter().enumerate() {
        let rn = right.0.names.get(i);
        let (Some(a), Some(b)) = (
            vl.iter().find(|v| &v.name == n),
            rn.and_then(|rn| vr.iter().find(|v| &v.name == rn)),
        ) else {
            continue;
        };
        let name = if Some(n) == rn {
            n.clone()
        } else {
            format!("{n}+{}", rn.map(String::as_str).unwrap_or(""))
        };
        pairs.push(StereoView {
            name,
            left: a.image_points.clone(),
            right: b.image_points.clone(),
            object_points: a.object_points.clone(),
        });
    }
    if pairs.len() < super::camera::MIN_VIEWS {
        return Err(too_few(&left.0.dir, pairs.len(), &rej, left.0.images.len()));
    }
    let centre = |s: &ImageSet, c: Option<[u32; 2]>| match c {
        Some([a, b]) => [
            (f64::from(a) + f64::from(b) - 1.0) / 2.0,
            (f64::from(s.size[1]) - 1.0) / 2.0,
        ],
        None => [
            (f64::from(s.size[0]) - 1.0) / 2.0,
            (f64::from(s.size[1]) - 1.0) / 2.0,
        ],
    };
    let cal = calibrate_stereo(
        &pairs,
        left.0.size,
        [centre(left.0, left.1), centre(right.0, right.1)],
        opts,
    )?;
    Ok((cal, pairs, rej))
}

/// Sensor columns of the rig's two virtual cameras: (O_l, O_r) = ([W/2, W), [0, W/2)).
pub fn split_columns(rig: &Rig) -> ([u32; 2], [u32; 2]) {
    let w = rig.camera.width_px;
    ([w / 2, w], [0, w / 2])
}

/// Prism faces and probe frame from the rig's design values (no setting-ring capture).
pub fn design_prism(rig: Option<&Rig>) -> ([Plane; 4], RigidTransform, String) {
    match rig {
        Some(r) => {
            let t = design_calibration(r);
            (t.prism_faces, t.probe_from_left, format!("prism faces and probe frame: design values of rig `{}` (no setting-ring capture)", r.name))
        }
        None => (
            [Plane::new(nalgebra::Vector3::z(), 0.0); 4],
            RigidTransform::identity(),
            "prism faces and probe frame: none (no rig given; placeholders, not usable for measurement)".into(),
        ),
    }
}

/// Builds the calibration file of a stereo solve.
pub fn build_calibration(
    st: &StereoCalibration,
    image_size: [u32; 2],
    columns: ([u32; 2], [u32; 2]),
    rig: Option<&Rig>,
    mut provenance: Provenance,
) -> Calibration {
    let (prism_faces, probe_from_left, note) = design_prism(rig);
    provenance.notes.push(note);
    let cam = |k: Intrinsics, c: [u32; 2]| VirtualCameraCalib {
        columns: c,
        intrinsics: k,
    };
    Calibration {
        format_version: CALIBRATION_FORMAT_VERSION,
        image_size,
        left: cam(st.left, columns.0),
        right: cam(st.right, columns.1),
        right_from_left: st.right_from_left,
        prism_faces,
        probe_from_left,
        provenance,
    }
}

/// The rig's design calibration (optics' true calibration of the nominal rig).
fn design_calibration(rig: &Rig) -> Calibration {
    crate::optics::true_calibration(&rig.nominal())
}

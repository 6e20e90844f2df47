//! Optical design of a rig: the imaging parameters (closed forms of the paper against the ray
//! trace), sensitivity sweeps, and the structural optimisation, with their typed results.

use crate::app::error::AppError;
use crate::app::output::format_version;
use crate::optics::design::{
    api_taper_delta_deg, evaluate, virtual_centres, DesignInput, Quantity, PARAM_NAMES,
    PRINTED_SLIPS,
};
use crate::optics::optimize::{optimize, OptimizeGoal, Pipe};
use serde::{Deserialize, Serialize};
use std::path::PathBuf;

/// Relative tolerance under which the printed formula and the ray trace "agree".
pub const AGREE_REL: f64 = 1e-6;

/// The design a `design` command starts from.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct DesignOptions {
    /// Rig file (hw/rigs/*.toml).
    pub rig: Option<PathBuf>,
    /// Thread radius R at the prism apex plane for Eq. 12, mm.
    pub thread_radius_mm: f64,
    /// Thread cone angle delta (full angle) for Eq. 12, degrees (None: API 62.5 mm/m).
    pub delta_deg: Option<f64>,
    /// Structural parameters overridden by paper symbol (`beta`, 52.0), in order.
    pub set: Vec<(String, f64)>,
}

impl DesignOptions {
    /// The rig's name and design input with the overrides applied.
    pub fn input(&self) -> Result<(String, DesignInput), AppError> {
        let delta = self.delta_deg.unwrap_or_else(api_taper_delta_deg);
        let Some(p) = &self.rig else {
            return Err(AppError::Invalid(
                "design needs --rig FILE (for example hw/rigs/reference.toml)".into(),
            ));
        };
        let rig = crate::optics::load_rig(p)?;
        let mut inp = DesignInput::from_rig(&rig, self.thread_radius_mm, delta);
        for (k, v) in &self.set {
            inp.set(k, *v).map_err(AppError::Invalid)?;
        }
        Ok((rig.name.clone(), inp))
    }
}

/// One imaging parameter: the paper's closed form against the ray trace.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct QuantityReport {
    /// snake_case key with unit suffix (the field name in [`DesignReport`]).
    #[serde(skip)]
    pub key: String,
    /// The paper's symbol.
    pub symbol: String,
    /// Unit.
    pub unit: String,
    /// The printed closed form (null where undefined for this design).
    pub closed_form: Option<f64>,
    /// The corrected closed form where the printed one slips.
    pub corrected_closed_form: Option<f64>,
    /// Numerical ray trace (the truth).
    pub ray_traced: Option<f64>,
    /// closed_form - ray_traced.
    pub difference: Option<f64>,
    /// Whether the printed form agrees with the ray trace within [`AGREE_REL`].
    pub agrees: bool,
    /// Why it disagrees (empty when it agrees).
    #[serde(default, skip_serializing_if = "String::is_empty")]
    pub note: String,
}

impl QuantityReport {
    fn new(q: &Quantity) -> QuantityReport {
        let agrees = q.printed_agrees(AGREE_REL);
        let note = if agrees {
            String::new()
        } else if q.ray_traced.is_none() {
            "not defined for this design (no ray-traced value)".into()
        } else {
            let slip = PRINTED_SLIPS
                .iter()
                .find(|(k, _)| {
                    *k == q.key || (k.ends_with('*') && q.key.starts_with(&k[..k.len() - 1]))
                })
                .map_or("", |(_, s)| s);
            format!("DISAGREES: printed formula slips; {slip}")
        };
        QuantityReport {
            key: q.key.to_string(),
            symbol: q.symbol.to_string(),
            unit: q.unit.to_string(),
            closed_form: q.closed_form,
            corrected_closed_form: q.corrected,
            ray_traced: q.ray_traced,
            difference: q.closed_form.zip(q.ray_traced).map(|(a, b)| a - b),
            agrees,
            note,
        }
    }
}

/// What one face's lit line shows on a smooth bore of the design's radius.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct FaceView {
    /// Prism face 0..3.
    pub face: u8,
    /// Bore diameter, mm.
    pub bore_diameter_mm: f64,
    /// Axial range seen by both views, mm (null: not seen by both).
    pub z_mm: Option<[f64; 2]>,
    /// Length of that range in teeth of 10 TPI.
    pub teeth_10tpi: Option<f64>,
}

/// The result of `design` (no subcommand).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DesignReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    pub format_version: u32,
    /// The rig's name.
    pub rig: String,
    /// The structural parameters evaluated.
    pub inputs: DesignInput,
    /// Every imaging parameter, one field per key (`baseline_mm`, `fov_m_mm`, ...).
    #[serde(
        flatten,
        serialize_with = "quantity_map",
        deserialize_with = "quantity_list"
    )]
    pub quantities: Vec<QuantityReport>,
    /// Centre of the right virtual camera, mm.
    pub virtual_camera_right_center_mm: [f64; 3],
    /// Centre of the left virtual camera, mm.
    pub virtual_camera_left_center_mm: [f64; 3],
    /// Keys whose printed closed form disagrees with the ray trace.
    pub disagreements: Vec<String>,
    /// What each face's lit line shows on the design's bore (rig optics with distortion).
    pub face_views: Vec<FaceView>,
}

fn quantity_map<S: serde::Serializer>(qs: &[QuantityReport], s: S) -> Result<S::Ok, S::Error> {
    s.collect_map(qs.iter().map(|q| (q.key.as_str(), q)))
}

/// The quantities back from their map (each key into its report), in the map's order.
fn quantity_list<'de, D: serde::Deserializer<'de>>(d: D) -> Result<Vec<QuantityReport>, D::Error> {
    struct Quantities;
    impl<'de> serde::de::Visitor<'de> for Quantities {
        type Value = Vec<QuantityReport>;
        fn expecting(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
            f.write_str("imaging quantities keyed by name")
        }
        fn visit_map<A: serde::de::MapAccess<'de>>(
            self,
            mut m: A,
        ) -> Result<Self::Value, A::Error> {
            let mut out = Vec::new();
            while let Some((key, mut q)) = m.next_entry::<String, QuantityReport>()? {
                q.key = key;
                out.push(q);
            }
            Ok(out)
        }
    }
    d.deserialize_map(Quantities)
}

/// Evaluates the design: every imaging parameter and what each face sees.
pub fn report(opts: &DesignOptions) -> Result<DesignReport, AppError> {
    let (name, inp) = opts.input()?;
    let qs: Vec<QuantityReport> = evaluate(&inp).iter().map(QuantityReport::new).collect();
    let [o_r, o_l] = virtual_centres(&inp);
    let mut face_views = Vec::new();
    if let Some(p) = &opts.rig {
        let rig = crate::optics::load_rig(p)?;
        let probe = crate::optics::Probe::new(&rig);
        for k in 0..4u8 {
            let z = probe.visible_axial_range(k, inp.r_mm, 0.02);
            face_views.push(FaceView {
                face: k,
                bore_diameter_mm: 2.0 * inp.r_mm,
                z_mm: z,
                teeth_10tpi: z.map(|[z0, z1]| (z1 - z0) / 2.54),
            });
        }
    }
    Ok(DesignReport {
        format_version: format_version(),
        rig: name,
        inputs: inp,
        disagreements: qs
            .iter()
            .filter(|q| !q.agrees)
            .map(|q| q.key.clone())
            .collect(),
        quantities: qs,
        virtual_camera_right_center_mm: [o_r.x, o_r.y, o_r.z],
        virtual_camera_left_center_mm: [o_l.x, o_l.y, o_l.z],
        face_views,
    })
}

/// A sensitivity sweep of one structural parameter.
#[derive(Debug, Clone, PartialEq)]
pub struct SweepOptions {
    /// Parameter to sweep (paper symbol).
    pub param: String,
    /// First value.
    pub from: f64,
    /// Last value.
    pub to: f64,
    /// Number of intervals.
    pub steps: u32,
}

/// One value of the swept parameter.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepRow {
    /// The swept parameter's value (degrees or mm).
    pub value: f64,
    /// Ray-traced value of each imaging parameter, in [`SweepReport::keys`] order.
    pub quantities: Vec<Option<f64>>,
    /// Rate of change of each imaging parameter per unit of the swept one.
    pub rates: Vec<Option<f64>>,
}

/// The result of `design sweep`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SweepReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The swept parameter (paper symbol).
    pub param: String,
    /// Keys of the imaging parameters.
    pub keys: Vec<String>,
    /// One row per value.
    pub rows: Vec<SweepRow>,
    /// Mean absolute rate of each imaging parameter over the rows (null: never defined).
    pub mean_abs_rate: Vec<Option<f64>>,
}

/// Sweeps one structural parameter: every ray-traced imaging parameter and its rate of change.
pub fn sweep(design: &DesignOptions, s: &SweepOptions) -> Result<SweepReport, AppError> {
    let (_, base) = design.input()?;
    if base.param(&s.param).is_none() {
        return Err(AppError::Invalid(format!(
            "--param {}: unknown; expected one of {}",
            s.param,
            PARAM_NAMES.join(", ")
        )));
    }
    if s.steps == 0 || s.to.partial_cmp(&s.from) != Some(std::cmp::Ordering::Greater) {
        return Err(AppError::Invalid(format!(
            "--from {} --to {} --steps {}: need from < to and steps >= 1",
            s.from, s.to, s.steps
        )));
    }
    let keys: Vec<String> = evaluate(&base).iter().map(|q| q.key.to_string()).collect();
    let at = |x: f64| -> Result<Vec<Option<f64>>, AppError> {
        let mut i = base;
        i.set(&s.param, x).map_err(AppError::Invalid)?;
        Ok(evaluate(&i).iter().map(|q| q.ray_traced).collect())
    };
    let step = (s.to - s.from) / s.steps as f64;
    let hstep = step * 1e-3;
    let mut sums = vec![0.0; keys.len()];
    let mut counts = vec![0usize; keys.len()];
    let mut rows = Vec::new();
    for i in 0..=s.steps {
        let x = s.from + step * i as f64;
        let (v, vp, vm) = (at(x)?, at(x + hstep)?, at(x - hstep)?);
        let mut rates = Vec::with_capacity(keys.len());
        for j in 0..keys.len() {
            let rate = vp[j].zip(vm[j]).map(|(p, m)| (p - m) / (2.0 * hstep));
            if let Some(r) = rate {
                sums[j] += r.abs();
                counts[j] += 1;
            }
            rates.push(rate);
        }
        rows.push(SweepRow {
            value: x,
            quantities: v,
            rates,
        });
    }
    Ok(SweepReport {
        format_version: format_version(),
        param: s.param.clone(),
        mean_abs_rate: (0..keys.len())
            .map(|j| (counts[j] > 0).then(|| sums[j] / counts[j] as f64))
            .collect(),
        keys,
        rows,
    })
}

/// Options of `design optimize`.
#[derive(Debug, Clone, PartialEq)]
pub struct OptimizeOptions {
    /// The two pipes, smaller first: `2-7/8,3-1/2` or bore diameters in mm.
    pub pipe: String,
    /// Free structural parameters (paper symbols), comma separated.
    pub free: String,
    /// Teeth of 10 TPI to see on each face in the smaller pipe.
    pub teeth: f64,
    /// Output rig file.
    pub out: PathBuf,
    /// Replace an existing output file.
    pub force: bool,
}

/// The result of `design optimize`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct OptimizeReport {
    /// [`crate::app::output::OUTPUT_FORMAT_VERSION`].
    #[serde(default = "format_version")]
    pub format_version: u32,
    /// The starting rig file.
    pub start_rig: String,
    /// The parameters set free.
    pub free: Vec<String>,
    /// Bore diameters of the smaller and the larger pipe, mm.
    pub bores_mm: [f64; 2],
    /// What was reached, in words.
    pub summary: String,
    /// The rig file written.
    pub out: String,
}

/// Optimises the rig's structure for two pipes and writes the resulting rig file.
pub fn optimize_rig(
    design: &DesignOptions,
    o: &OptimizeOptions,
) -> Result<OptimizeReport, AppError> {
    let rig_path = design.rig.clone().ok_or_else(|| {
        AppError::Invalid("design optimize needs --rig FILE (the starting design)".into())
    })?;
    let rig = crate::optics::load_rig(&rig_path)?;
    if o.out.exists() && !o.force {
        return Err(AppError::exists("", &o.out));
    }
    let pipes: Vec<Pipe> = o
        .pipe
        .split(',')
        .map(|p| Pipe::parse(p.trim()).map_err(AppError::Invalid))
        .collect::<Result<_, _>>()?;
    if pipes.len() != 2 {
        return Err(AppError::Invalid(format!(
            "--pipe {}: expected two pipes, smaller first (e.g. 2-7/8,3-1/2)",
            o.pipe
        )));
    }
    let free: Vec<String> = o.free.split(',').map(|s| s.trim().to_string()).collect();
    let goal = OptimizeGoal {
        small: pipes[0],
        large: pipes[1],
        teeth: o.teeth,
    };
    let result = optimize(&rig, &free, &goal).map_err(AppError::Invalid)?;
    let text = toml::to_string_pretty(&result.rig)?;
    let header = format!(
        "# Written by `threadgauge design optimize` from {} (free: {}).\n# {}\n",
        rig_path.display(),
        free.join(","),
        result.summary
    );
    crate::base::write_atomic(&o.out, format!("{header}{text}").as_bytes()).map_err(|source| {
        AppError::Io {
            context: format!("writing {}", o.out.display()),
            source,
        }
    })?;
    Ok(OptimizeReport {
        format_version: format_version(),
        start_rig: rig_path.display().to_string(),
        free,
        bores_mm: [pipes[0].bore_mm, pipes[1].bore_mm],
        summary: result.summary,
        out: o.out.display().to_string(),
    })
}

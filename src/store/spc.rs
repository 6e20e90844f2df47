//! Statistical process control of one element over the stored inspections: the individuals
//! and moving-range (I-MR) chart, Western Electric rules 1-4, Cp and Cpk, and the chart drawn
//! as SVG.

use super::{Store, StoreError};
use plotters::prelude::*;
use rusqlite::ToSql;
use serde::{Deserialize, Serialize};

/// d2 for moving ranges of two: sigma = MR-bar / d2.
pub const D2: f64 = 1.128;
/// Individuals limits: X-bar +/- 2.66 MR-bar (3 / d2).
pub const E2: f64 = 2.66;
/// Upper limit of the moving range: D4 MR-bar.
pub const D4: f64 = 3.267;

/// The elements that can be charted.
pub const ELEMENTS: [&str; 5] = [
    "lead_1in",
    "cumulative_lead",
    "taper",
    "thread_height",
    "pitch_diameter",
];

/// One point of the series: an inspection's summary value of the element.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct SeriesPoint {
    /// The inspection.
    pub inspection: String,
    /// Its start time.
    pub time: String,
    /// Pipe number.
    pub joint: String,
    /// Operator.
    pub operator: String,
    /// Rig.
    pub rig: String,
    /// Calibration id.
    pub calibration_id: String,
    /// The value.
    pub value: f64,
    /// Nominal, if the spec gives one.
    pub nominal: Option<f64>,
    /// Lower specification limit.
    pub lower: Option<f64>,
    /// Upper specification limit.
    pub upper: Option<f64>,
}

/// Which series to take.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct SeriesQuery {
    /// The element (one of [`ELEMENTS`]).
    pub element: String,
    /// Rig name.
    pub rig: Option<String>,
    /// Started at or after (store time stamp).
    pub since: Option<String>,
    /// Only the last N points.
    pub last: Option<usize>,
}

impl Store {
    /// The summary values of an element over the current (not superseded) inspections,
    /// oldest first.
    pub fn series(&self, q: &SeriesQuery) -> Result<Vec<SeriesPoint>, StoreError> {
        let mut sql = String::from(
            "SELECT i.uuid, i.started_at, i.pipe_number, i.operator, i.rig, i.calibration_id, e.value, e.nominal, e.lower, e.upper
             FROM elements e JOIN inspections i ON i.uuid = e.inspection
             WHERE e.element = ?1 AND e.z_from_mm IS NULL AND e.position IS NULL AND e.section IS NULL
               AND NOT EXISTS (SELECT 1 FROM inspections s WHERE s.supersedes = i.uuid)",
        );
        let mut args: Vec<Box<dyn ToSql>> = vec![Box::new(q.element.clone())];
        if let Some(r) = &q.rig {
            args.push(Box::new(r.clone()));
            sql.push_str(&format!(" AND i.rig = ?{}", args.len()));
        }
        if let Some(s) = &q.since {
            args.push(Box::new(s.clone()));
            sql.push_str(&format!(" AND i.started_at >= ?{}", args.len()));
        }
        sql.push_str(" ORDER BY i.started_at, i.recorded_at");
        let mut st = self.conn.prepare(&sql).map_err(|e| self.sql(e))?;
        let refs: Vec<&dyn ToSql> = args.iter().map(|b| b.as_ref()).collect();
        let rows = st
            .query_map(refs.as_slice(), |r| {
                Ok(SeriesPoint {
                    inspection: r.get(0)?,
                    time: r.get(1)?,
                    joint: r.get(2)?,
                    operator: r.get(3)?,
                    rig: r.get(4)?,
                    calibration_id: r.get(5)?,
                    value: r.get(6)?,
                    nominal: r.get(7)?,
                    lower: r.get(8)?,
                    upper: r.get(9)?,
                })
            })
            .map_err(|e| self.sql(e))?;
        let mut out: Vec<SeriesPoint> = rows.collect::<Result<_, _>>().map_err(|e| self.sql(e))?;
        if let Some(n) = q.last {
            let skip = out.len().saturating_sub(n);
            out.drain(..skip);
        }
        Ok(out)
    }
}

/// A Western Electric rule broken at a point.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct RuleFlag {
    /// Index of the point (0-based) that completes the pattern.
    pub index: usize,
    /// Rule 1-4.
    pub rule: u8,
    /// What the rule says.
    pub text: String,
}

/// The I-MR statistics of a series.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ImrStats {
    /// Points.
    pub n: usize,
    /// Mean of the individuals (centre line).
    pub mean: f64,
    /// Mean moving range.
    pub mr_bar: f64,
    /// Estimated process sigma, MR-bar / 1.128.
    pub sigma: f64,
    /// Upper control limit of the individuals, mean + 2.66 MR-bar.
    pub ucl_x: f64,
    /// Lower control limit of the individuals, mean - 2.66 MR-bar.
    pub lcl_x: f64,
    /// Upper control limit of the moving range, 3.267 MR-bar.
    pub ucl_mr: f64,
    /// The moving ranges (point i against i-1, for i >= 1).
    pub moving_ranges: Vec<f64>,
    /// Lower specification limit (from the points, if they agree).
    pub lsl: Option<f64>,
    /// Upper specification limit.
    pub usl: Option<f64>,
    /// Cp = (USL - LSL) / 6 sigma (both limits and sigma > 0 needed).
    pub cp: Option<f64>,
    /// Cpk = min(USL - mean, mean - LSL) / 3 sigma (one limit suffices).
    pub cpk: Option<f64>,
    /// Western Electric rules broken.
    pub flags: Vec<RuleFlag>,
}

/// Computes the I-MR statistics; `None` for fewer than two points.
pub fn imr(values: &[f64], lsl: Option<f64>, usl: Option<f64>) -> Option<ImrStats> {
    let n = values.len();
    if n < 2 {
        return None;
    }
    let mean = values.iter().sum::<f64>() / n as f64;
    let moving_ranges: Vec<f64> = values.windows(2).map(|w| (w[1] - w[0]).abs()).collect();
    let mr_bar = moving_ranges.iter().sum::<f64>() / moving_ranges.len() as f64;
    let sigma = mr_bar / D2;
    let (cp, cpk) = if sigma > 0.0 {
        let cp = match (lsl, usl) {
            (Some(l), Some(u)) => Some((u - l) / (6.0 * sigma)),
            _ => None,
        };
        let up = usl.map(|u| (u - mean) / (3.0 * sigma));
        let lo = lsl.map(|l| (mean - l) / (3.0 * sigma));
        let cpk = match (up, lo) {
            (Some(a), Some(b)) => Some(a.min(b)),
            (a, b) => a.or(b),
        };
        (cp, cpk)
    } else {
        (None, None)
    };
    Some(ImrStats {
        n,
        mean,
        mr_bar,
        sigma,
        ucl_x: mean + E2 * mr_bar,
        lcl_x: mean - E2 * mr_bar,
        ucl_mr: D4 * mr_bar,
        moving_ranges,
        lsl,
        usl,
        cp,
        cpk,
        flags: western_electric(values, mean, sigma),
    })
}

/// Western Electric rules 1-4 on individuals with centre `mean` and sigma `sigma`: 1, a point
/// beyond 3 sigma; 2, two of three beyond 2 sigma on one side; 3, four of five beyond 1 sigma
/// on one side; 4, eight in a row on one side. A flag is the point that completes a pattern.
pub fn western_electric(values: &[f64], mean: f64, sigma: f64) -> Vec<RuleFlag> {
    let mut out = Vec::new();
    if sigma <= 0.0 {
        return out;
    }
    let z: Vec<f64> = values.iter().map(|v| (v - mean) / sigma).collect();
    let count = |from: usize, to: usize, k: f64, side: f64| {
        z[from..=to].iter().filter(|&&x| x * side > k).count()
    };
    for i in 0..z.len() {
        if z[i].abs() > 3.0 {
            out.push(RuleFlag {
                index: i,
                rule: 1,
                text: "a point beyond 3 sigma".into(),
            });
        }
        let side = if z[i] >= 0.0 { 1.0 } else { -1.0 };
        if i >= 2 && z[i] * side > 2.0 && count(i - 2, i, 2.0, side) >= 2 {
            out.push(RuleFlag {
                index: i,
                rule: 2,
                text: "2 of 3 beyond 2 sigma on one side".into(),
            });
        }
        if i >= 4 && z[i] * side > 1.0 && count(i - 4, i, 1.0, side) >= 4 {
            out.push(RuleFlag {
                index: i,
                rule: 3,
                text: "4 of 5 beyond 1 sigma on one side".into(),
            });
        }
        if i >= 7 && z[i] != 0.0 && z[i - 7..=i].iter().all(|&x| x * side > 0.0) {
            out.push(RuleFlag {
                index: i,
                rule: 4,
                text: "8 in a row on one side of the centre".into(),
            });
        }
    }
    out
}

/// A chart's legend, one line sample (solid or dashed) and label per entry; with `markers`
/// also the point markers and the rule flags explained.
fn draw_legend<DB: DrawingBackend>(
    area: &DrawingArea<DB, plotters::coord::Shift>,
    entries: &[(String, RGBColor, bool)],
    markers: bool,
) -> Result<(), DrawingAreaErrorKind<DB::ErrorType>> {
    let font = ("sans-serif", 14).into_font();
    let (x0, mut y) = (6i32, 60i32);
    for (label, color, dashed) in entries {
        let style = color.stroke_width(2);
        if *dashed {
            area.draw(&plotters::element::DashedPathElement::new(
                vec![(x0, y), (x0 + 28, y)],
                7,
                4,
                style,
            ))?;
        } else {
            area.draw(&PathElement::new(vec![(x0, y), (x0 + 28, y)], style))?;
        }
        area.draw(&Text::new(label.clone(), (x0 + 36, y - 7), font.clone()))?;
        y += 24;
    }
    if !markers {
        return Ok(());
    }
    y += 8;
    area.draw(&Circle::new((x0 + 14, y), 4, BLACK.filled()))?;
    area.draw(&Text::new("inspection", (x0 + 36, y - 7), font.clone()))?;
    y += 24;
    area.draw(&Circle::new((x0 + 14, y), 4, RED.filled()))?;
    area.draw(&Text::new("flagged (WEn:", (x0 + 36, y - 7), font.clone()))?;
    y += 18;
    area.draw(&Text::new(
        "Western Electric rule n)",
        (x0 + 36, y - 7),
        font.clone(),
    ))?;
    Ok(())
}

/// Draws the I-MR chart as SVG text.
pub fn chart_svg(
    element: &str,
    unit: &str,
    points: &[SeriesPoint],
    s: &ImrStats,
) -> Result<String, String> {
    let mut svg = String::new();
    {
        let root = SVGBackend::with_string(&mut svg, (1000, 700)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| e.to_string())?;
        let (top_all, bottom_all) = root.split_vertically(420);
        // The legends in panels of their own, right of the charts (whose x axes line up): a
        // legend never covers a point.
        let (top, legend) = top_all.split_horizontally(800);
        let (bottom, mr_legend) = bottom_all.split_horizontally(800);
        let values: Vec<f64> = points.iter().map(|p| p.value).collect();
        let n = values.len();
        let mut lo = values.iter().cloned().fold(s.lcl_x, f64::min);
        let mut hi = values.iter().cloned().fold(s.ucl_x, f64::max);
        for l in [s.lsl, s.usl].into_iter().flatten() {
            lo = lo.min(l);
            hi = hi.max(l);
        }
        let pad = ((hi - lo) * 0.08).max(1e-9);
        let title = format!("Individuals: {element} ({unit}), n = {n}");
        let mut c = ChartBuilder::on(&top)
            .caption(title, ("sans-serif", 20))
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), (lo - pad)..(hi + pad))
            .map_err(|e| e.to_string())?;
        c.configure_mesh()
            .x_desc("inspection (oldest first)")
            .x_label_formatter(&inspection_label)
            .light_line_style(RGBColor(238, 238, 238))
            .y_desc(unit)
            .draw()
            .map_err(|e| e.to_string())?;
        let x_end = n as f64 - 0.5;
        // Control lines solid, specification limits dashed: told apart by more than colour.
        let mut entries: Vec<(String, RGBColor, bool)> = Vec::new();
        let mut hline = |c: &mut ChartContext<_, _>,
                         y: f64,
                         color: RGBColor,
                         dashed: bool,
                         label: String|
         -> Result<(), String> {
            let style = color.stroke_width(2);
            if dashed {
                c.draw_series(DashedLineSeries::new(
                    vec![(-0.5, y), (x_end, y)],
                    10,
                    6,
                    style,
                ))
                .map_err(|e| e.to_string())?;
            } else {
                c.draw_series(LineSeries::new(vec![(-0.5, y), (x_end, y)], style))
                    .map_err(|e| e.to_string())?;
            }
            entries.push((label, color, dashed));
            Ok(())
        };
        hline(&mut c, s.mean, BLACK, false, format!("CL {:.5}", s.mean))?;
        hline(&mut c, s.ucl_x, RED, false, format!("UCL {:.5}", s.ucl_x))?;
        hline(&mut c, s.lcl_x, RED, false, format!("LCL {:.5}", s.lcl_x))?;
        if let Some(u) = s.usl {
            hline(&mut c, u, BLUE, true, format!("USL {u:.5}"))?;
        }
        if let Some(l) = s.lsl {
            hline(&mut c, l, BLUE, true, format!("LSL {l:.5}"))?;
        }
        c.draw_series(LineSeries::new(
            values.iter().enumerate().map(|(i, v)| (i as f64, *v)),
            BLACK.mix(0.6),
        ))
        .map_err(|e| e.to_string())?;
        let flagged: Vec<usize> = s.flags.iter().map(|f| f.index).collect();
        c.draw_series(values.iter().enumerate().map(|(i, v)| {
            let style = if flagged.contains(&i) {
                RED.filled()
            } else {
                BLACK.filled()
            };
            Circle::new((i as f64, *v), 4, style)
        }))
        .map_err(|e| e.to_string())?;
        for f in &s.flags {
            if let Some(v) = values.get(f.index) {
                c.draw_series(std::iter::once(Text::new(
                    format!("WE{}", f.rule),
                    (f.index as f64, *v),
                    ("sans-serif", 13).into_font().color(&RED),
                )))
                .map_err(|e| e.to_string())?;
            }
        }
        draw_legend(&legend, &entries, true).map_err(|e| e.to_string())?;

        let mr_hi = s.moving_ranges.iter().cloned().fold(s.ucl_mr, f64::max) * 1.1 + 1e-12;
        let mut m = ChartBuilder::on(&bottom)
            .caption(
                format!(
                    "Moving range: MR-bar {:.5}, UCL_MR {:.5}",
                    s.mr_bar, s.ucl_mr
                ),
                ("sans-serif", 18),
            )
            .margin(12)
            .x_label_area_size(30)
            .y_label_area_size(70)
            .build_cartesian_2d(-0.5f64..(n as f64 - 0.5), 0.0..mr_hi)
            .map_err(|e| e.to_string())?;
        m.configure_mesh()
            .x_desc("inspection (oldest first)")
            .x_label_formatter(&inspection_label)
            .light_line_style(RGBColor(238, 238, 238))
            .draw()
            .map_err(|e| e.to_string())?;
        m.draw_series(LineSeries::new(
            vec![(-0.5, s.mr_bar), (x_end, s.mr_bar)],
            BLACK.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?;
        m.draw_series(LineSeries::new(
            vec![(-0.5, s.ucl_mr), (x_end, s.ucl_mr)],
            RED.stroke_width(2),
        ))
        .map_err(|e| e.to_string())?;
        m.draw_series(LineSeries::new(
            s.moving_ranges
                .iter()
                .enumerate()
                .map(|(i, v)| ((i + 1) as f64, *v)),
            BLACK,
        ))
        .map_err(|e| e.to_string())?;
        let mr_entries = [
            (format!("MR-bar {:.5}", s.mr_bar), BLACK, false),
            (format!("UCL_MR {:.5}", s.ucl_mr), RED, false),
        ];
        draw_legend(&mr_legend, &mr_entries, false).map_err(|e| e.to_string())?;
        root.present().map_err(|e| e.to_string())?;
    }
    Ok(svg)
}

/// The series as CSV (the columns SPC tools import).
pub fn series_csv(element: &str, points: &[SeriesPoint]) -> String {
    let f = |v: Option<f64>| v.map(|x| format!("{x}")).unwrap_or_default();
    let mut out = String::from(
        "time,inspection,joint,operator,rig,calibration_id,element,value,nominal,lower,upper\n",
    );
    for p in points {
        out.push_str(&format!(
            "{},{},{},{},{},{},{},{},{},{},{}\n",
            p.time,
            p.inspection,
            csv_field(&p.joint),
            csv_field(&p.operator),
            csv_field(&p.rig),
            p.calibration_id,
            element,
            p.value,
            f(p.nominal),
            f(p.lower),
            f(p.upper)
        ));
    }
    out
}

/// Quotes a CSV field when it needs it.
pub fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

/// An x-axis label: the inspection's number, counted from 1, at whole positions only.
fn inspection_label(x: &f64) -> String {
    if (x - x.round()).abs() < 1e-9 && *x >= 0.0 {
        format!("{}", x.round() as i64 + 1)
    } else {
        String::new()
    }
}

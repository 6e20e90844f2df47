//! The report's plots as SVG text (plotters' SVG backend): lead per tooth with the 1 in
//! windows, cumulative lead, pitch diameter with the taper, thread height per tooth and the four
//! wall profiles. A value outside its tolerance is drawn with a different marker (a cross), not
//! only another colour.

use super::{Band, ReportError, ScanSeries, WallPanel};
use plotters::coord::Shift;
use plotters::prelude::*;

/// Colours of the four prism faces (Okabe-Ito: orange, sky blue, bluish green, reddish purple),
/// the same in the wall panels and on the frame.
pub const FACE_COLOURS: [[u8; 3]; 4] = [
    [230, 159, 0],
    [86, 180, 233],
    [0, 158, 115],
    [204, 121, 167],
];

/// Width and height of a full-width plot, px.
pub const SIZE: (u32, u32) = (960, 330);
/// Size of the 2x2 wall-profile figure, px.
pub const WALLS_SIZE: (u32, u32) = (960, 620);

const FONT: &str = "sans-serif";
const BAND_FILL: RGBColor = RGBColor(205, 228, 250);
const LIMIT: RGBColor = RGBColor(40, 90, 170);
const FAIL: RGBColor = RGBColor(200, 20, 20);
const GRID: RGBColor = RGBColor(225, 225, 225);
const FINE_GRID: RGBColor = RGBColor(248, 248, 248);

type Res<T> = Result<T, String>;

fn err(plot: &'static str) -> impl Fn(String) -> ReportError {
    move |reason| ReportError::Plot { plot, reason }
}

fn s<E: std::fmt::Display>(e: E) -> String {
    e.to_string()
}

/// Range of the values padded by `pad_frac` of their span below and `top_frac` above (room
/// for the legend); a flat range is widened.
fn range_top(values: impl Iterator<Item = f64>, pad_frac: f64, top_frac: f64) -> (f64, f64) {
    let (lo, hi) = range(values, 0.0);
    let span = hi - lo;
    (lo - pad_frac * span, hi + top_frac * span)
}

/// Range of the values padded by `pad_frac` of their span; a flat range is widened.
fn range(values: impl Iterator<Item = f64>, pad_frac: f64) -> (f64, f64) {
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for v in values.filter(|v| v.is_finite()) {
        lo = lo.min(v);
        hi = hi.max(v);
    }
    if !lo.is_finite() {
        return (-1.0, 1.0);
    }
    let span = (hi - lo).max(1e-6 * hi.abs().max(1.0)).max(1e-4);
    (lo - pad_frac * span, hi + pad_frac * span)
}

fn z_range(s: &ScanSeries, extra: &[[f64; 2]]) -> (f64, f64) {
    let zs = s
        .full_crest_mm
        .iter()
        .copied()
        .chain(extra.iter().map(|p| p[0]))
        .chain(s.lead_windows.iter().flat_map(|w| [w.z_from_mm, w.z_to_mm]));
    range(zs, 0.03)
}

fn inside(v: f64, b: &Band) -> bool {
    v >= b.lower && v <= b.upper
}

type Chart<'a, 'b> = ChartContext<
    'a,
    SVGBackend<'b>,
    Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
>;

fn chart<'a, 'b>(
    area: &'a DrawingArea<SVGBackend<'b>, Shift>,
    title: &str,
    x: (f64, f64),
    y: (f64, f64),
    y_desc: &str,
) -> Res<Chart<'a, 'b>> {
    let mut c = ChartBuilder::on(area)
        .caption(title, (FONT, 19))
        .margin(10)
        .x_label_area_size(42)
        .y_label_area_size(72)
        .build_cartesian_2d(x.0..x.1, y.0..y.1)
        .map_err(s)?;
    c.configure_mesh()
        .light_line_style(FINE_GRID)
        .bold_line_style(GRID)
        .x_desc("z from the box face, mm")
        .y_desc(y_desc)
        .label_style((FONT, 14))
        .axis_desc_style((FONT, 15))
        .x_labels(12)
        .y_labels(7)
        .y_label_formatter(&|v| trim_num(*v))
        .draw()
        .map_err(s)?;
    Ok(c)
}

/// An axis number without trailing zeros.
fn trim_num(v: f64) -> String {
    let t = format!("{v:.4}");
    let t = t.trim_end_matches('0').trim_end_matches('.');
    if t == "-0" {
        "0".into()
    } else {
        t.to_string()
    }
}

/// The tolerance band as a shaded strip with its two limit lines.
fn band(c: &mut Chart<'_, '_>, x: (f64, f64), b: &Band, label: &str) -> Res<()> {
    c.draw_series(std::iter::once(Rectangle::new(
        [(x.0, b.lower), (x.1, b.upper)],
        BAND_FILL.filled(),
    )))
    .map_err(s)?
    .label(label.to_string())
    .legend(|(x, y)| Rectangle::new([(x, y - 5), (x + 20, y + 5)], BAND_FILL.filled()));
    for v in [b.lower, b.upper] {
        c.draw_series(LineSeries::new(
            vec![(x.0, v), (x.1, v)],
            LIMIT.stroke_width(1),
        ))
        .map_err(s)?;
    }
    Ok(())
}

fn hline(c: &mut Chart<'_, '_>, x: (f64, f64), y: f64, colour: RGBColor, label: &str) -> Res<()> {
    c.draw_series(LineSeries::new(
        vec![(x.0, y), (x.1, y)],
        colour.stroke_width(1),
    ))
    .map_err(s)?
    .label(label.to_string())
    .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], colour));
    Ok(())
}

/// Points inside the band as filled circles, outside as red crosses (both in the legend).
fn points(
    c: &mut Chart<'_, '_>,
    pts: &[[f64; 2]],
    b: Option<&Band>,
    label: &str,
    colour: RGBColor,
) -> Res<()> {
    let (ok, bad): (Vec<[f64; 2]>, Vec<[f64; 2]>) =
        pts.iter().partition(|p| b.is_none_or(|b| inside(p[1], b)));
    c.draw_series(
        ok.iter()
            .map(|p| Circle::new((p[0], p[1]), 3, colour.filled())),
    )
    .map_err(s)?
    .label(label.to_string())
    .legend(move |(x, y)| Circle::new((x + 10, y), 3, colour.filled()));
    if !bad.is_empty() {
        c.draw_series(
            bad.iter()
                .map(|p| Cross::new((p[0], p[1]), 5, FAIL.stroke_width(2))),
        )
        .map_err(s)?
        .label("outside the tolerance")
        .legend(|(x, y)| Cross::new((x + 10, y), 5, FAIL.stroke_width(2)));
    }
    Ok(())
}

fn legend<'a, 'b: 'a>(c: &mut Chart<'a, 'b>, pos: SeriesLabelPosition) -> Res<()> {
    c.configure_series_labels()
        .position(pos)
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(150, 150, 150))
        .label_font((FONT, 13))
        .draw()
        .map_err(s)
}

fn svg_plot(
    size: (u32, u32),
    draw: impl FnOnce(&DrawingArea<SVGBackend<'_>, Shift>) -> Res<()>,
) -> Res<String> {
    let mut out = String::new();
    {
        let root = SVGBackend::with_string(&mut out, size).into_drawing_area();
        root.fill(&WHITE).map_err(s)?;
        draw(&root)?;
        root.present().map_err(s)?;
    }
    Ok(out)
}

/// Lead error per tooth (sliding 1 in) with the stepped 1 in windows and the tolerance band.
pub fn lead(sr: &ScanSeries) -> Result<String, ReportError> {
    svg_plot(SIZE, |root| {
        let x = z_range(sr, &sr.lead_per_tooth);
        let y = range_top(
            sr.lead_per_tooth
                .iter()
                .map(|p| p[1])
                .chain(sr.lead_windows.iter().map(|w| w.value))
                .chain([sr.lead_band.lower, sr.lead_band.upper, 0.0]),
            0.1,
            0.75,
        );
        let mut c = chart(
            root,
            "Lead error over 1 in, per tooth",
            x,
            y,
            "lead error, mm",
        )?;
        band(&mut c, x, &sr.lead_band, "tolerance")?;
        hline(&mut c, x, 0.0, RGBColor(120, 120, 120), "nominal")?;
        let win = RGBColor(20, 20, 90);
        let mut first = true;
        for w in &sr.lead_windows {
            let style = if inside(w.value, &sr.lead_band) {
                win.stroke_width(4)
            } else {
                FAIL.stroke_width(4)
            };
            let drawn = c
                .draw_series(LineSeries::new(
                    vec![(w.z_from_mm, w.value), (w.z_to_mm, w.value)],
                    style,
                ))
                .map_err(s)?;
            if first {
                drawn.label("1 in window (judged)").legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], win.stroke_width(4))
                });
                first = false;
            }
        }
        points(
            &mut c,
            &sr.lead_per_tooth,
            Some(&sr.lead_band),
            "1 in from each tooth (at its centre)",
            BLACK,
        )?;
        legend(&mut c, SeriesLabelPosition::UpperRight)
    })
    .map_err(err("lead"))
}

/// Each full-crest tooth's departure from the nominal helix through the first one.
pub fn cumulative(sr: &ScanSeries) -> Result<String, ReportError> {
    svg_plot(SIZE, |root| {
        let x = z_range(sr, &sr.cumulative);
        let y = range_top(
            sr.cumulative.iter().map(|p| p[1]).chain([
                sr.cumulative_band.lower,
                sr.cumulative_band.upper,
                0.0,
            ]),
            0.1,
            0.6,
        );
        let title = match sr.cumulative_lead_error_mm {
            Some(v) => format!("Cumulative lead: {v:+.4} mm over the full-crest threads"),
            None => "Cumulative lead (not measured)".into(),
        };
        let mut c = chart(root, &title, x, y, "departure from helix, mm")?;
        band(&mut c, x, &sr.cumulative_band, "tolerance")?;
        hline(&mut c, x, 0.0, RGBColor(120, 120, 120), "nominal helix")?;
        c.draw_series(LineSeries::new(
            sr.cumulative.iter().map(|p| (p[0], p[1])),
            BLACK.mix(0.5),
        ))
        .map_err(s)?;
        points(
            &mut c,
            &sr.cumulative,
            Some(&sr.cumulative_band),
            "full-crest tooth",
            BLACK,
        )?;
        legend(&mut c, SeriesLabelPosition::UpperLeft)
    })
    .map_err(err("cumulative lead"))
}

/// Pitch diameter along z with the fitted taper line and the taper tolerance about it.
pub fn pitch_diameter(sr: &ScanSeries) -> Result<String, ReportError> {
    svg_plot(SIZE, |root| {
        let all: Vec<[f64; 2]> = sr
            .pitch_diameter
            .iter()
            .chain(sr.section_pd[0].iter())
            .chain(sr.section_pd[1].iter())
            .copied()
            .collect();
        let x = z_range(sr, &all);
        // The taper line through the centroid of the combined pitch diameters.
        let pts = if sr.pitch_diameter.is_empty() {
            &all
        } else {
            &sr.pitch_diameter
        };
        let n = pts.len().max(1) as f64;
        let zc = pts.iter().map(|p| p[0]).sum::<f64>() / n;
        let dc = pts.iter().map(|p| p[1]).sum::<f64>() / n;
        // z runs from the box face into the box, where the diameter shrinks.
        let line = |taper: f64, z: f64| dc - taper * 1e-3 * (z - zc);
        let mut ys: Vec<f64> = all.iter().map(|p| p[1]).collect();
        if !pts.is_empty() {
            for t in [sr.taper_band.lower, sr.taper_band.upper] {
                ys.push(line(t, x.0));
                ys.push(line(t, x.1));
            }
        }
        let y = range_top(ys.into_iter(), 0.05, 0.45);
        let mut c = chart(
            root,
            "Pitch diameter along z, fitted taper and its tolerance",
            x,
            y,
            "pitch diameter, mm",
        )?;
        if !pts.is_empty() {
            let tol = RGBColor(110, 150, 210);
            for (k, t) in [sr.taper_band.lower, sr.taper_band.upper]
                .iter()
                .enumerate()
            {
                let d = c
                    .draw_series(LineSeries::new(
                        vec![(x.0, line(*t, x.0)), (x.1, line(*t, x.1))],
                        tol.stroke_width(2),
                    ))
                    .map_err(s)?;
                if k == 0 {
                    d.label(format!(
                        "taper tolerance {:.2}..{:.2} mm/m",
                        sr.taper_band.lower, sr.taper_band.upper
                    ))
                    .legend(move |(x, y)| {
                        PathElement::new(vec![(x, y), (x + 20, y)], tol.stroke_width(2))
                    });
                }
            }
            if let Some(t) = sr.taper_mm_per_m {
                let ok = inside(t, &sr.taper_band);
                let colour = if ok { BLACK } else { FAIL };
                c.draw_series(LineSeries::new(
                    vec![(x.0, line(t, x.0)), (x.1, line(t, x.1))],
                    colour.stroke_width(2),
                ))
                .map_err(s)?
                .label(format!(
                    "fitted taper {t:.3} mm/m{}",
                    if ok { "" } else { " (outside)" }
                ))
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], colour.stroke_width(2))
                });
            }
        }
        let grey = RGBColor(90, 90, 90);
        c.draw_series(
            sr.section_pd[0]
                .iter()
                .map(|p| Circle::new((p[0], p[1]), 4, grey.stroke_width(1))),
        )
        .map_err(s)?
        .label("section 0 (faces 0/2)")
        .legend(move |(x, y)| Circle::new((x + 10, y), 4, grey.stroke_width(1)));
        c.draw_series(
            sr.section_pd[1]
                .iter()
                .map(|p| TriangleMarker::new((p[0], p[1]), 4, grey.stroke_width(1))),
        )
        .map_err(s)?
        .label("section 1 (faces 1/3)")
        .legend(move |(x, y)| TriangleMarker::new((x + 10, y), 4, grey.stroke_width(1)));
        points(&mut c, &sr.pitch_diameter, None, "pitch diameter", BLACK)?;
        legend(&mut c, SeriesLabelPosition::UpperRight)
    })
    .map_err(err("pitch diameter"))
}

/// Thread height per tooth with the nominal and the tolerance band.
pub fn height(sr: &ScanSeries) -> Result<String, ReportError> {
    svg_plot(SIZE, |root| {
        let x = z_range(sr, &sr.heights);
        let y = range_top(
            sr.heights
                .iter()
                .map(|p| p[1])
                .chain([sr.height_band.lower, sr.height_band.upper]),
            0.1,
            0.6,
        );
        let mut c = chart(root, "Thread height per tooth", x, y, "thread height, mm")?;
        band(&mut c, x, &sr.height_band, "tolerance")?;
        hline(
            &mut c,
            x,
            sr.height_nominal_mm,
            RGBColor(120, 120, 120),
            &format!("nominal {:.4} mm", sr.height_nominal_mm),
        )?;
        let [a, b] = sr.full_crest_mm;
        if b > a {
            let fc = RGBColor(150, 150, 150);
            c.draw_series(LineSeries::new(
                vec![(a, y.0), (a, y.1)],
                fc.stroke_width(1),
            ))
            .map_err(s)?
            .label("full-crest threads (from, to)")
            .legend(move |(x, y)| PathElement::new(vec![(x + 10, y - 6), (x + 10, y + 6)], fc));
            c.draw_series(LineSeries::new(
                vec![(b, y.0), (b, y.1)],
                fc.stroke_width(1),
            ))
            .map_err(s)?;
        }
        points(&mut c, &sr.heights, Some(&sr.height_band), "tooth", BLACK)?;
        legend(&mut c, SeriesLabelPosition::UpperRight)
    })
    .map_err(err("thread height"))
}

/// The four wall profiles (radius against z) over the nominal form placed by each wall's fit,
/// 2 x 2.
pub fn walls(panels: &[WallPanel]) -> Result<String, ReportError> {
    svg_plot(WALLS_SIZE, |root| {
        let areas = root.split_evenly((2, 2));
        for (area, p) in areas.iter().zip(panels) {
            let x = range(p.points.iter().chain(&p.form).map(|q| q[0]), 0.02);
            let y = range_top(p.points.iter().chain(&p.form).map(|q| q[1]), 0.06, 0.45);
            let [r, g, b] = FACE_COLOURS[usize::from(p.face) % 4];
            let colour = RGBColor(r, g, b);
            let mut c = ChartBuilder::on(area)
                .caption(format!("Face {}: {}", p.face, p.caption), (FONT, 14))
                .margin(8)
                .x_label_area_size(34)
                .y_label_area_size(62)
                .build_cartesian_2d(x.0..x.1, y.0..y.1)
                .map_err(s)?;
            c.configure_mesh()
                .light_line_style(FINE_GRID)
                .bold_line_style(GRID)
                .x_desc("z, mm (probe frame)")
                .y_desc("radius, mm")
                .label_style((FONT, 12))
                .axis_desc_style((FONT, 13))
                .x_labels(8)
                .y_labels(5)
                .y_label_formatter(&|v| trim_num(*v))
                .draw()
                .map_err(s)?;
            c.draw_series(
                p.points
                    .iter()
                    .map(|q| Circle::new((q[0], q[1]), 1, colour.filled())),
            )
            .map_err(s)?
            .label("measured profile")
            .legend(move |(x, y)| Circle::new((x + 10, y), 3, colour.filled()));
            if !p.form.is_empty() {
                c.draw_series(LineSeries::new(
                    p.form.iter().map(|q| (q[0], q[1])),
                    BLACK.stroke_width(1),
                ))
                .map_err(s)?
                .label("nominal form, placed by the fit")
                .legend(|(x, y)| PathElement::new(vec![(x, y), (x + 20, y)], BLACK));
            }
            legend(&mut c, SeriesLabelPosition::UpperRight)?;
        }
        Ok(())
    })
    .map_err(err("wall profiles"))
}

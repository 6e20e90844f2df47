//! `threadgauge extract`: the laser-line extractor alone on any image.

use super::args;
use crate::app::extract::{extract_image, write_overlay, Channel, ExtractOptions, Family};
use anyhow::{bail, Context};
use clap::Args;
use std::path::PathBuf;

/// Arguments of `extract`.
#[derive(Debug, Args)]
pub struct ExtractArgs {
    /// The image (PNG or JPEG, grey or colour).
    #[arg(value_parser = args::non_empty_path)]
    pub image: PathBuf,
    /// Channel to read: r, g, b or luma (default: where the line stands out most).
    #[arg(long)]
    pub channel: Option<Channel>,
    /// Laser line width (FWHM), pixels (default: estimated from the image).
    #[arg(long, value_parser = args::positive_f64, allow_negative_numbers = true)]
    pub line_width_px: Option<f64>,
    /// Region of interest X,Y,W,H, pixels (default: the whole image).
    #[arg(long, value_parser = args::non_empty_string)]
    pub roi: Option<String>,
    /// Parameter family: photo (any photograph) or rig (the probe's own frames).
    #[arg(long, default_value = "photo", value_parser = args::non_empty_string)]
    pub family: String,
    /// Print one JSON object instead of text.
    #[arg(long)]
    pub json: bool,
    /// Draw the lines over the image into this PNG.
    #[arg(long, value_parser = args::non_empty_path)]
    pub overlay: Option<PathBuf>,
    /// Replace an existing --overlay file.
    #[arg(long)]
    pub force: bool,
}

/// Parses `X,Y,W,H`.
fn parse_roi(s: &str) -> anyhow::Result<[usize; 4]> {
    let v: Vec<usize> = s
        .split(',')
        .map(|p| p.trim().parse::<usize>())
        .collect::<Result<_, _>>()
        .with_context(|| format!("--roi {s:?}: expected X,Y,W,H in whole pixels"))?;
    match v.as_slice() {
        [x, y, w, h] => Ok([*x, *y, *w, *h]),
        _ => bail!(
            "--roi {s:?}: expected four numbers X,Y,W,H, got {}",
            v.len()
        ),
    }
}

/// Runs `extract`.
pub fn run(a: ExtractArgs) -> anyhow::Result<()> {
    let family = match a.family.as_str() {
        "photo" => Family::Photo,
        "rig" => Family::Rig,
        f => bail!("--family {f:?}: expected photo or rig"),
    };
    let opts = ExtractOptions {
        channel: a.channel,
        line_width_px: a.line_width_px,
        roi: a.roi.as_deref().map(parse_roi).transpose()?,
        family,
    };
    let (report, img) = extract_image(&a.image, &opts)?;
    if let Some(out) = &a.overlay {
        write_overlay(&img, &report, out, a.force)?;
    }
    if a.json {
        outln!("{}", serde_json::to_string(&report)?);
    } else {
        outln!(
            "{}: {}x{}, channel {:?}{}, line width {:.2} px{}, {} lines, extract {:.1} ms (auto {:.1}, stages {:.1?}){}",
            report.image,
            report.image_size[0],
            report.image_size[1],
            report.channel,
            if report.channel_auto { " (auto)" } else { "" },
            report.line_width_px,
            if report.line_width_auto { " (estimated)" } else { "" },
            report.lines.len(),
            report.timing_us.extract / 1000.0,
            report.timing_us.auto / 1000.0,
            report.timing_us.stages.map(|v| v / 1000.0),
            if report.work_capped {
                " (work bound hit: small candidates left out)"
            } else {
                ""
            }
        );
        for (k, l) in report.lines.iter().enumerate() {
            let (Some(p0), Some(p1)) = (l.points.first(), l.points.last()) else {
                continue;
            };
            outln!(
                "  line {k}: {} points, ({:.1}, {:.1}) to ({:.1}, {:.1}), width {:.2} px, contrast {:.1} DN",
                l.points.len(),
                p0[0],
                p0[1],
                p1[0],
                p1[1],
                l.width_px,
                l.contrast_dn
            );
        }
    }
    Ok(())
}

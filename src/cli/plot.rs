//! `pgrl plot DIR...`: learning curves (mean ± std over runs) of experiments, PNG or SVG.

use crate::plot::{DEFAULT_HEIGHT, DEFAULT_WIDTH, Format, PlotOptions, load_curve, plot};
use anyhow::{Result, bail};
use clap::Args;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct PlotArgs {
    /// Experiment directories written by `pgrl train` (each with a summary.json).
    #[arg(required = true)]
    pub dirs: Vec<PathBuf>,
    /// Output image, .png or .svg [default: <first DIR>/curves.png].
    #[arg(long)]
    pub out: Option<PathBuf>,
    /// Trailing moving-average window in episodes, applied to the mean and the std band
    /// (0 or 1: raw curves).
    #[arg(long, default_value_t = 1)]
    pub smooth: usize,
    /// Legend labels, comma-separated, one per DIR [default: the config names].
    #[arg(long, value_delimiter = ',')]
    pub labels: Option<Vec<String>>,
    /// Plot title [default: the env name(s)].
    #[arg(long)]
    pub title: Option<String>,
    /// Image width in pixels.
    #[arg(long, default_value_t = DEFAULT_WIDTH, value_parser = clap::value_parser!(u32).range(200..=8192))]
    pub width: u32,
    /// Image height in pixels.
    #[arg(long, default_value_t = DEFAULT_HEIGHT, value_parser = clap::value_parser!(u32).range(150..=8192))]
    pub height: u32,
}

pub fn run(args: PlotArgs) -> Result<i32> {
    let out = args
        .out
        .clone()
        .unwrap_or_else(|| args.dirs[0].join("curves.png"));
    Format::from_path(&out)?;
    if let Some(labels) = &args.labels
        && labels.len() != args.dirs.len()
    {
        bail!(
            "--labels: {} label(s) for {} experiment(s)",
            labels.len(),
            args.dirs.len()
        );
    }
    let mut curves = args
        .dirs
        .iter()
        .map(|d| load_curve(d))
        .collect::<Result<Vec<_>>>()?;
    if let Some(labels) = args.labels {
        for (curve, label) in curves.iter_mut().zip(labels) {
            curve.label = label;
        }
    }
    let opts = PlotOptions {
        out,
        smooth: args.smooth,
        title: args.title,
        width: args.width,
        height: args.height,
    };
    plot(&curves, &opts)?;
    println!("wrote {}", opts.out.display());
    Ok(0)
}

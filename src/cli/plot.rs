//! `pgrl plot DIR...`: learning curves (mean ± std over runs) of experiments, PNG or SVG.

use crate::plot::{DEFAULT_HEIGHT, DEFAULT_WIDTH, Format, PlotOptions, load_metric_curve, plot};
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
    /// What to plot: "return" (the learning curve), or a diagnostic: entropy, actor_loss,
    /// critic_loss, abs_td_error, actor_grad_norm, critic_grad_norm, actor_lr, critic_lr,
    /// entropy_coef (mean ± std over runs, per episode).
    #[arg(long, default_value = "return")]
    pub metric: String,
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
    let out = args.out.clone().unwrap_or_else(|| {
        let name = if args.metric == "return" {
            "curves.png".to_string()
        } else {
            format!("{}.png", args.metric)
        };
        args.dirs[0].join(name)
    });
    let metric = (args.metric != "return").then_some(args.metric.as_str());
    if let Some(name) = metric
        && !crate::diagnostics::NAMES.contains(&name)
    {
        return Err(crate::util::Refused(format!(
            "--metric: unknown metric {name:?} (valid: return, {})",
            crate::diagnostics::NAMES.join(", ")
        ))
        .into());
    }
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
        .map(|d| load_metric_curve(d, metric))
        .collect::<Result<Vec<_>>>()?;
    if let Some(labels) = args.labels {
        for (curve, label) in curves.iter_mut().zip(labels) {
            curve.label = label;
        }
    }
    let title = args
        .title
        .or_else(|| metric.map(|name| format!("{}: {name}", crate::plot::default_title(&curves))));
    let opts = PlotOptions {
        out,
        smooth: args.smooth,
        title,
        y_label: metric.unwrap_or("return (undiscounted)").to_string(),
        width: args.width,
        height: args.height,
    };
    plot(&curves, &opts)?;
    println!("wrote {}", opts.out.display());
    Ok(0)
}

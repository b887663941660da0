//! `pgrl plot DIR...`: learning curves of experiments (mean ± std over runs, or a bootstrap
//! interval of the mean or of the IQM), PNG or SVG.

use crate::plot::{
    Curve, DEFAULT_HEIGHT, DEFAULT_WIDTH, Format, PlotOptions, load_metric_curve, plot,
};
use crate::util::mean_std;
use anyhow::{Result, bail};
use clap::Args;
use clap::builder::TypedValueParser;
use std::path::{Path, PathBuf};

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
    /// The shaded band: "std" (±1 population std over runs, around the mean), "ci" (95 %
    /// bootstrap interval of the mean) or "iqm" (the line is the interquartile mean over
    /// runs, the band its 95 % bootstrap interval). With ci and iqm the trailing smoothing
    /// applies to each run's returns before the statistics; returns only.
    #[arg(long, default_value = "std", value_parser = ["std", "ci", "iqm"])]
    pub band: String,
    /// Bootstrap replicates per episode for --band ci / iqm.
    #[arg(long, default_value_t = crate::compare::CURVE_REPS, value_parser = clap::value_parser!(u64).range(1..=1_000_000).map(|v| v as usize))]
    pub reps: usize,
    /// Seed of the bootstrap for --band ci / iqm (the same seed gives the same figure).
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// The x axis: "episodes" (one point per episode) or "env-steps" (each run's return of
    /// the last episode it finished by then, on a common grid of env steps up to the fewest
    /// steps any run took, as `pgrl compare --x env-steps`); returns only.
    #[arg(long, default_value = "episodes", value_parser = ["episodes", "env-steps"])]
    pub x: String,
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
        return Err(crate::error::Refused(format!(
            "--metric: unknown metric {name:?} (valid: return, {})",
            crate::diagnostics::NAMES.join(", ")
        ))
        .into());
    }
    if args.band != "std" && metric.is_some() {
        return Err(crate::error::Refused(format!(
            "--band {}: intervals are drawn for the return only, not for --metric {}",
            args.band, args.metric
        ))
        .into());
    }
    let steps = args.x == "env-steps";
    if steps && metric.is_some() {
        return Err(crate::error::Refused(format!(
            "--x env-steps: the step axis is drawn for the return only, not for --metric {}",
            args.metric
        ))
        .into());
    }
    Format::from_path(&out).map_err(|e| crate::error::Refused(format!("--out {e:#}")))?;
    if let Some(labels) = &args.labels
        && labels.len() != args.dirs.len()
    {
        return Err(crate::error::Refused(format!(
            "--labels: {} label(s) for {} experiment(s)",
            labels.len(),
            args.dirs.len()
        ))
        .into());
    }
    let mut curves = args
        .dirs
        .iter()
        .map(|d| load_metric_curve(d, metric).map_err(crate::error::refused))
        .collect::<Result<Vec<_>>>()?;
    if let Some(labels) = args.labels {
        for (curve, label) in curves.iter_mut().zip(labels) {
            curve.label = label;
        }
    }
    let mut smooth = args.smooth;
    let mut band_note = None;
    let center = match args.band.as_str() {
        "ci" => Some(crate::stats::Center::Mean),
        "iqm" => Some(crate::stats::Center::Iqm),
        _ => None,
    };
    if steps {
        for (k, (curve, dir)) in curves.iter_mut().zip(&args.dirs).enumerate() {
            let mut rng = crate::rng::stream(args.seed, k as u64);
            set_step_axis(curve, dir, smooth, center.map(|c| (c, args.reps, &mut rng)))?;
        }
    }
    if steps && args.band == "std" {
        // Each run's returns were smoothed before the resampling.
        smooth = 1;
        if args.smooth > 1 {
            band_note = Some(format!(
                "shaded: ±1 std over runs, each run's return smoothed over {} episodes first",
                args.smooth
            ));
        }
    } else if args.band != "std" {
        let center = if args.band == "ci" {
            crate::stats::Center::Mean
        } else {
            crate::stats::Center::Iqm
        };
        if !steps {
            for (k, (curve, dir)) in curves.iter_mut().zip(&args.dirs).enumerate() {
                let mut rng = crate::rng::stream(args.seed, k as u64);
                crate::plot::set_interval_band(curve, dir, center, smooth, args.reps, &mut rng)?;
            }
        }
        // The runs' returns were smoothed before the statistics.
        smooth = 1;
        band_note = Some(match center {
            crate::stats::Center::Mean => {
                "line: mean; shaded: 95 % bootstrap CI of the mean".to_string()
            }
            crate::stats::Center::Iqm => {
                "line: IQM; shaded: 95 % bootstrap CI of the IQM".to_string()
            }
        });
    }
    let title = args
        .title
        .or_else(|| metric.map(|name| format!("{}: {name}", crate::plot::default_title(&curves))));
    let opts = PlotOptions {
        out,
        smooth,
        title,
        y_label: match (metric, args.smooth) {
            (Some(name), _) => name.to_string(),
            (None, w) if w > 1 && band_note.is_some() => {
                format!("return (trailing mean over {w} episodes per run)")
            }
            (None, _) => "return (undiscounted)".to_string(),
        },
        x_label: if steps { "env steps" } else { "episode" }.to_string(),
        band_note,
        width: args.width,
        height: args.height,
    };
    plot(&curves, &opts)?;
    println!("wrote {}", opts.out.display());
    Ok(0)
}

/// Puts a curve on an env-step axis: each run's (smoothed) return of the last episode it
/// finished by each step of a common grid (`compare::step_columns`), then per point the
/// mean ± population std over the runs, or with `interval` the mean or IQM and its
/// bootstrap interval.
fn set_step_axis(
    curve: &mut Curve,
    dir: &Path,
    smooth: usize,
    interval: Option<(crate::stats::Center, usize, &mut crate::rng::PgrlRng)>,
) -> Result<()> {
    let runs: Vec<_> = crate::metrics::load_run_curves(dir)?
        .into_iter()
        .filter(|r| r.error.is_none())
        .collect();
    let (x, columns) = crate::compare::step_columns(&runs.iter().collect::<Vec<_>>(), smooth);
    if x.is_empty() {
        bail!("{}: no run has finished an episode", dir.display());
    }
    curve.runs = runs.len();
    match interval {
        None => {
            (curve.mean, curve.std) = columns.iter().map(|c| mean_std(c)).unzip();
            curve.band = None;
        }
        Some((center, reps, rng)) => {
            let [line, lo, hi] = crate::stats::curve_with_interval(&columns, center, reps, rng);
            curve.std = vec![0.0; line.len()];
            curve.mean = line;
            curve.band = Some((lo, hi));
        }
    }
    curve.x = x;
    Ok(())
}

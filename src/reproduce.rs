//! `pgrl reproduce`: train the reference study's six final configurations (and, with
//! `--tuned`, pgrl's tuned ones), evaluate the saved policies greedily, and write a report
//! (`REPORT.md`, `report.json`, one learning-curve figure per env) that sets pgrl's
//! figures beside the study's and the known optima.

use crate::config::{Config, EnvSource};
use crate::env::GridSolution;
use crate::env::cat_monsters::solve_cat_monsters;
use crate::eval::{evaluate_runs, run_dirs_with_checkpoints};
use crate::experiment::SUMMARY_FILE;
use crate::experiment::{add_wall_time, ensure_experiment, wall_time};
use crate::metrics::Summary;
use crate::plot::{self, PlotOptions};
use crate::train::{self, TrainOptions};
use crate::util::{mean_std, read_json, write_atomic, write_json_atomic};
use anyhow::{Context, Result};
use serde::{Deserialize, Serialize};
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The six env × algorithm pairs, in report order, with the study's reported final return.
pub const PAIRS: [(&str, &str, Option<f64>); 6] = [
    ("cat-monsters", "reinforce", Some(6.82)),
    ("cat-monsters", "actor-critic", Some(7.61)),
    ("acrobot", "reinforce", Some(-88.76)),
    ("acrobot", "actor-critic", Some(-85.51)),
    ("cartpole", "reinforce", Some(83.21)),
    ("cartpole", "actor-critic", None),
];

/// Greedy-evaluation episodes per run (the standard error of a Cat-vs-Monsters mean
/// return over 1000 episodes is ~0.1).
pub const EVAL_EPISODES: usize = 1000;
/// Seed of the evaluation episodes (the same for every run and config).
pub const EVAL_SEED: u64 = 12345;

/// Which configs a report covers.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// `configs/<env>-<algo>.json`: the study's final settings.
    Study,
    /// `configs/tuned/<env>-<algo>.json`: settings found with `pgrl sweep`.
    Tuned,
}

impl Variant {
    pub fn config_path(self, configs: &Path, env: &str, algo: &str) -> PathBuf {
        match self {
            Self::Study => configs.join(format!("{env}-{algo}.json")),
            Self::Tuned => configs.join("tuned").join(format!("{env}-{algo}.json")),
        }
    }
}

/// How to run the reproduction.
#[derive(Debug, Clone)]
pub struct ReproduceOptions {
    /// Where `configs/` is.
    pub configs: PathBuf,
    pub out: PathBuf,
    pub variants: Vec<Variant>,
    /// `--set` style overrides applied to every config (runs, episodes, device, ...).
    pub overrides: Vec<String>,
    pub train: TrainOptions,
    /// Moving-average window of the figures.
    pub smooth: usize,
    /// Greedy-evaluation episodes per run.
    pub eval_episodes: usize,
    /// Train nothing: report what the directory holds.
    pub report_only: bool,
}

/// One row of the report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    pub env: String,
    pub algorithm: String,
    pub variant: Variant,
    pub config: String,
    pub study: Option<f64>,
    pub runs: usize,
    pub episodes: usize,
    /// Over the runs that did not fail; `None` if every run failed.
    pub final_mean: Option<f64>,
    pub final_std: Option<f64>,
    /// The 95 % bootstrap interval of `final_mean`, the IQM of the per-run figures and its
    /// interval (`summary.json`).
    #[serde(flatten)]
    pub intervals: crate::metrics::FinalIntervals,
    /// Mean over runs of the greedy policy's mean return over `eval_episodes` episodes.
    pub greedy_mean: f64,
    pub greedy_std: f64,
    /// The known optimum of the expected return (none for Acrobot).
    pub optimum: Option<f64>,
    /// Cat-vs-Monsters: runs whose greedy policy is optimal in every cell the optimal
    /// policy reaches.
    pub greedy_optimal_runs: Option<usize>,
    /// Cat-vs-Monsters: per run, the number of those cells where the greedy action is not
    /// optimal.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub greedy_cells_off: Vec<usize>,
    pub wall_seconds: f64,
    pub env_steps: u64,
    /// Env steps per second of one run (steps over the runs' summed run time).
    pub steps_per_second: f64,
    /// Runs that failed (e.g. diverged), with their messages.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<String>,
}

/// `report.json`.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    pub rows: Vec<Row>,
    /// Wall time of the whole reproduction (every invocation, all configs).
    pub wall_seconds: f64,
    pub figures: Vec<String>,
    pub interrupted: bool,
}

/// The resolved configs of a reproduction, in report order.
pub fn resolve_configs(options: &ReproduceOptions) -> Result<Vec<(Variant, Config, Option<f64>)>> {
    let mut out = Vec::new();
    for &variant in &options.variants {
        for (env, algo, study) in PAIRS {
            let path = variant.config_path(&options.configs, env, algo);
            // Not every pair has tuned settings yet: the report lists the missing ones.
            if variant == Variant::Tuned && !path.exists() {
                continue;
            }
            let config = Config::load(&path)?
                .with_overrides(&options.overrides)
                .with_context(|| format!("{}", path.display()))?;
            out.push((variant, config, study));
        }
    }
    Ok(out)
}

/// Trains every config (continuing earlier invocations' checkpoints), evaluates, reports.
/// Stops early (with what is done) on Ctrl-C.
pub fn reproduce(options: &ReproduceOptions) -> Result<Report> {
    let configs = resolve_configs(options)?;
    // One writer: the report directory is locked, and each experiment while it trains.
    let _lock = crate::experiment::DirLock::acquire(&options.out)?;
    let mut interrupted = false;
    let to_train = if options.report_only {
        &[][..]
    } else {
        &configs[..]
    };
    for (_, config, _) in to_train {
        let dir = options.out.join(&config.name);
        let _experiment_lock = crate::experiment::DirLock::acquire(&dir)?;
        ensure_experiment(&dir, config)?;
        let start = Instant::now();
        let outcome = train::run_experiment(&dir, config, &options.train)?;
        if !outcome.all_already_done() {
            add_wall_time(&dir, start.elapsed().as_secs_f64())?;
        }
        if outcome.stopped() {
            interrupted = true;
            break;
        }
    }
    let solution = solve_cat_monsters(1e-12);
    let mut rows = Vec::new();
    for (variant, config, study) in &configs {
        let dir = options.out.join(&config.name);
        if dir.join(SUMMARY_FILE).exists() {
            rows.push(row(
                &dir,
                *variant,
                config,
                *study,
                &solution,
                options.eval_episodes,
                options.train.jobs,
            )?);
        }
    }
    let figures = draw_figures(&options.out, &configs, options.smooth)?;
    let wall_seconds = configs
        .iter()
        .map(|(_, c, _)| wall_time(&options.out.join(&c.name)))
        .collect::<Result<Vec<_>>>()?
        .into_iter()
        .flatten()
        .sum();
    let report = Report {
        rows,
        wall_seconds,
        figures,
        interrupted,
    };
    write_json_atomic(&options.out.join("report.json"), &report)?;
    write_atomic(
        &options.out.join("REPORT.md"),
        report.markdown(options).as_bytes(),
    )?;
    Ok(report)
}

/// The report row of one trained experiment (greedy evaluation included).
fn row(
    dir: &Path,
    variant: Variant,
    config: &Config,
    study: Option<f64>,
    solution: &GridSolution,
    eval_episodes: usize,
    jobs: usize,
) -> Result<Row> {
    let summary: Summary = match crate::train::summary_from_files(dir, config)? {
        Some(summary) => summary,
        None => read_json(&dir.join(SUMMARY_FILE))?,
    };
    let mut greedy = Vec::new();
    let mut cells_off = Vec::new();
    let run_dirs = run_dirs_with_checkpoints(dir)?;
    for eval in evaluate_runs(config, &run_dirs, eval_episodes, true, EVAL_SEED, jobs)? {
        greedy.push(eval.mean_return);
        if let Some(policy) = &eval.grid_policy {
            cells_off.push(solution.mismatched_cells(policy).len());
        }
    }
    let (greedy_mean, greedy_std) = mean_std(&greedy);
    let is_cat = matches!(config.env.source(), EnvSource::Named(n) if n == "cat-monsters");
    let optimum = config.env.references().first().map(|r| r.value);
    Ok(Row {
        env: config.env.label(),
        algorithm: config.algorithm.as_str().to_string(),
        variant,
        config: config.name.clone(),
        study,
        runs: summary.runs.len(),
        episodes: summary.runs.iter().map(|r| r.episodes).max().unwrap_or(0),
        final_mean: summary.final_mean,
        final_std: summary.final_std,
        intervals: summary.intervals,
        greedy_mean,
        greedy_std,
        optimum,
        greedy_optimal_runs: is_cat.then(|| cells_off.iter().filter(|&&n| n == 0).count()),
        greedy_cells_off: cells_off,
        wall_seconds: wall_time(dir)?.unwrap_or(summary.wall_seconds),
        env_steps: summary.env_steps,
        steps_per_second: summary.env_steps as f64 / summary.wall_seconds.max(1e-9),
        errors: summary
            .failed_runs
            .iter()
            .map(|f| format!("run {} (episode {}): {}", f.run, f.episode, f.error))
            .collect(),
    })
}

/// One figure per env: every trained config of that env (both algorithms, each variant).
fn draw_figures(
    out: &Path,
    configs: &[(Variant, Config, Option<f64>)],
    smooth: usize,
) -> Result<Vec<String>> {
    let mut figures = Vec::new();
    // The envs of the configs, in the order they first appear.
    let mut envs: Vec<String> = Vec::new();
    for (_, config, _) in configs {
        if !envs.contains(&config.env.label()) {
            envs.push(config.env.label());
        }
    }
    for env in &envs {
        let mut curves = Vec::new();
        for (variant, config, _) in configs {
            let dir = out.join(&config.name);
            if config.env.label() == *env && dir.join(SUMMARY_FILE).exists() {
                let mut curve = plot::load_curve(&dir)?;
                curve.label = match variant {
                    Variant::Study => format!("{} (study config)", config.algorithm.as_str()),
                    Variant::Tuned => format!("{} (tuned)", config.algorithm.as_str()),
                };
                curves.push(curve);
            }
        }
        if curves.is_empty() {
            continue;
        }
        let file = format!("{env}.png");
        plot::plot(
            &curves,
            &PlotOptions {
                out: out.join(&file),
                smooth,
                title: Some(format!(
                    "{}: mean return over runs (±1 std shaded, {smooth}-episode moving average)",
                    plot::env_title(env)
                )),
                y_label: "return (undiscounted)".to_string(),
                x_label: "episode".to_string(),
                band_note: None,
                width: 1024,
                height: 640,
            },
        )?;
        figures.push(file);
    }
    Ok(figures)
}

fn opt(v: Option<f64>, digits: usize) -> String {
    v.map_or("–".to_string(), |v| format!("{v:.digits$}"))
}

impl Report {
    /// `REPORT.md`.
    pub fn markdown(&self, options: &ReproduceOptions) -> String {
        let mut out = String::from("# pgrl reproduction of the reference study\n\n");
        if self.interrupted {
            out.push_str("**Interrupted**: the table holds what was trained so far; run the same command again to continue.\n\n");
        }
        out.push_str(&format!(
            "Command: `pgrl reproduce --out {}{}{}` — total wall time {:.0} s ({:.1} min), {} jobs.\n\n",
            options.out.display(),
            match (
                options.variants.contains(&Variant::Study),
                options.variants.contains(&Variant::Tuned),
            ) {
                (true, true) => " --tuned",
                (false, true) => " --tuned-only",
                _ => "",
            },
            options
                .overrides
                .iter()
                .map(|o| format!(" --set {o}"))
                .collect::<String>(),
            self.wall_seconds,
            self.wall_seconds / 60.0,
            options.train.jobs,
        ));
        out.push_str(&format!(
            "Final = mean over runs of each run's mean undiscounted return over its last 100 episodes (± population std over runs), with the 95 % bootstrap interval of that mean; \
             IQM = the interquartile mean of the same per-run figures (the mean of their middle half), with its interval (`pgrl compare` compares experiments). \
             Greedy = the saved policies (end of training) acting greedily for {} episodes each, mean (± std) over runs. \
             Optimum: Cat-vs-Monsters = the optimal policy's expected return from `pgrl solve cat-monsters`; CartPole = the 500-step cap; \
             Acrobot has no exactly known optimum. Cat-vs-Monsters \"optimal greedy\" counts the runs whose greedy action is optimal in every one of the 15 cells the optimal policy reaches from the start (\"cells off\": per run, how many are not). \
             Env steps/s is per run (one core).\n\n",
            options.eval_episodes
        ));
        out.push_str("| env | algorithm | config | study | pgrl final | 95 % CI | IQM [95 % CI] | greedy | optimum | optimal greedy | runs × episodes | wall s | env steps/s |\n");
        out.push_str("|---|---|---|---:|---:|---:|---:|---:|---:|---:|---|---:|---:|\n");
        for r in &self.rows {
            out.push_str(&format!(
                "| {} | {} | {} | {} | {} | {} | {} | {:.2} ± {:.2} | {} | {} | {} × {} | {:.0} | {:.0} |\n",
                plot::env_title(&r.env),
                r.algorithm,
                r.config,
                r.study
                    .map_or("not reported".to_string(), |s| format!("{s:.2}")),
                match (r.final_mean, r.final_std) {
                    (Some(m), Some(s)) if r.errors.is_empty() => format!("{m:.2} ± {s:.2}"),
                    (Some(m), Some(s)) => format!(
                        "{m:.2} ± {s:.2} over {} of {} runs ({} failed)",
                        r.runs - r.errors.len(),
                        r.runs,
                        r.errors.len()
                    ),
                    _ => "all runs failed".to_string(),
                },
                r.intervals.cells().0,
                r.intervals.cells().1,
                r.greedy_mean,
                r.greedy_std,
                opt(r.optimum, 2),
                r.greedy_optimal_runs.map_or("–".to_string(), |n| format!(
                    "{n}/{} (cells off: {})",
                    r.runs,
                    r.greedy_cells_off
                        .iter()
                        .map(|c| c.to_string())
                        .collect::<Vec<_>>()
                        .join(",")
                )),
                r.runs,
                r.episodes,
                r.wall_seconds,
                r.steps_per_second,
            ));
        }
        if options.variants.contains(&Variant::Tuned) {
            let missing: Vec<String> = PAIRS
                .iter()
                .filter(|(env, algo, _)| {
                    !Variant::Tuned
                        .config_path(&options.configs, env, algo)
                        .exists()
                })
                .map(|(env, algo, _)| format!("{env}-{algo}"))
                .collect();
            if !missing.is_empty() {
                out.push_str(&format!(
                    "\nNo tuned config shipped (yet) for: {}.\n",
                    missing.join(", ")
                ));
            }
        }
        let errors: Vec<String> = self
            .rows
            .iter()
            .flat_map(|r| r.errors.iter().map(move |e| format!("- {}: {e}", r.config)))
            .collect();
        if !errors.is_empty() {
            out.push_str(&format!("\nFailed runs:\n{}\n", errors.join("\n")));
        }
        out.push('\n');
        for figure in &self.figures {
            out.push_str(&format!("![{figure}]({figure})\n\n"));
        }
        out
    }
}

//! `pgrl bench`: throughput table for the shipped configs (single-threaded).

use crate::bench::peak::{self, Peak};
use crate::bench::{BenchRow, CohortBenchRow, bench_cohort, bench_config};
use crate::config::Config;
use crate::device::DeviceKind;
use crate::experiment::CONFIG_FILE;
use crate::util::write_json_atomic;
use anyhow::Result;
use clap::Args;
use serde::Serialize;
use std::path::PathBuf;

#[derive(Debug, Args)]
pub struct BenchArgs {
    /// Devices to measure (default: both).
    #[arg(long, value_enum)]
    pub device: Vec<DeviceKind>,
    /// Configs to measure (default: the six in configs/).
    #[arg(long)]
    pub config: Vec<PathBuf>,
    /// Env steps per measurement (more = steadier, slower).
    #[arg(long, default_value_t = 20_000)]
    pub steps: u64,
    /// Where to write the results.
    #[arg(long, default_value = "bench.json")]
    pub out: PathBuf,
    /// Print the results as JSON instead of a table.
    #[arg(long)]
    pub json: bool,
    /// Also measure training cohorts of these numbers of runs trained together (e.g.
    /// 1,5,23).
    #[arg(long, value_delimiter = ',', alias = "batch-runs")]
    pub cohort_runs: Vec<usize>,
    /// Start from a trained experiment directory's checkpoints (run k's for run k) and its
    /// config, instead of fresh networks: late training can run at another speed than the
    /// first steps.
    #[arg(long, value_name = "DIR", conflicts_with = "config")]
    pub from: Option<PathBuf>,
    /// Override a field of every measured config, as `pgrl train --set` (e.g.
    /// actor_optimizer.max_grad_norm=0.5, to measure what an option costs).
    #[arg(long = "set", value_name = "KEY=VALUE")]
    pub set: Vec<String>,
}

/// What `pgrl bench` writes.
#[derive(Debug, Serialize)]
struct BenchReport {
    /// One core's measured FMA peak, the yardstick of the rows' `update_gflops`.
    peak: Peak,
    rows: Vec<BenchRow>,
    #[serde(skip_serializing_if = "Vec::is_empty")]
    cohorts: Vec<CohortBenchRow>,
}

const SHIPPED: [&str; 6] = [
    "cat-monsters-reinforce",
    "cat-monsters-actor-critic",
    "acrobot-reinforce",
    "acrobot-actor-critic",
    "cartpole-reinforce",
    "cartpole-actor-critic",
];

pub fn run(args: BenchArgs) -> Result<i32> {
    let devices = if args.device.is_empty() {
        vec![DeviceKind::Ndarray, DeviceKind::Flex]
    } else {
        args.device.clone()
    };
    let configs = if let Some(dir) = &args.from {
        vec![dir.join(CONFIG_FILE)]
    } else if args.config.is_empty() {
        SHIPPED
            .iter()
            .map(|n| PathBuf::from(format!("configs/{n}.json")))
            .collect()
    } else {
        args.config.clone()
    };
    if args.cohort_runs.contains(&0) {
        return Err(
            crate::error::Refused("--cohort-runs: a cohort needs at least one run".into()).into(),
        );
    }
    let configs = configs
        .iter()
        .map(|path| Config::load(path)?.with_overrides(&args.set))
        .collect::<Result<Vec<_>>>()?;
    let peak = peak::measure(0.5);
    let mut rows: Vec<BenchRow> = Vec::new();
    if !args.json {
        println!(
            "one core's FMA peak (measured, {}): {:.1} GFLOP/s\n",
            peak.kind, peak.gflops
        );
        println!(
            "{:<28} {:>8} {:>12} {:>12} {:>12} {:>12} {:>8} {:>7} {:>12}",
            "config",
            "device",
            "env st/s",
            "rollout st/s",
            "train st/s",
            "µs/update",
            "ep len",
            "update",
            "GFLOP/s"
        );
    }
    for config in &configs {
        for &device in &devices {
            let row = bench_config(config, device, args.steps, args.from.as_deref())?;
            if !args.json {
                let rate = row.update_gflops.map_or("–".to_string(), |g| {
                    format!("{g:.2} ({:.1}%)", 100.0 * g / peak.gflops)
                });
                println!(
                    "{:<28} {:>8} {:>12.0} {:>12.0} {:>12.0} {:>12.1} {:>8.1} {:>6.1}% {:>12}",
                    row.config,
                    row.device,
                    row.env_steps_per_second,
                    row.rollout_steps_per_second,
                    row.train_steps_per_second,
                    row.us_per_update,
                    row.mean_episode_length,
                    100.0 * row.update_share,
                    rate
                );
            }
            rows.push(row);
        }
    }
    let mut cohorts = Vec::new();
    if !args.cohort_runs.is_empty() && !args.json {
        println!(
            "\n{:<28} {:>8} {:>6} {:>12} {:>14}",
            "cohort config", "device", "runs", "train st/s", "µs/step"
        );
    }
    for config in configs.iter().filter(|_| !args.cohort_runs.is_empty()) {
        for &device in &devices {
            for &runs in &args.cohort_runs {
                let row = bench_cohort(config, device, runs, args.steps, args.from.as_deref())?;
                if !args.json {
                    println!(
                        "{:<28} {:>8} {:>6} {:>12.0} {:>14.1}",
                        row.config,
                        row.device,
                        row.runs,
                        row.train_steps_per_second,
                        row.us_per_cohort_step
                    );
                }
                cohorts.push(row);
            }
        }
    }
    let report = BenchReport {
        peak,
        rows,
        cohorts,
    };
    write_json_atomic(&args.out, &report)?;
    if args.json {
        println!("{}", serde_json::to_string_pretty(&report)?);
    }
    Ok(0)
}

//! A comparison as Markdown, what `pgrl compare` prints.

use super::scoring::{Comparison, Interval, MAX_RUNS_NEEDED};
use crate::stats::{self};

/// A figure with a value and interval: "12.34 [10.00, 14.00]" (or just the value).
pub(super) fn fmt_interval(i: &Interval) -> String {
    match i.ci {
        Some([lo, hi]) => format!("{:.2} [{lo:.2}, {hi:.2}]", i.value),
        None => format!("{:.2}", i.value),
    }
}

pub(super) fn fmt_p(p: Option<f64>) -> String {
    match p {
        None => "–".to_string(),
        Some(p) if p < 1e-4 => format!("{p:.1e}"),
        Some(p) => format!("{p:.4}"),
    }
}

pub(super) fn fmt_needed(n: Option<Option<usize>>) -> String {
    match n {
        None => String::new(),
        Some(None) => format!("> {MAX_RUNS_NEEDED} (or no spread)"),
        Some(Some(n)) => n.to_string(),
    }
}

impl Comparison {
    /// The comparison as Markdown (what `pgrl compare` prints).
    pub fn markdown(&self) -> String {
        let mut out = String::from("# Comparison\n\n");
        out.push_str(&format!(
            "Score: {}. Intervals: {:.0} % percentile bootstrap over runs ({} replicates, seed {}). IQM = the mean of the middle half of the runs' scores; std = population std over runs.\n\n",
            self.metric,
            self.confidence * 100.0,
            self.reps,
            self.seed
        ));
        let gap = self.experiments.iter().any(|e| e.optimality_gap.is_some());
        out.push_str("| experiment | runs | mean [95 % CI] | median [95 % CI] | IQM [95 % CI] | std | worst |");
        out.push_str(if gap {
            " optimality gap [95 % CI] |\n"
        } else {
            "\n"
        });
        out.push_str("|---|---:|---:|---:|---:|---:|---:|");
        out.push_str(if gap { "---:|\n" } else { "\n" });
        for e in &self.experiments {
            let failed = if e.failed_runs.is_empty() {
                String::new()
            } else {
                format!(" (+{} failed)", e.failed_runs.len())
            };
            out.push_str(&format!(
                "| {} | {}{failed} | {} | {} | {} | {:.2} | {:.2} |",
                e.name,
                e.runs,
                fmt_interval(&e.mean),
                fmt_interval(&e.median),
                fmt_interval(&e.iqm),
                e.std,
                e.worst
            ));
            if gap {
                out.push_str(&match &e.optimality_gap {
                    Some(g) => format!(
                        " {} (optimum {:.2}) |\n",
                        fmt_interval(g),
                        e.optimum.unwrap_or(f64::NAN)
                    ),
                    None => " – |\n".to_string(),
                });
            } else {
                out.push('\n');
            }
        }
        if !self.pairs.is_empty() {
            out.push_str("\n## Pairs\n\n");
            for p in &self.pairs {
                let test = if p.paired {
                    format!(
                        "paired by seed: mean difference {}, exact sign test p = {}",
                        fmt_interval(&p.mean_difference),
                        fmt_p(p.p_value)
                    )
                } else {
                    format!(
                        "different seeds: mean difference {}, Welch t-test p = {}",
                        fmt_interval(&p.mean_difference),
                        fmt_p(p.p_value)
                    )
                };
                out.push_str(&format!("- {}; {test}\n", p.verdict));
            }
        }
        if let Some(delta) = self.power_delta {
            out.push_str(&format!(
                "\n## Seeds needed\n\nRuns each config would need for a two-sided Welch t-test (α = {}) to detect a difference of {delta} in the mean with power {}, from the observed sample std (per config: against a config with the same spread).\n\n| config or pair | runs needed (each) |\n|---|---:|\n",
                stats::ALPHA,
                stats::POWER
            ));
            for e in &self.experiments {
                out.push_str(&format!("| {} | {} |\n", e.name, fmt_needed(e.runs_needed)));
            }
            for p in &self.pairs {
                out.push_str(&format!(
                    "| {} vs {} | {} |\n",
                    p.a,
                    p.b,
                    fmt_needed(p.runs_needed)
                ));
            }
        }
        if !self.notes.is_empty() {
            out.push_str("\nNotes:\n");
            for n in &self.notes {
                out.push_str(&format!("- {n}\n"));
            }
        }
        out
    }
}

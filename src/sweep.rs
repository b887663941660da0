//! Grid search. A sweep file names a base config and a grid — config fields (dotted keys,
//! as for `--set`) to lists of values — and every grid point becomes one experiment
//! directory trained with the base config's runs. The sweep directory also keeps the
//! resolved sweep (`sweep-spec.json`), so that an interrupted sweep continues where it
//! stopped, shards on other machines agree on the points, and `--report` can rank them.
//!
//! A grid is one JSON object (a Cartesian product) or a list of them (the union of the
//! products, duplicates dropped — the reference study varied one factor at a time). A key
//! may name several fields separated by commas (`"policy.hidden,value.hidden"`) to give
//! them the same value at once.

use crate::config::Config;
use crate::experiment::{DirLock, add_wall_time, ensure_experiment, existing_runs, wall_time};
pub use crate::shard::Shard;
use crate::train::{self, ExperimentOutcome, TrainOptions};
use crate::util::{mean_std, read_json, write_atomic, write_json_atomic};
use anyhow::{Context, Result, bail};
use serde::de::{MapAccess, Visitor};
use serde::{Deserialize, Deserializer, Serialize};
use serde_json::Value;
use std::path::{Path, PathBuf};
use std::time::Instant;

/// The resolved sweep stored in the sweep directory.
pub const SPEC_FILE: &str = "sweep-spec.json";
/// The ranked results (machine-readable).
pub const RESULTS_FILE: &str = "sweep.json";
/// The ranked results as a Markdown table.
pub const TABLE_FILE: &str = "SWEEP.md";

/// A sweep file as written by a user (`configs/sweeps/*.json`).
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(deny_unknown_fields)]
pub struct SweepFile {
    pub name: String,
    #[serde(default)]
    pub description: String,
    /// The base config, relative to the sweep file's directory.
    pub base: PathBuf,
    /// Overrides applied to the base config before the grid (`"key=JSON"`, as `--set`).
    #[serde(default)]
    pub set: Vec<String>,
    pub grid: GridSpec,
}

/// One Cartesian grid, or the union of several.
#[derive(Debug, Clone, Deserialize, Serialize)]
#[serde(untagged)]
pub enum GridSpec {
    One(Grid),
    Union(Vec<Grid>),
}

/// The axes of one Cartesian grid, in the order written.
#[derive(Debug, Clone, Serialize)]
pub struct Grid(pub Vec<Axis>);

/// One axis: the fields it sets (all to the same value) and the values it takes.
#[derive(Debug, Clone, Serialize)]
pub struct Axis {
    pub keys: Vec<String>,
    pub values: Vec<Value>,
}

impl<'de> Deserialize<'de> for Grid {
    /// A JSON object read in document order (serde_json's map would sort the keys).
    fn deserialize<D: Deserializer<'de>>(deserializer: D) -> Result<Self, D::Error> {
        struct GridVisitor;
        impl<'de> Visitor<'de> for GridVisitor {
            type Value = Grid;
            fn expecting(&self, f: &mut std::fmt::Formatter) -> std::fmt::Result {
                f.write_str("an object mapping config keys to lists of values")
            }
            fn visit_map<M: MapAccess<'de>>(self, mut map: M) -> Result<Grid, M::Error> {
                let mut axes = Vec::new();
                while let Some((key, values)) = map.next_entry::<String, Vec<Value>>()? {
                    let keys = key.split(',').map(|k| k.trim().to_string()).collect();
                    axes.push(Axis { keys, values });
                }
                Ok(Grid(axes))
            }
        }
        deserializer.deserialize_map(GridVisitor)
    }
}

/// One grid point: its directory name, the settings that define it, its full config.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Point {
    pub index: usize,
    pub name: String,
    /// `(key, value)` in axis order; a comma key sets each of its fields to the value.
    pub settings: Vec<(String, Value)>,
    pub config: Config,
}

/// A sweep with its points resolved: what `sweep-spec.json` holds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Sweep {
    pub name: String,
    #[serde(default)]
    pub description: String,
    pub points: Vec<Point>,
}

impl Sweep {
    /// Reads a sweep file, resolves its base config (with `extra_sets` applied after the
    /// file's own `set`) and expands the grid.
    pub fn from_file(path: &Path, extra_sets: &[String]) -> Result<Self> {
        let (file, base, path) = Config::load_with_base(
            path,
            "sweep",
            |f: &SweepFile| (f.base.as_path(), f.set.as_slice()),
            extra_sets,
        )?;
        let context = || format!("invalid sweep {}", path.display());
        Self::expand(&file, &base)
            .with_context(context)
            .map_err(crate::error::refused)
    }

    /// Expands the grid of `file` around `base`.
    pub fn expand(file: &SweepFile, base: &Config) -> Result<Self> {
        if file.name.trim().is_empty() || file.name.contains(['/', '\\']) {
            bail!("name: must be non-empty and free of path separators");
        }
        let grids = match &file.grid {
            GridSpec::One(g) => vec![g.clone()],
            GridSpec::Union(gs) => gs.clone(),
        };
        if grids.is_empty() {
            bail!("grid: needs at least one grid");
        }
        let mut points: Vec<Point> = Vec::new();
        for grid in &grids {
            if let Some(axis) = grid.0.iter().find(|a| a.values.is_empty()) {
                bail!("grid: {} has no values", axis.keys.join(","));
            }
            for settings in cartesian(&grid.0) {
                let assignments: Vec<String> = settings
                    .iter()
                    .flat_map(|(keys, v)| keys.split(',').map(move |k| format!("{k}={v}")))
                    .collect();
                let mut config = base
                    .with_overrides(&assignments)
                    .with_context(|| format!("grid point {}", describe(&settings)))?;
                let index = points.len();
                config.name = format!("{}-p{index:03}", file.name);
                // The union of grids may repeat a point: keep the first.
                let duplicate = points.iter().any(|p| {
                    let mut other = p.config.clone();
                    other.name.clone_from(&config.name);
                    other == config
                });
                if !duplicate {
                    points.push(Point {
                        index,
                        name: config.name.clone(),
                        settings,
                        config,
                    });
                }
            }
        }
        Ok(Self {
            name: file.name.clone(),
            description: file.description.clone(),
            points,
        })
    }

    /// The points of shard `shard` (every point whose index is `i mod n`).
    pub fn shard_points(&self, shard: Shard) -> Vec<&Point> {
        self.points.iter().filter(|p| shard.owns(p.index)).collect()
    }
}

/// The settings of every point of one Cartesian grid, first axis slowest.
fn cartesian(axes: &[Axis]) -> Vec<Vec<(String, Value)>> {
    let mut points = vec![Vec::new()];
    for axis in axes {
        let mut next = Vec::with_capacity(points.len() * axis.values.len());
        for prefix in &points {
            for value in &axis.values {
                let mut point: Vec<(String, Value)> = prefix.clone();
                point.push((axis.keys.join(","), value.clone()));
                next.push(point);
            }
        }
        points = next;
    }
    points
}

/// `key=value key=value` (a comma key sets several fields to one value).
pub fn describe(settings: &[(String, Value)]) -> String {
    settings
        .iter()
        .map(|(keys, v)| format!("{keys}={}", compact(v)))
        .collect::<Vec<_>>()
        .join(" ")
}

fn compact(v: &Value) -> String {
    serde_json::to_string(v).unwrap_or_default()
}

/// Prepares the sweep directory: stores the resolved sweep, or checks that the stored one
/// is the same sweep (so that a resumed or sharded sweep cannot mix two grids).
pub fn prepare(dir: &Path, sweep: &Sweep) -> Result<()> {
    let spec = dir.join(SPEC_FILE);
    if spec.exists() {
        let stored = load(dir)?;
        if stored != *sweep {
            bail!(
                "{} holds a different sweep than this one (the file, its base config or --set changed); use another --out",
                dir.display()
            );
        }
        return Ok(());
    }
    std::fs::create_dir_all(dir).with_context(|| format!("cannot create {}", dir.display()))?;
    write_json_atomic(&spec, sweep)
}

/// The resolved sweep stored in `dir`.
pub fn load(dir: &Path) -> Result<Sweep> {
    let spec = dir.join(SPEC_FILE);
    if !spec.exists() {
        bail!("{} is not a pgrl sweep (no {SPEC_FILE})", dir.display());
    }
    read_json(&spec)
}

/// Whether `dir` is a sweep directory.
pub fn is_sweep_dir(dir: &Path) -> bool {
    dir.join(SPEC_FILE).exists()
}

/// What happened to the points this machine trained.
#[derive(Debug)]
pub struct SweepOutcome {
    /// `(point name, outcome)` of every point trained (in order).
    pub trained: Vec<(String, ExperimentOutcome)>,
    /// A signal stopped the sweep (the current point is checkpointed).
    pub stopped: bool,
}

/// Trains the points of `shard` together — runs of points that share network shapes share
/// cohorts ([`train::run_experiments`]; each run's results are those of its point trained
/// alone) — skipping finished points and continuing unfinished ones from their checkpoints.
/// Each point's directory is locked while it trains (shards on other machines train other
/// points). Since the points train at the same time, each is charged the wall time of the
/// whole invocation.
pub fn run(
    dir: &Path,
    sweep: &Sweep,
    shard: Shard,
    options: &TrainOptions,
    mut on_point: impl FnMut(&Point, &ExperimentOutcome),
) -> Result<SweepOutcome> {
    let points = sweep.shard_points(shard);
    let mut experiments = Vec::with_capacity(points.len());
    let mut locks = Vec::with_capacity(points.len());
    for point in &points {
        let pdir = dir.join(&point.name);
        locks.push(DirLock::acquire(&pdir)?);
        ensure_experiment(&pdir, &point.config)?;
        experiments.push((point.config.clone(), pdir));
    }
    let start = Instant::now();
    let outcomes = train::run_experiments(&experiments, options)?;
    let elapsed = start.elapsed().as_secs_f64();
    let mut trained = Vec::with_capacity(points.len());
    let mut stopped = false;
    for ((point, (_, pdir)), outcome) in points.iter().zip(&experiments).zip(outcomes) {
        if !outcome.all_already_done() {
            add_wall_time(pdir, elapsed)?;
        }
        on_point(point, &outcome);
        stopped |= outcome.stopped();
        trained.push((point.name.clone(), outcome));
    }
    Ok(SweepOutcome { trained, stopped })
}

/// How far a point has got.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum PointStatus {
    /// Every run finished its episodes without error.
    Done,
    /// Some runs are unfinished.
    Partial,
    /// Some runs failed.
    Failed,
    /// No summary yet (not trained here, or on another shard not merged yet).
    NotRun,
}

/// One row of the ranked table.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct PointResult {
    pub name: String,
    pub settings: String,
    pub status: PointStatus,
    /// The final figures of the point's `summary.json`.
    #[serde(flatten)]
    pub figures: crate::metrics::FinalFigures,
    /// Area under the mean learning curve, normalised by the number of episodes (i.e. the
    /// mean over all episodes of the mean return): rewards learning early as well as well.
    pub auc: Option<f64>,
    pub wall_seconds: Option<f64>,
    /// Runs that failed (diverged), with their messages.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub errors: Vec<String>,
}

/// `sweep.json`: the sweep's points ranked by final mean (unfinished points last).
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct SweepReport {
    pub name: String,
    pub description: String,
    pub points: Vec<PointResult>,
}

/// Reads every point's summary under `dir` (whichever machine trained it) and ranks them.
pub fn report(dir: &Path, sweep: &Sweep) -> Result<SweepReport> {
    let mut rows = Vec::with_capacity(sweep.points.len());
    for point in &sweep.points {
        rows.push(point_result(&dir.join(&point.name), point)?);
    }
    rows.sort_by(|a, b| {
        let key = |r: &PointResult| {
            (
                r.status != PointStatus::Done,
                r.figures.final_mean.is_none(),
            )
        };
        key(a).cmp(&key(b)).then_with(|| {
            b.figures
                .final_mean
                .unwrap_or(f64::NEG_INFINITY)
                .total_cmp(&a.figures.final_mean.unwrap_or(f64::NEG_INFINITY))
        })
    });
    Ok(SweepReport {
        name: sweep.name.clone(),
        description: sweep.description.clone(),
        points: rows,
    })
}

fn point_result(pdir: &Path, point: &Point) -> Result<PointResult> {
    let mut row = PointResult {
        name: point.name.clone(),
        settings: describe(&point.settings),
        status: PointStatus::NotRun,
        figures: Default::default(),
        auc: None,
        wall_seconds: None,
        errors: Vec::new(),
    };
    if existing_runs(pdir)?.is_empty() {
        return Ok(row);
    }
    // From the runs' own files (the summary is rebuilt where it is missing or stale).
    let config = &point.config;
    let Some(summary) = train::summary_from_files(pdir, config)? else {
        return Ok(row);
    };
    row.errors = summary
        .failed_runs
        .iter()
        .map(|f| format!("run {} (episode {}): {}", f.run, f.episode, f.error))
        .collect();
    let complete = summary.runs.len() == config.runs
        && summary
            .runs
            .iter()
            .all(|r| config.budget().reached(r.episodes, r.env_steps));
    row.status = if !row.errors.is_empty() {
        PointStatus::Failed
    } else if complete {
        PointStatus::Done
    } else {
        PointStatus::Partial
    };
    row.figures = crate::metrics::FinalFigures::of(&summary);
    row.auc = Some(mean_std(&summary.mean_returns).0);
    row.wall_seconds = wall_time(pdir)?;
    Ok(row)
}

impl SweepReport {
    /// The ranked table in Markdown.
    pub fn markdown(&self) -> String {
        let mut out = format!("# Sweep `{}`\n\n", self.name);
        if !self.description.is_empty() {
            out.push_str(&format!("{}\n\n", self.description));
        }
        out.push_str(
            "Final = mean over runs of each run's mean return over its last 100 episodes (± population std over runs) with its 95 % bootstrap interval; IQM = the interquartile mean of the same per-run figures (the mean of their middle half) with its interval; AUC = mean over all episodes of the mean learning curve; wall = the sweep sessions that trained the point (points train together and share it).\n\n",
        );
        out.push_str("| rank | point | settings | runs | final mean ± std | 95 % CI | IQM [95 % CI] | AUC | wall s | status |\n");
        out.push_str("|---:|---|---|---:|---:|---:|---:|---:|---:|---|\n");
        for (rank, row) in self.points.iter().enumerate() {
            let status = match row.status {
                PointStatus::Done => "done".to_string(),
                PointStatus::Failed => format!("failed: {}", row.errors.join("; ")),
                PointStatus::Partial => "unfinished".to_string(),
                PointStatus::NotRun => "not run".to_string(),
            };
            let [runs, mean, ci, iqm] = row.figures.cells();
            out.push_str(&format!(
                "| {} | {} | `{}` | {runs} | {mean} | {ci} | {iqm} | {} | {} | {} |\n",
                rank + 1,
                row.name,
                row.settings,
                row.auc.map_or("–".to_string(), |a| format!("{a:.2}")),
                row.wall_seconds
                    .map_or("–".to_string(), |w| format!("{w:.0}")),
                status
            ));
        }
        out
    }

    /// Writes `sweep.json` and `SWEEP.md` into the sweep directory.
    pub fn write(&self, dir: &Path) -> Result<()> {
        write_json_atomic(&dir.join(RESULTS_FILE), self)?;
        write_atomic(&dir.join(TABLE_FILE), self.markdown().as_bytes())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn axis(keys: &[&str], values: Value) -> Axis {
        Axis {
            keys: keys.iter().map(|k| k.to_string()).collect(),
            values: values.as_array().unwrap().clone(),
        }
    }

    #[test]
    fn cartesian_product_first_axis_slowest() {
        let axes = [
            axis(&["a"], serde_json::json!([1, 2])),
            axis(&["b", "c"], serde_json::json!(["x", "y", "z"])),
        ];
        let points = cartesian(&axes);
        assert_eq!(points.len(), 6);
        assert_eq!(describe(&points[0]), "a=1 b,c=\"x\"");
        assert_eq!(describe(&points[5]), "a=2 b,c=\"z\"");
    }

    #[test]
    fn grid_keeps_document_order() {
        let grid: Grid = serde_json::from_str(r#"{"z": [1], "a": [2, 3]}"#).unwrap();
        assert_eq!(grid.0[0].keys, vec!["z"]);
        assert_eq!(grid.0[1].values.len(), 2);
    }
}

//! Learning curves of experiments (`pgrl plot`), as PNG or SVG.
//!
//! Each experiment directory's `summary.json` gives the per-episode mean return over runs
//! and the population standard deviation across runs. Both are smoothed with the same
//! *trailing* moving average of `W` episodes (point `t` is the mean of episodes
//! `t-W+1..=t`, fewer at the start; no look-ahead, like the "mean of the last 100 episodes"
//! of `final_mean`), then drawn as a line with a shaded band of ±1 (smoothed) std.
//! Dashed reference lines mark what each env registers as known (`EnvSpec::references`):
//! a gridworld's exact optimum from the solver, CartPole-v1's maximum return of 500, the
//! return that counts as solved on the mountain-car tasks, and a Gymnasium id's registered
//! `reward_threshold` (recorded in the experiment's `env.json` when it trained).
//!
//! Text is drawn with the DejaVu Sans embedded in the binary ([`crate::glyphs`]), so
//! plotting needs no system fonts.

use crate::env::Reference;
use crate::experiment::SUMMARY_FILE;
use crate::glyphs::FONT;
use crate::util::{read_json, write_atomic};
use ab_glyph::FontRef;
use anyhow::{Context, Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use plotters::style::text_anchor::{HPos, VPos};
// Not `BackendStyle`: its `stroke_width` would clash with `Color::stroke_width`.
use plotters_backend::{BackendColor, BackendCoord, DrawingErrorKind};
use serde::Deserialize;
use std::path::{Path, PathBuf};

const FAMILY: &str = "sans-serif";

/// Default image size in pixels.
pub const DEFAULT_WIDTH: u32 = 1024;
pub const DEFAULT_HEIGHT: u32 = 640;

/// Opacity of the ±1 std band.
const BAND_ALPHA: f64 = 0.2;

/// One colour per experiment (Tableau 10: distinct, and readable on white).
const PALETTE: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];
const REFERENCE_COLOR: RGBColor = RGBColor(60, 60, 60);

/// The learning curve of one experiment.
#[derive(Debug, Clone, PartialEq)]
pub struct Curve {
    /// Legend label (the config name unless overridden).
    pub label: String,
    /// Env name as in the config ("cat-monsters", "cartpole", "acrobot").
    pub env: String,
    pub algorithm: String,
    /// The env's usual name, for titles.
    pub title: String,
    /// The env's reference lines (from the experiment's config).
    pub references: Vec<Reference>,
    /// Number of runs behind the mean.
    pub runs: usize,
    /// Per-episode mean return over runs.
    pub mean: Vec<f64>,
    /// Per-episode population std across runs.
    pub std: Vec<f64>,
    /// The x of each point; empty: episodes 1, 2, … (one point per episode).
    pub x: Vec<f64>,
    /// An explicit band (lower and upper edge per point, e.g. a bootstrap interval) drawn
    /// instead of ±1 std.
    pub band: Option<(Vec<f64>, Vec<f64>)>,
}

/// The part of `summary.json` that a plot needs.
#[derive(Debug, Deserialize)]
struct SummaryCurves {
    name: String,
    env: String,
    algorithm: String,
    runs: Vec<serde::de::IgnoredAny>,
    mean_returns: Vec<f64>,
    std_returns: Vec<f64>,
    #[serde(default)]
    diagnostics: std::collections::BTreeMap<String, crate::metrics::MeanStd>,
}

impl From<crate::metrics::Summary> for SummaryCurves {
    /// Without a JSON round trip, which would turn a non-finite figure into `null`.
    fn from(s: crate::metrics::Summary) -> Self {
        Self {
            name: s.name,
            env: s.env,
            algorithm: s.algorithm,
            runs: vec![serde::de::IgnoredAny; s.runs.len()],
            mean_returns: s.mean_returns,
            std_returns: s.std_returns,
            diagnostics: s.diagnostics,
        }
    }
}

/// Loads an experiment's learning curve from `DIR/summary.json`; errors name the file.
pub fn load_curve(dir: &Path) -> Result<Curve> {
    load_metric_curve(dir, None)
}

/// Loads an experiment's curve of the return (`metric` `None`) or of a diagnostic
/// (`diagnostics::NAMES`) from `DIR/summary.json`; errors name the file.
pub fn load_metric_curve(dir: &Path, metric: Option<&str>) -> Result<Curve> {
    let path = dir.join(SUMMARY_FILE);
    if !dir.exists() {
        bail!(
            "cannot read {}: no such directory {}",
            path.display(),
            dir.display()
        );
    }
    // The summary of the runs' files as they are now: a `summary.json` that is not (a kill
    // before it was written) is rebuilt, or, while another process holds the experiment,
    // left to it and not read.
    let current = if dir.join(crate::experiment::CONFIG_FILE).exists() {
        let config = crate::experiment::load_experiment_config(dir)?;
        match crate::experiment::DirLock::try_acquire(dir) {
            Ok(Ok(_lock)) => crate::train::summary_from_files(dir, &config)?,
            _ => crate::train::current_summary(dir, &config)?,
        }
    } else {
        None
    };
    let mut s: SummaryCurves = match current {
        Some(summary) => SummaryCurves::from(summary),
        None => read_json(&path)?,
    };
    if let Some(name) = metric {
        if !crate::diagnostics::NAMES.contains(&name) {
            bail!(
                "--metric: unknown metric {name:?} (valid: return, {})",
                crate::diagnostics::NAMES.join(", ")
            );
        }
        let curve = s.diagnostics.remove(name).with_context(|| {
            format!(
                "{} has no {name} curve (trained before diagnostics were recorded?)",
                path.display()
            )
        })?;
        (s.mean_returns, s.std_returns) = (curve.mean, curve.std);
    }
    if s.mean_returns.is_empty() {
        bail!("invalid {}: mean_returns is empty", path.display());
    }
    if s.mean_returns.len() != s.std_returns.len() {
        bail!(
            "invalid {}: mean_returns has {} episodes but std_returns has {}",
            path.display(),
            s.mean_returns.len(),
            s.std_returns.len()
        );
    }
    if let Some(e) = (0..s.mean_returns.len())
        .find(|&e| !s.mean_returns[e].is_finite() || !s.std_returns[e].is_finite())
    {
        bail!(
            "cannot plot {}: the mean ± std of its runs' returns is not finite at episode {} (returns beyond the range of an f64?)",
            dir.display(),
            e + 1
        );
    }
    // The reference lines and title follow the experiment's own env (and its options);
    // reference returns do not apply to a diagnostic.
    let config = crate::experiment::load_experiment_config(dir).ok();
    Ok(Curve {
        title: config
            .as_ref()
            .map_or_else(|| env_title(&s.env), |c| c.env.title()),
        references: config
            .filter(|_| metric.is_none())
            .map(|c| crate::experiment::references(dir, &c))
            .unwrap_or_default(),
        label: s.name,
        env: s.env,
        algorithm: s.algorithm,
        runs: s.runs.len(),
        mean: s.mean_returns,
        std: s.std_returns,
        x: Vec::new(),
        band: None,
    })
}

/// Replaces a curve's line and band with an interval curve over the runs of `dir`: per
/// episode, the mean or IQM over the runs that reached it (each run's returns smoothed by a
/// trailing mean of `smooth` episodes first) and its bootstrap interval.
pub fn set_interval_band(
    curve: &mut Curve,
    dir: &Path,
    center: crate::stats::Center,
    smooth_window: usize,
    reps: usize,
    rng: &mut crate::rng::PgrlRng,
) -> Result<()> {
    let runs: Vec<Vec<f64>> = crate::metrics::load_run_curves(dir)?
        .into_iter()
        .filter(|r| r.error.is_none())
        .map(|r| smooth(&r.returns, smooth_window))
        .collect();
    let longest = runs.iter().map(Vec::len).max().unwrap_or(0);
    if longest == 0 {
        bail!("{}: no run has episodes", dir.display());
    }
    let columns: Vec<Vec<f64>> = (0..longest)
        .map(|e| runs.iter().filter_map(|r| r.get(e).copied()).collect())
        .collect();
    let [line, lo, hi] = crate::stats::curve_with_interval(&columns, center, reps, rng);
    curve.runs = runs.len();
    curve.std = vec![0.0; line.len()];
    curve.mean = line;
    curve.band = Some((lo, hi));
    Ok(())
}

/// Trailing moving average over `window` points: `out[t]` is the mean of
/// `values[t+1-window..=t]` (of `values[..=t]` while fewer than `window` precede it).
/// `window` 0 or 1 returns the values unchanged. Same length as the input.
pub fn smooth(values: &[f64], window: usize) -> Vec<f64> {
    if window <= 1 {
        return values.to_vec();
    }
    let mut out = Vec::with_capacity(values.len());
    let mut sum = 0.0;
    for (t, &v) in values.iter().enumerate() {
        sum += v;
        if t >= window {
            sum -= values[t - window];
        }
        out.push(sum / (t + 1).min(window) as f64);
    }
    out
}

/// Output format, chosen by the file extension.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Format {
    Png,
    Svg,
}

impl Format {
    /// `.png` or `.svg` (any case); anything else is an error.
    pub fn from_path(path: &Path) -> Result<Self> {
        let ext = path
            .extension()
            .map(|e| e.to_string_lossy().to_ascii_lowercase());
        match ext.as_deref() {
            Some("png") => Ok(Self::Png),
            Some("svg") => Ok(Self::Svg),
            Some(other) => bail!(
                "{}: unsupported extension .{other} (use .png or .svg)",
                path.display()
            ),
            None => bail!("{}: no extension (use .png or .svg)", path.display()),
        }
    }
}

/// What to draw and where.
#[derive(Debug, Clone)]
pub struct PlotOptions {
    pub out: PathBuf,
    /// Trailing moving-average window in episodes (0 or 1 = raw curves).
    pub smooth: usize,
    /// Title; `None` names the env(s).
    pub title: Option<String>,
    /// The y axis: "return (undiscounted)" or a diagnostic's name.
    pub y_label: String,
    /// The x axis ("episode").
    pub x_label: String,
    /// What the shaded band is, for the legend; `None`: ±1 std over runs.
    pub band_note: Option<String>,
    pub width: u32,
    pub height: u32,
}

/// The reference lines of the envs present (each once, in order of appearance).
pub fn references(curves: &[Curve]) -> Vec<Reference> {
    let mut out: Vec<Reference> = Vec::new();
    for r in curves.iter().flat_map(|c| &c.references) {
        if !out.contains(r) {
            out.push(r.clone());
        }
    }
    out
}

fn distinct_envs(curves: &[Curve]) -> Vec<String> {
    let mut envs: Vec<String> = Vec::new();
    for c in curves {
        if !envs.contains(&c.env) {
            envs.push(c.env.clone());
        }
    }
    envs
}

/// The env's usual name ("Cat-vs-Monsters", "CartPole-v1"), from the registry.
pub fn env_title(env: &str) -> String {
    crate::env::registry()
        .get(env)
        .map_or_else(|| env.to_string(), |s| s.title.clone())
}

/// The default title: the env name(s).
pub fn default_title(curves: &[Curve]) -> String {
    let names: Vec<String> = distinct_envs(curves)
        .iter()
        .map(|e| {
            curves
                .iter()
                .find(|c| c.env == *e)
                .map_or_else(|| env_title(e), |c| c.title.clone())
        })
        .collect();
    format!("{}: learning curves", names.join(", "))
}

/// Draws the curves to `opts.out` (PNG or SVG by extension), written atomically.
pub fn plot(curves: &[Curve], opts: &PlotOptions) -> Result<()> {
    if curves.is_empty() {
        bail!("nothing to plot");
    }
    write_image(&opts.out, (opts.width, opts.height), &[(curves, opts)])
}

/// Draws several panels side by side (each its curves and options; their widths add up)
/// to `out`, written atomically.
pub fn plot_panels(panels: &[(Vec<Curve>, PlotOptions)], out: &Path) -> Result<()> {
    if panels.iter().any(|(c, _)| c.is_empty()) {
        bail!("nothing to plot");
    }
    let width = panels.iter().map(|(_, o)| o.width).sum();
    let height = panels
        .iter()
        .map(|(_, o)| o.height)
        .max()
        .unwrap_or(DEFAULT_HEIGHT);
    let panels: Vec<(&[Curve], &PlotOptions)> =
        panels.iter().map(|(c, o)| (c.as_slice(), o)).collect();
    write_image(out, (width, height), &panels)
}

fn draw_panels<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    panels: &[(&[Curve], &PlotOptions)],
) -> Result<()> {
    if let [(curves, opts)] = panels {
        return draw(root, curves, opts);
    }
    root.fill(&WHITE).map_err(drawing_error)?;
    for (area, (curves, opts)) in root.split_evenly((1, panels.len())).iter().zip(panels) {
        draw(area, curves, opts)?;
    }
    Ok(())
}

fn write_image(out: &Path, size: (u32, u32), panels: &[(&[Curve], &PlotOptions)]) -> Result<()> {
    let format = Format::from_path(out)?;
    register_embedded_font()?;
    let dir = match out.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!(
            "cannot write {}: {} is not a directory",
            out.display(),
            dir.display()
        );
    }
    match format {
        Format::Svg => {
            let mut svg = String::new();
            {
                let root = SVGBackend::with_string(&mut svg, size).into_drawing_area();
                draw_panels(&root, panels)?;
                root.present().map_err(drawing_error)?;
            }
            write_atomic(out, svg.as_bytes())
        }
        Format::Png => {
            // The encoder picks the format from the extension, so the temporary file
            // keeps `.png`; it sits beside the target so that the rename is atomic.
            let stem = out
                .file_stem()
                .map(|s| s.to_string_lossy().into_owned())
                .unwrap_or_default();
            let tmp = dir.join(format!(".{stem}.tmp-{}.png", std::process::id()));
            let result = (|| -> Result<()> {
                {
                    let root = GlyphText::new(BitMapBackend::new(&tmp, size))?.into_drawing_area();
                    draw_panels(&root, panels)?;
                    root.present().map_err(drawing_error)?;
                }
                std::fs::rename(&tmp, out)?;
                Ok(())
            })();
            if result.is_err() {
                let _ = std::fs::remove_file(&tmp);
            }
            result.with_context(|| format!("cannot write {}", out.display()))
        }
    }
}

fn register_embedded_font() -> Result<()> {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    let ok = *REGISTERED
        .get_or_init(|| plotters::style::register_font(FAMILY, FontStyle::Normal, FONT).is_ok());
    if ok {
        Ok(())
    } else {
        Err(anyhow!("the embedded font DejaVuSans.ttf is invalid"))
    }
}

fn drawing_error<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing the plot: {e}")
}

/// A bitmap backend whose text is rasterised by [`crate::glyphs`] (plotters 0.3.7's own
/// drops glyph side bearings). Layout
/// boxes stay plotters' own (sum of advances and kerning), so anchoring is unchanged; the
/// baseline sits at the cap height, so capitals fill the box and descenders hang below.
struct GlyphText<'a> {
    inner: BitMapBackend<'a>,
    font: FontRef<'static>,
}

impl<'a> GlyphText<'a> {
    fn new(inner: BitMapBackend<'a>) -> Result<Self> {
        Ok(Self {
            inner,
            font: crate::glyphs::font()?,
        })
    }
}

type BitmapError<'a> = DrawingErrorKind<<BitMapBackend<'a> as DrawingBackend>::ErrorType>;

impl<'a> DrawingBackend for GlyphText<'a> {
    type ErrorType = <BitMapBackend<'a> as DrawingBackend>::ErrorType;

    fn get_size(&self) -> (u32, u32) {
        self.inner.get_size()
    }
    fn ensure_prepared(&mut self) -> Result<(), BitmapError<'a>> {
        self.inner.ensure_prepared()
    }
    fn present(&mut self) -> Result<(), BitmapError<'a>> {
        self.inner.present()
    }
    fn draw_pixel(
        &mut self,
        point: BackendCoord,
        color: BackendColor,
    ) -> Result<(), BitmapError<'a>> {
        self.inner.draw_pixel(point, color)
    }
    fn draw_line<S: plotters_backend::BackendStyle>(
        &mut self,
        from: BackendCoord,
        to: BackendCoord,
        style: &S,
    ) -> Result<(), BitmapError<'a>> {
        self.inner.draw_line(from, to, style)
    }
    fn draw_rect<S: plotters_backend::BackendStyle>(
        &mut self,
        upper_left: BackendCoord,
        bottom_right: BackendCoord,
        style: &S,
        fill: bool,
    ) -> Result<(), BitmapError<'a>> {
        self.inner.draw_rect(upper_left, bottom_right, style, fill)
    }
    /// A line wider than a pixel as one quad per segment with round joins. Plotters makes
    /// the whole path one polygon, whose corner on the inner side of a sharp turn (a noisy
    /// curve squeezed onto an axis scaled for another experiment) can lie far off the path:
    /// a spike through the figure, past the axes.
    fn draw_path<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        path: I,
        style: &S,
    ) -> Result<(), BitmapError<'a>> {
        let width = style.stroke_width();
        if width <= 1 || style.color().alpha == 0.0 {
            return self.inner.draw_path(path, style);
        }
        let color = style.color();
        let half = f64::from(width) / 2.0;
        let points: Vec<BackendCoord> = path.into_iter().collect();
        for pair in points.windows(2) {
            let (a, b) = (pair[0], pair[1]);
            let (dx, dy) = (f64::from(b.0 - a.0), f64::from(b.1 - a.1));
            let length = dx.hypot(dy);
            if length == 0.0 {
                continue;
            }
            let (nx, ny) = (-dy / length * half, dx / length * half);
            let at = |p: BackendCoord, side: f64| {
                (
                    (f64::from(p.0) + side * nx).round() as i32,
                    (f64::from(p.1) + side * ny).round() as i32,
                )
            };
            self.inner
                .fill_polygon([at(a, 1.0), at(b, 1.0), at(b, -1.0), at(a, -1.0)], &color)?;
        }
        let inner = points.len().saturating_sub(1);
        for &joint in points.iter().take(inner).skip(1) {
            self.inner
                .draw_circle(joint, (width / 2).max(1), &color, true)?;
        }
        Ok(())
    }
    fn draw_circle<S: plotters_backend::BackendStyle>(
        &mut self,
        center: BackendCoord,
        radius: u32,
        style: &S,
        fill: bool,
    ) -> Result<(), BitmapError<'a>> {
        self.inner.draw_circle(center, radius, style, fill)
    }
    fn fill_polygon<S: plotters_backend::BackendStyle, I: IntoIterator<Item = BackendCoord>>(
        &mut self,
        vert: I,
        style: &S,
    ) -> Result<(), BitmapError<'a>> {
        self.inner.fill_polygon(vert, style)
    }
    fn blit_bitmap(
        &mut self,
        pos: BackendCoord,
        size: (u32, u32),
        src: &[u8],
    ) -> Result<(), BitmapError<'a>> {
        self.inner.blit_bitmap(pos, size, src)
    }

    fn draw_text<T: plotters_backend::BackendTextStyle>(
        &mut self,
        text: &str,
        style: &T,
        pos: BackendCoord,
    ) -> Result<(), BitmapError<'a>> {
        let color = style.color();
        if color.alpha == 0.0 {
            return Ok(());
        }
        let ((min_x, min_y), (max_x, max_y)) = style
            .layout_box(text)
            .map_err(|e| DrawingErrorKind::FontError(Box::new(e)))?;
        let (width, height) = (max_x - min_x, max_y - min_y);
        let dx = match style.anchor().h_pos {
            HPos::Left => 0,
            HPos::Right => -width,
            HPos::Center => -width / 2,
        };
        let dy = match style.anchor().v_pos {
            VPos::Top => 0,
            VPos::Center => -height / 2,
            VPos::Bottom => -height,
        };
        let size = style.size() as f32;
        let cap = crate::glyphs::cap_height(&self.font, size, 0.75);
        // Coverage per pixel of the text box, then composited (one draw per pixel).
        let pixels = crate::glyphs::coverage(&self.font, text, size, 0.0, cap);
        let trans = style.transform();
        let (w, h) = self.get_size();
        for (x, y, coverage) in pixels {
            let (x, y) = trans.transform(x + dx - min_x, y + dy - min_y);
            let (x, y) = (pos.0 + x, pos.1 + y);
            if coverage > 0.0 && x >= 0 && x < w as i32 && y >= 0 && y < h as i32 {
                let alpha = color.alpha * f64::from(coverage.min(1.0));
                self.inner.draw_pixel(
                    (x, y),
                    BackendColor {
                        alpha,
                        rgb: color.rgb,
                    },
                )?;
            }
        }
        Ok(())
    }
}

/// A curve's points [x, line, band low, band high], after the trailing smoothing of the line
/// and of its band (±1 std, or the curve's explicit band).
fn curve_points(c: &Curve, window: usize) -> Vec<[f64; 4]> {
    let m = smooth(&c.mean, window);
    let (lo, hi) = match &c.band {
        Some((lo, hi)) => (smooth(lo, window), smooth(hi, window)),
        None => {
            let s = smooth(&c.std, window);
            let lo = m.iter().zip(&s).map(|(m, s)| m - s).collect();
            let hi = m.iter().zip(&s).map(|(m, s)| m + s).collect();
            (lo, hi)
        }
    };
    (0..m.len())
        .map(|e| {
            let x = c.x.get(e).copied().unwrap_or((e + 1) as f64);
            [x, m[e], lo[e], hi[e]]
        })
        .collect()
}

/// Tick labels with as many decimals as the tick spacing (about a tenth of the span) needs.
fn tick_decimals(span: f64) -> usize {
    let step = span / 10.0;
    if step >= 1.0 {
        0
    } else {
        (-step.log10().floor()).clamp(1.0, 6.0) as usize
    }
}

/// Axis range of `lo..hi` with a margin of `pad` of its width on both sides.
fn padded(lo: f64, hi: f64, pad: f64) -> (f64, f64) {
    if hi - lo <= f64::EPSILON * lo.abs().max(1.0) {
        return (lo - 1.0, hi + 1.0);
    }
    let m = (hi - lo) * pad;
    (lo - m, hi + m)
}

/// Where the legend covers the least: of nine places (corners, edge middles, centre), the
/// one whose box (about the legend's size: 36 % of the plot's width, 24 % of its height)
/// holds the fewest points of the curves, their bands' edges, the reference lines and their
/// labels; ties go to the first in the list (lower right first).
fn legend_position(
    series: &[Vec<[f64; 4]>],
    refs: &[Reference],
    (x0, x1): (f64, f64),
    (y0, y1): (f64, f64),
) -> SeriesLabelPosition {
    use SeriesLabelPosition::*;
    let (w, h) = (0.36, 0.24);
    let fx = |x: f64| (x - x0) / (x1 - x0).max(f64::EPSILON);
    let fy = |y: f64| (y - y0) / (y1 - y0).max(f64::EPSILON);
    let mut points: Vec<(f64, f64)> = Vec::new();
    for points_of in series {
        for &[x, m, lo, hi] in points_of {
            let x = fx(x);
            points.extend([(x, fy(m)), (x, fy(hi)), (x, fy(lo))]);
        }
    }
    for r in refs {
        let v = fy(r.value);
        points.extend((0..=100).map(|i| (i as f64 / 100.0, v)));
        // The label sits above the line's left end: never cover it.
        points.extend((0..=20).flat_map(|i| [(i as f64 / 100.0, v + 0.04); 50]));
    }
    // (place, left edge, bottom edge) in plot fractions.
    let (left, centre, right) = (0.0, 0.5 - w / 2.0, 1.0 - w);
    let (bottom, middle, top) = (0.0, 0.5 - h / 2.0, 1.0 - h);
    let places = [
        (LowerRight, right, bottom),
        (UpperRight, right, top),
        (UpperLeft, left, top),
        (LowerLeft, left, bottom),
        (MiddleRight, right, middle),
        (MiddleLeft, left, middle),
        (UpperMiddle, centre, top),
        (LowerMiddle, centre, bottom),
        (MiddleMiddle, centre, middle),
    ];
    places
        .into_iter()
        .map(|(place, u, v)| {
            let inside = points
                .iter()
                .filter(|&&(x, y)| x >= u && x <= u + w && y >= v && y <= v + h)
                .count();
            (place, inside)
        })
        .min_by_key(|&(_, n)| n)
        .map(|(place, _)| place)
        .expect("nine places")
}

fn draw<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    curves: &[Curve],
    opts: &PlotOptions,
) -> Result<()> {
    root.fill(&WHITE).map_err(drawing_error)?;

    // Smoothed curves and their bands as points [x, line, band low, band high] in plot
    // coordinates (episodes count from 1).
    let series: Vec<Vec<[f64; 4]>> = curves
        .iter()
        .map(|c| curve_points(c, opts.smooth))
        .collect();
    let refs = references(curves);
    let episodes = curves.iter().map(|c| c.mean.len()).max().unwrap_or(1);
    let (mut lo, mut hi) = (f64::INFINITY, f64::NEG_INFINITY);
    for points in &series {
        for &[_, _, l, h] in points {
            lo = lo.min(l);
            hi = hi.max(h);
        }
    }
    for r in &refs {
        lo = lo.min(r.value);
        hi = hi.max(r.value);
    }
    if !(lo.is_finite() && hi.is_finite()) {
        bail!(
            "cannot plot: the curves (mean ± std) reach {lo} .. {hi}, beyond the range of an f64 axis"
        );
    }
    let (y0, y1) = padded(lo, hi, 0.05);
    let explicit_x = curves.iter().any(|c| !c.x.is_empty());
    let (x0, x1) = if explicit_x {
        let xs = series.iter().flatten().map(|p| p[0]);
        let (a, b) = xs.fold((f64::INFINITY, f64::NEG_INFINITY), |(a, b), x| {
            (a.min(x), b.max(x))
        });
        if b > a { (a, b) } else { (a - 0.5, a + 0.5) }
    } else if episodes <= 1 {
        (0.5, 1.5)
    } else {
        (1.0, episodes as f64)
    };

    let title = opts.title.clone().unwrap_or_else(|| default_title(curves));
    let mut chart = ChartBuilder::on(root)
        .caption(title, (FAMILY, 26))
        .margin(18)
        .x_label_area_size(56)
        .y_label_area_size(80)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(drawing_error)?;
    let x_decimals = if explicit_x {
        tick_decimals(x1 - x0)
    } else {
        0
    };
    let x_fmt = move |x: &f64| format!("{x:.x_decimals$}");
    let decimals = tick_decimals(y1 - y0);
    let y_fmt = move |y: &f64| format!("{y:.decimals$}");
    chart
        .configure_mesh()
        .x_desc(opts.x_label.as_str())
        .y_desc(opts.y_label.as_str())
        .axis_desc_style((FAMILY, 19))
        .label_style((FAMILY, 15))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .max_light_lines(0)
        .bold_line_style(RGBColor(228, 228, 228))
        .axis_style(RGBColor(90, 90, 90))
        .draw()
        .map_err(drawing_error)?;

    // Bands first, so that no band covers another experiment's line.
    for (k, curve_points) in series.iter().enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        let mut points: Vec<(f64, f64)> = curve_points.iter().map(|p| (p[0], p[3])).collect();
        points.extend(curve_points.iter().rev().map(|p| (p[0], p[2])));
        chart
            .draw_series(std::iter::once(Polygon::new(
                points,
                color.mix(BAND_ALPHA).filled(),
            )))
            .map_err(drawing_error)?;
    }

    for r in &refs {
        chart
            .draw_series(DashedLineSeries::new(
                vec![(x0, r.value), (x1, r.value)],
                10,
                6,
                REFERENCE_COLOR.stroke_width(2),
            ))
            .map_err(drawing_error)?;
        let label = EmptyElement::at((x0, r.value))
            + Text::new(
                r.label.clone(),
                (8, -22),
                (FAMILY, 16).into_font().color(&REFERENCE_COLOR),
            );
        chart
            .draw_series(std::iter::once(label))
            .map_err(drawing_error)?;
    }

    for (k, (curve, points)) in curves.iter().zip(&series).enumerate() {
        let color = PALETTE[k % PALETTE.len()];
        chart
            .draw_series(LineSeries::new(
                points.iter().map(|p| (p[0], p[1])),
                color.stroke_width(2),
            ))
            .map_err(drawing_error)?
            .label(curve.label.clone())
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 24, y)], color.stroke_width(3))
            });
    }

    // Legend-only entries: what the band is, and the smoothing.
    let band = opts
        .band_note
        .clone()
        .unwrap_or_else(|| "shaded: ±1 std over runs".to_string());
    let band_note = if curves.iter().all(|c| c.runs == curves[0].runs) {
        format!("{band} ({} runs)", curves[0].runs)
    } else {
        band
    };
    chart
        .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
        .map_err(drawing_error)?
        .label(band_note)
        .legend(|(x, y)| {
            Rectangle::new(
                [(x, y - 7), (x + 24, y + 7)],
                RGBColor(90, 90, 90).mix(BAND_ALPHA * 1.5).filled(),
            )
        });
    if opts.smooth > 1 {
        chart
            .draw_series(std::iter::empty::<PathElement<(f64, f64)>>())
            .map_err(drawing_error)?
            .label(format!("trailing mean over {} episodes", opts.smooth))
            .legend(|(x, y)| EmptyElement::at((x, y)));
    }

    let place = legend_position(&series, &refs, (x0, x1), (y0, y1));
    chart
        .configure_series_labels()
        .position(place)
        .margin(14)
        .label_font((FAMILY, 16))
        .background_style(WHITE.mix(0.9))
        .border_style(RGBColor(170, 170, 170))
        .draw()
        .map_err(drawing_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn legend_goes_where_the_curves_are_not() {
        let flat = |y: f64| -> Vec<[f64; 4]> { (1..=100).map(|x| [x as f64, y, y, y]).collect() };
        let range = ((1.0, 100.0), (0.0, 10.0));
        // A curve along the top leaves the preferred lower right free.
        let top = legend_position(&[flat(9.5)], &[], range.0, range.1);
        assert!(matches!(top, SeriesLabelPosition::LowerRight));
        // Along the bottom: the next preference, upper right.
        let bottom = legend_position(&[flat(0.5)], &[], range.0, range.1);
        assert!(matches!(bottom, SeriesLabelPosition::UpperRight));
        // Along the bottom with a reference line at the top: a middle place.
        let reference = Reference {
            value: 9.5,
            label: "optimum".into(),
        };
        let both = legend_position(&[flat(0.5)], &[reference], range.0, range.1);
        assert!(
            matches!(
                both,
                SeriesLabelPosition::MiddleRight
                    | SeriesLabelPosition::MiddleLeft
                    | SeriesLabelPosition::MiddleMiddle
            ),
            "{both:?}"
        );
    }

    #[test]
    fn smooth_is_a_trailing_mean() {
        let v = [1.0, 2.0, 3.0, 4.0, 5.0];
        assert_eq!(smooth(&v, 1), v.to_vec());
        assert_eq!(smooth(&v, 0), v.to_vec());
        assert_eq!(smooth(&v, 2), vec![1.0, 1.5, 2.5, 3.5, 4.5]);
        assert_eq!(smooth(&v, 3), vec![1.0, 1.5, 2.0, 3.0, 4.0]);
        // A window longer than the data is the running mean.
        assert_eq!(smooth(&v, 10), vec![1.0, 1.5, 2.0, 2.5, 3.0]);
        assert!(smooth(&[], 5).is_empty());
    }

    #[test]
    fn format_follows_the_extension() {
        assert_eq!(
            Format::from_path(Path::new("a/b.png")).unwrap(),
            Format::Png
        );
        assert_eq!(Format::from_path(Path::new("b.SVG")).unwrap(), Format::Svg);
        assert!(Format::from_path(Path::new("b.jpg")).is_err());
        assert!(Format::from_path(Path::new("b")).is_err());
    }

    #[test]
    fn tick_decimals_follow_the_span() {
        assert_eq!(tick_decimals(400.0), 0);
        assert_eq!(tick_decimals(10.0), 0);
        assert_eq!(tick_decimals(5.0), 1);
        assert_eq!(tick_decimals(0.5), 2);
    }

    #[test]
    fn the_embedded_font_registers() {
        register_embedded_font().unwrap();
    }

    /// Three experiments of very different scales (one flat, one small, one noisy and
    /// large): plotters' polygon of a thick noisy line had spikes at its sharp turns that
    /// ran past the axes to the image's edge. No colour may reach the 8-pixel frame around
    /// the figure, where only the white margin is.
    #[test]
    fn no_line_runs_past_the_axes() {
        use rand::{RngExt, SeedableRng};
        register_embedded_font().unwrap();
        let (w, h) = (1024u32, 640u32);
        for seed in 0..3u64 {
            let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let curves: Vec<Curve> = [(2000usize, 0.0, 0.0), (50, 1.0, 1.0), (300, 50.0, 100.0)]
                .iter()
                .enumerate()
                .map(|(k, &(n, rise, noise))| Curve {
                    label: format!("c{k}"),
                    env: format!("c{k}"),
                    algorithm: "ppo".into(),
                    title: "t".into(),
                    references: vec![],
                    runs: 1,
                    mean: (0..n)
                        .map(|i| rise * i as f64 / n as f64 + noise * (rng.random::<f64>() - 0.5))
                        .collect(),
                    std: vec![0.0; n],
                    x: vec![],
                    band: None,
                })
                .collect();
            let opts = PlotOptions {
                out: PathBuf::from("unused.png"),
                smooth: 1,
                title: None,
                y_label: "y".into(),
                x_label: "x".into(),
                band_note: None,
                width: w,
                height: h,
            };
            let mut rgb = vec![0u8; (w * h * 3) as usize];
            {
                let backend = GlyphText::new(BitMapBackend::with_buffer(&mut rgb, (w, h))).unwrap();
                let root = backend.into_drawing_area();
                draw(&root, &curves, &opts).unwrap();
                root.present().unwrap();
            }
            let coloured: Vec<(u32, u32)> = (0..h)
                .flat_map(|y| (0..w).map(move |x| (x, y)))
                .filter(|&(x, y)| x < 8 || y < 8 || x >= w - 8 || y >= h - 8)
                .filter(|&(x, y)| {
                    let p = &rgb[((y * w + x) * 3) as usize..][..3];
                    p[0].abs_diff(p[1]) >= 8 || p[1].abs_diff(p[2]) >= 8
                })
                .collect();
            assert!(
                coloured.is_empty(),
                "seed {seed}: {} coloured pixels in the margin, e.g. {:?}",
                coloured.len(),
                &coloured[..coloured.len().min(5)]
            );
        }
    }
}

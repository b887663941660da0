//! Animated GIFs of episodes (`pgrl render`): CartPole, Acrobot, MountainCar and Pendulum
//! drawn as Gymnasium's renderers draw them, gridworlds as a board with the greedy policy's
//! arrows, and any other env's own pictures scaled.
//!
//! Frames are drawn with plotters and encoded by its GIF backend (one full frame each).
//! Text is rasterised by [`crate::glyphs`], as for plots. Text coverage is rounded to a few levels and edges are mostly hard, so
//! that a frame usually has at most 256 colours: the encoder then keeps them exactly
//! instead of quantising each frame.

use crate::env::Image;
use crate::glyphs;
use ab_glyph::FontRef;
use anyhow::{Context, Result, anyhow, bail};
use plotters::coord::Shift;
use plotters::prelude::*;
use std::f64::consts::FRAC_PI_2;
use std::path::{Path, PathBuf};

/// Frames beyond this make large files for little gain: pass `every_nth(len, DEFAULT_MAX_FRAMES)`.
pub const DEFAULT_MAX_FRAMES: usize = 250;
/// Smallest and largest accepted width or height: below, nothing is legible; above, files
/// and memory grow for no benefit.
pub const MIN_SIDE: u32 = 64;
pub const MAX_SIDE: u32 = 2048;
/// GIF delays are in hundredths of a second, and browsers slow delays under 20 ms to 100 ms.
pub const MIN_DELAY_MS: u32 = 20;

/// What one frame shows.
#[derive(Debug, Clone, PartialEq)]
pub enum Scene {
    /// The env's own picture (Gymnasium's `render()`), scaled to fit.
    Image(Image),
    /// Gymnasium CartPole: cart position `x` (m, track ±2.4) and pole angle `theta` (rad,
    /// positive leaning right).
    CartPole { x: f64, theta: f64 },
    /// Gymnasium Acrobot: `theta1` of the first link from hanging down, `theta2` of the
    /// second relative to the first (rad).
    Acrobot { theta1: f64, theta2: f64 },
    /// Gymnasium MountainCar (and MountainCarContinuous): the car's `position` on the track
    /// (m, −1.2 to 0.6) and the flag's (`goal`: 0.5, and 0.45 for the continuous task).
    MountainCar { position: f64, goal: f64 },
    /// Gymnasium Pendulum: the rod's angle `theta` from upright (rad, positive
    /// counter-clockwise) and the torque applied to reach it (N m, ±2), drawn as an arc.
    Pendulum { theta: f64, torque: Option<f64> },
    /// A gridworld with the agent in cell `agent` (row-major, row 0 at the top).
    Grid { grid: GridPicture, agent: usize },
}

/// A gridworld's board, the same in every frame of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct GridPicture {
    pub rows: usize,
    pub cols: usize,
    /// One per cell, row-major.
    pub cells: Vec<CellLook>,
    /// The greedy action per cell (0 up, 1 down, 2 left, 3 right), row-major; empty for
    /// no arrows. Ignored on blocked, terminal and to-start cells, where the agent never acts.
    pub arrows: Vec<Option<usize>>,
}

/// How a cell is drawn.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum CellLook {
    Plain,
    /// A wall or furniture: cannot be entered.
    Blocked,
    Start,
    /// Entering gives this reward (red below zero, green above), written in the cell.
    Reward(f64),
    /// Entering ends the episode with this reward.
    Terminal(f64),
    /// Entering gives this reward and sends the agent back to the start (a cliff).
    ToStart(f64),
}

/// One frame: a scene and the caption above it.
#[derive(Debug, Clone, PartialEq)]
pub struct Frame {
    pub scene: Scene,
    /// For example "episode 1  step 37  return 36.0".
    pub caption: String,
}

/// The step between frames kept so that a `len`-step episode shows at most `max_frames`
/// frames (keep frames `0, k, 2k, ...`; multiply the delay by `k` to keep real time).
/// `max_frames` 0 counts as 1.
pub fn every_nth(len: usize, max_frames: usize) -> usize {
    len.div_ceil(max_frames.max(1)).max(1)
}

/// A size that suits the scene: Gymnasium's aspect ratios, grid cells of up to 64 px.
pub fn default_size(scene: &Scene) -> (u32, u32) {
    match scene {
        Scene::CartPole { .. } => (480, 320),
        Scene::Acrobot { .. } => (400, 430),
        Scene::MountainCar { .. } => (480, 340),
        Scene::Pendulum { .. } => (360, 360),
        Scene::Image(image) => {
            // The longer side 480 px (as CartPole's), the band on top.
            let scale = 480.0 / image.width.max(image.height).max(1) as f64;
            let w = ((image.width as f64 * scale).round() as u32).clamp(MIN_SIDE, MAX_SIDE);
            let picture = (image.height as f64 * scale).round() as u32;
            let h = (picture + caption_height(picture * 12 / 11) as u32).clamp(MIN_SIDE, MAX_SIDE);
            (w, h)
        }
        Scene::Grid { grid, .. } => {
            let longest = grid.rows.max(grid.cols).max(1) as u32;
            let cell = (600 / longest).clamp(16, 64);
            let w = (grid.cols as u32 * cell + 2 * GRID_MARGIN as u32).clamp(MIN_SIDE, MAX_SIDE);
            let board = grid.rows as u32 * cell + 2 * GRID_MARGIN as u32;
            // The band is sized from the whole height, of which it is about a twelfth.
            let h = (board + caption_height(board * 12 / 11) as u32).clamp(MIN_SIDE, MAX_SIDE);
            (w, h)
        }
    }
}

/// Writes `frames` as a looping GIF of `size` pixels, each shown for `frame_delay_ms`
/// (at least [`MIN_DELAY_MS`]). The file appears whole or not at all: it is written beside
/// `path` under a temporary name and renamed. Errors name `path`.
pub fn write_gif(
    path: &Path,
    frames: &[Frame],
    frame_delay_ms: u32,
    size: (u32, u32),
) -> Result<()> {
    let fail = || format!("cannot write {}", path.display());
    check(frames, size).with_context(fail)?;
    let font = glyphs::font()?;
    let dir = match path.parent() {
        Some(p) if !p.as_os_str().is_empty() => p.to_path_buf(),
        _ => PathBuf::from("."),
    };
    if !dir.is_dir() {
        bail!("{}: {} is not a directory", fail(), dir.display());
    }
    let name = path
        .file_name()
        .map(|s| s.to_string_lossy().into_owned())
        .unwrap_or_default();
    let tmp = dir.join(format!(".{name}.tmp-{}", std::process::id()));
    let delay = frame_delay_ms.clamp(MIN_DELAY_MS, 600_000);
    let result = (|| -> Result<()> {
        {
            let backend = BitMapBackend::gif(&tmp, size, delay)?;
            let root = backend.into_drawing_area();
            for frame in frames {
                draw_frame(&root, &font, frame)?;
                root.present().map_err(drawing_error)?;
            }
            // Dropping the backend writes the GIF trailer, and ignores a failure to.
        }
        if !ends_with_trailer(&tmp)? {
            bail!("the GIF trailer was not written");
        }
        std::fs::rename(&tmp, path)?;
        Ok(())
    })();
    if result.is_err() {
        let _ = std::fs::remove_file(&tmp);
    }
    result.with_context(fail)
}

/// Everything that would make drawing fail or mislead, before any file is touched.
fn check(frames: &[Frame], (w, h): (u32, u32)) -> Result<()> {
    if frames.is_empty() {
        bail!("no frames to draw");
    }
    for (side, v) in [("width", w), ("height", h)] {
        if !(MIN_SIDE..=MAX_SIDE).contains(&v) {
            bail!("{side} {v} px is outside {MIN_SIDE}..={MAX_SIDE}");
        }
    }
    for (i, frame) in frames.iter().enumerate() {
        if let Scene::Image(image) = &frame.scene
            && (image.width == 0
                || image.height == 0
                || image.rgb.len() != 3 * image.width as usize * image.height as usize)
        {
            bail!(
                "frame {}: a {}x{} picture of {} bytes",
                i + 1,
                image.width,
                image.height,
                image.rgb.len()
            );
        }
        if let Scene::Grid { grid, agent } = &frame.scene {
            let n = grid.rows * grid.cols;
            let what = if n == 0 {
                Some("the grid has no cells".to_string())
            } else if grid.cells.len() != n {
                Some(format!(
                    "{} cell looks for {}x{} cells",
                    grid.cells.len(),
                    grid.rows,
                    grid.cols
                ))
            } else if !grid.arrows.is_empty() && grid.arrows.len() != n {
                Some(format!("{} arrows for {n} cells", grid.arrows.len()))
            } else if let Some(a) = grid.arrows.iter().flatten().find(|&&a| a > 3) {
                Some(format!("arrow action {a} is not 0..=3"))
            } else if *agent >= n {
                Some(format!("agent cell {agent} is outside 0..{n}"))
            } else {
                None
            };
            if let Some(what) = what {
                bail!("frame {}: {what}", i + 1);
            }
        }
    }
    Ok(())
}

fn ends_with_trailer(path: &Path) -> Result<bool> {
    use std::io::{Read, Seek, SeekFrom};
    let mut f = std::fs::File::open(path)?;
    if f.seek(SeekFrom::End(0))? == 0 {
        return Ok(false);
    }
    f.seek(SeekFrom::End(-1))?;
    let mut last = [0u8];
    f.read_exact(&mut last)?;
    Ok(last[0] == 0x3B)
}

fn drawing_error<E: std::fmt::Display>(e: E) -> anyhow::Error {
    anyhow!("drawing a frame: {e}")
}

type Area<'a> = DrawingArea<BitMapBackend<'a>, Shift>;

const INK: RGBColor = RGBColor(30, 30, 30);
const CAPTION_BG: RGBColor = RGBColor(238, 238, 238);
const CAPTION_RULE: RGBColor = RGBColor(200, 200, 200);

/// Caption band height: about a twelfth of the frame, legible at small sizes.
fn caption_height(h: u32) -> i32 {
    (h as i32 / 12).clamp(20, 36)
}

fn draw_frame(root: &Area, font: &FontRef, frame: &Frame) -> Result<()> {
    let (w, h) = root.dim_in_pixel();
    let (w, h) = (w as i32, h as i32);
    root.fill(&WHITE).map_err(drawing_error)?;
    let band = caption_height(h as u32);
    rect(root, (0, 0), (w, band), CAPTION_BG)?;
    line(root, (0, band), (w, band), CAPTION_RULE, 1)?;
    // Shrink a long caption to fit rather than cut it.
    let pad = (band / 3).max(4);
    let size = fit(
        font,
        &frame.caption,
        band as f32 * 0.6,
        (w - 2 * pad) as f32,
    );
    text(
        root,
        font,
        &frame.caption,
        (pad, band / 2),
        size,
        INK,
        false,
    )?;
    let scene = (0, band + 1, w, h);
    match &frame.scene {
        Scene::CartPole { x, theta } => draw_cartpole(root, scene, *x, *theta),
        Scene::Acrobot { theta1, theta2 } => draw_acrobot(root, font, scene, *theta1, *theta2),
        Scene::MountainCar { position, goal } => draw_mountain_car(root, scene, *position, *goal),
        Scene::Pendulum { theta, torque } => draw_pendulum(root, scene, *theta, *torque),
        Scene::Grid { grid, agent } => draw_grid(root, font, scene, grid, *agent),
        Scene::Image(image) => draw_image(root, scene, image),
    }
}

/// `image` scaled (nearest pixel, aspect kept) and centred in the bounds.
fn draw_image(root: &Area, (x0, y0, x1, y1): Bounds, image: &Image) -> Result<()> {
    let (w, h) = ((x1 - x0).max(1) as f64, (y1 - y0).max(1) as f64);
    let scale = (w / image.width as f64).min(h / image.height as f64);
    let (dw, dh) = (
        (image.width as f64 * scale).floor() as i32,
        (image.height as f64 * scale).floor() as i32,
    );
    let (ox, oy) = (x0 + (x1 - x0 - dw) / 2, y0 + (y1 - y0 - dh) / 2);
    for y in 0..dh {
        let sy = ((y as f64 / scale) as u32).min(image.height - 1);
        for x in 0..dw {
            let sx = ((x as f64 / scale) as u32).min(image.width - 1);
            let at = 3 * (sy as usize * image.width as usize + sx as usize);
            let p = &image.rgb[at..at + 3];
            root.draw_pixel((ox + x, oy + y), &RGBColor(p[0], p[1], p[2]))
                .map_err(drawing_error)?;
        }
    }
    Ok(())
}

/// A rectangle's box as (left, top, right, bottom) in pixels.
type Bounds = (i32, i32, i32, i32);

/// Pixel coordinate of `v`, bounded so that a wild state (far off screen, or not finite)
/// cannot make the rasteriser walk millions of rows.
fn px(v: f64) -> i32 {
    v.clamp(-10_000.0, 10_000.0).round() as i32
}

fn rect(root: &Area, (x0, y0): (i32, i32), (x1, y1): (i32, i32), c: RGBColor) -> Result<()> {
    root.draw(&Rectangle::new([(x0, y0), (x1, y1)], c.filled()))
        .map_err(drawing_error)
}

fn line(root: &Area, a: (i32, i32), b: (i32, i32), c: RGBColor, width: u32) -> Result<()> {
    root.draw(&PathElement::new(vec![a, b], c.stroke_width(width)))
        .map_err(drawing_error)
}

fn polygon(root: &Area, points: Vec<(i32, i32)>, c: RGBColor) -> Result<()> {
    root.draw(&Polygon::new(points, c.filled()))
        .map_err(drawing_error)
}

fn disc(root: &Area, centre: (i32, i32), radius: i32, c: RGBColor) -> Result<()> {
    root.draw(&Circle::new(centre, radius.max(1), c.filled()))
        .map_err(drawing_error)
}

/// The rectangle `l..r` by `b..t` (y up) rotated by `angle` (anticlockwise, y up) about
/// the origin, moved to `at`, in screen pixels (y down).
fn rotated_box((l, r, b, t): (f64, f64, f64, f64), angle: f64, at: (f64, f64)) -> Vec<(i32, i32)> {
    let (s, c) = angle.sin_cos();
    [(l, b), (l, t), (r, t), (r, b)]
        .into_iter()
        .map(|(x, y)| (px(at.0 + x * c - y * s), px(at.1 - (x * s + y * c))))
        .collect()
}

/// Gymnasium's cart-pole picture: the world is 4.8 m wide (x threshold 2.4 each side), the
/// cart 0.4 × 0.24 m, the pole 1 m long and 0.08 m wide on an axle a quarter of the cart's
/// height above its centre, which sits on the track.
fn draw_cartpole(root: &Area, (x0, y0, x1, y1): Bounds, x: f64, theta: f64) -> Result<()> {
    let (w, h) = (f64::from(x1 - x0), f64::from(y1 - y0));
    // Fit the width, and the height from below the cart to above the upright pole.
    let scale = (w / 4.8).min(h / 1.5);
    let cart = (0.4 * scale, 0.24 * scale);
    let pole = (0.08 * scale, 1.0 * scale);
    let track_y = f64::from(y0) + h / 2.0 + 0.45 * scale;
    let cart_x = f64::from(x0) + w / 2.0 + x * scale;
    line(root, (x0, px(track_y)), (x1, px(track_y)), BLACK, 1)?;
    let (cw, ch) = (cart.0 / 2.0, cart.1 / 2.0);
    polygon(
        root,
        rotated_box((-cw, cw, -ch, ch), 0.0, (cart_x, track_y)),
        BLACK,
    )?;
    let axle = (cart_x, track_y - cart.1 / 4.0);
    let half = pole.0 / 2.0;
    let shape = (-half, half, -half, pole.1 - half);
    polygon(
        root,
        rotated_box(shape, -theta, axle),
        RGBColor(202, 152, 101),
    )?;
    disc(
        root,
        (px(axle.0), px(axle.1)),
        px(half),
        RGBColor(129, 132, 203),
    )
}

/// Gymnasium's acrobot picture: links of 1 m from a fixed pivot, 0.2 m wide, joints as
/// discs, and the line at height 1 m that the tip must rise above.
fn draw_acrobot(
    root: &Area,
    font: &FontRef,
    (x0, y0, x1, y1): Bounds,
    t1: f64,
    t2: f64,
) -> Result<()> {
    let (w, h) = (f64::from(x1 - x0), f64::from(y1 - y0));
    let bound = 2.2;
    let scale = w.min(h) / (2.0 * bound);
    let (cx, cy) = (f64::from(x0) + w / 2.0, f64::from(y0) + h / 2.0);
    let to_screen = |(x, y): (f64, f64)| (cx + x * scale, cy - y * scale);
    let target = to_screen((0.0, 1.0)).1;
    let grey = RGBColor(120, 120, 120);
    line(
        root,
        (px(cx - bound * scale), px(target)),
        (px(cx + bound * scale), px(target)),
        BLACK,
        1,
    )?;
    let label_px = (scale * 0.22).max(9.0) as f32;
    text(
        root,
        font,
        "target height",
        (px(cx - bound * scale), px(target - label_px as f64 * 0.8)),
        label_px,
        grey,
        false,
    )?;
    let p1 = (t1.sin(), -t1.cos());
    let link = RGBColor(0, 204, 204);
    let joint = RGBColor(204, 204, 0);
    let half = 0.1 * scale;
    for (start, angle) in [((0.0, 0.0), t1 - FRAC_PI_2), (p1, t1 + t2 - FRAC_PI_2)] {
        let at = to_screen(start);
        polygon(
            root,
            rotated_box((0.0, scale, -half, half), angle, at),
            link,
        )?;
        disc(root, (px(at.0), px(at.1)), px(half), joint)?;
    }
    Ok(())
}

/// Gymnasium's pendulum picture: a rod of length 1 (0.2 wide, Gymnasium's 204, 77, 77) from
/// a pivot at the centre, upright at θ = 0, a disc at the pivot, and the torque as an arc
/// around it whose length grows with |u| (Gymnasium draws an arrow image there).
fn draw_pendulum(
    root: &Area,
    (x0, y0, x1, y1): Bounds,
    theta: f64,
    torque: Option<f64>,
) -> Result<()> {
    let (w, h) = (f64::from(x1 - x0), f64::from(y1 - y0));
    let scale = w.min(h) / 2.4;
    let pivot = (f64::from(x0) + w / 2.0, f64::from(y0) + h / 2.0);
    let half = 0.1 * scale;
    // Screen y points down: the rod upright at θ = 0, turning counter-clockwise for θ > 0.
    polygon(
        root,
        rotated_box((-half, half, -half, scale), theta, pivot),
        RGBColor(204, 77, 77),
    )?;
    let tip = (pivot.0 - scale * theta.sin(), pivot.1 - scale * theta.cos());
    disc(
        root,
        (px(tip.0), px(tip.1)),
        px(half),
        RGBColor(204, 77, 77),
    )?;
    disc(root, (px(pivot.0), px(pivot.1)), px(0.05 * scale), BLACK)?;
    if let Some(u) = torque.filter(|u| u.abs() > 1e-3) {
        let r = 0.35 * scale;
        let sweep = (u.abs() / 2.0).min(1.0) * std::f64::consts::PI;
        let points: Vec<(i32, i32)> = (0..=24)
            .map(|i| {
                let a = u.signum() * sweep * f64::from(i) / 24.0;
                (px(pivot.0 - r * a.sin()), px(pivot.1 + r * a.cos()))
            })
            .collect();
        root.draw(&PathElement::new(points, BLACK.stroke_width(2)))
            .map_err(drawing_error)?;
    }
    Ok(())
}

/// Gymnasium's mountain-car picture: the track `sin(3x) * 0.45 + 0.55` over x in
/// [−1.2, 0.6] (100 points), the car 0.12 × 0.06 m on wheels 0.03 m above the track, tilted
/// by `cos(3x)` rad as Gymnasium tilts it, and the flag at `goal` on a 0.15 m pole (Gymnasium
/// draws at 600 px for the track's 1.8 m: a car of 40 × 20 px, wheels of radius 8 px).
fn draw_mountain_car(
    root: &Area,
    (x0, y0, x1, y1): Bounds,
    position: f64,
    goal: f64,
) -> Result<()> {
    use crate::env::MountainCar;
    use crate::env::mountain_car::height;
    let (min, max) = MountainCar::POSITION_RANGE;
    let (w, h) = (f64::from(x1 - x0), f64::from(y1 - y0));
    // Fit the track's width, and the height from its foot to the top of the flag.
    let scale = (w / (max - min)).min(h / 1.2);
    let left = f64::from(x0) + (w - (max - min) * scale) / 2.0;
    let bottom = f64::from(y1) - 0.02 * scale;
    let to_screen = |x: f64, y: f64| (left + (x - min) * scale, bottom - y * scale);
    let track: Vec<(i32, i32)> = (0..100)
        .map(|i| {
            let x = min + (max - min) * f64::from(i) / 99.0;
            let (sx, sy) = to_screen(x, height(x));
            (px(sx), px(sy))
        })
        .collect();
    root.draw(&PathElement::new(track, BLACK.stroke_width(2)))
        .map_err(drawing_error)?;

    let flag = to_screen(goal, height(goal));
    let top = flag.1 - 0.15 * scale;
    line(
        root,
        (px(flag.0), px(flag.1)),
        (px(flag.0), px(top)),
        BLACK,
        1,
    )?;
    polygon(
        root,
        vec![
            (px(flag.0), px(top)),
            (px(flag.0), px(top + 0.03 * scale)),
            (px(flag.0 + 0.075 * scale), px(top + 0.015 * scale)),
        ],
        RGBColor(204, 204, 0),
    )?;

    let angle = (3.0 * position).cos();
    let clearance = 0.03 * scale;
    let at = to_screen(position, height(position));
    let at = (at.0, at.1 - clearance);
    let (cw, ch) = (0.12 * scale, 0.06 * scale);
    polygon(
        root,
        rotated_box((-cw / 2.0, cw / 2.0, 0.0, ch), angle, at),
        BLACK,
    )?;
    let (s, c) = angle.sin_cos();
    for dx in [cw / 4.0, -cw / 4.0] {
        let wheel = (at.0 + dx * c, at.1 - dx * s);
        disc(
            root,
            (px(wheel.0), px(wheel.1)),
            px(ch / 2.5),
            RGBColor(128, 128, 128),
        )?;
    }
    Ok(())
}

/// Margin around the board, in pixels.
const GRID_MARGIN: i32 = 8;

fn reward_colours(v: f64, strong: bool) -> (RGBColor, RGBColor) {
    match (v.partial_cmp(&0.0), strong) {
        (Some(std::cmp::Ordering::Less), false) => (RGBColor(246, 204, 204), RGBColor(150, 30, 30)),
        (Some(std::cmp::Ordering::Less), true) => (RGBColor(236, 170, 170), RGBColor(140, 20, 20)),
        (Some(std::cmp::Ordering::Greater), false) => {
            (RGBColor(206, 236, 206), RGBColor(25, 105, 25))
        }
        (Some(std::cmp::Ordering::Greater), true) => {
            (RGBColor(168, 222, 168), RGBColor(20, 95, 20))
        }
        _ => (RGBColor(232, 232, 232), INK),
    }
}

/// A reward as written in a cell: sign always shown, with a true minus sign.
fn reward_label(v: f64) -> String {
    let s = if (v - v.round()).abs() < 1e-9 {
        format!("{v:+.0}")
    } else {
        let s = format!("{v:+.2}");
        s.trim_end_matches('0').to_string()
    };
    s.replace('-', "\u{2212}")
}

fn draw_grid(
    root: &Area,
    font: &FontRef,
    (x0, y0, x1, y1): Bounds,
    g: &GridPicture,
    agent: usize,
) -> Result<()> {
    let m = GRID_MARGIN;
    let cell = ((x1 - x0 - 2 * m) / g.cols as i32)
        .min((y1 - y0 - 2 * m) / g.rows as i32)
        .max(4);
    let (bw, bh) = (cell * g.cols as i32, cell * g.rows as i32);
    let left = x0 + (x1 - x0 - bw) / 2;
    let top = y0 + (y1 - y0 - bh) / 2;
    let origin = |i: usize| {
        (
            left + (i % g.cols) as i32 * cell,
            top + (i / g.cols) as i32 * cell,
        )
    };
    let colours = |look: CellLook| match look {
        CellLook::Plain => (WHITE, INK),
        CellLook::Blocked => (RGBColor(64, 64, 64), WHITE),
        CellLook::Start => (RGBColor(212, 226, 246), RGBColor(30, 60, 120)),
        CellLook::Reward(v) => reward_colours(v, false),
        CellLook::Terminal(v) => reward_colours(v, true),
        CellLook::ToStart(_) => (RGBColor(226, 200, 160), RGBColor(100, 60, 10)),
    };
    for (i, &look) in g.cells.iter().enumerate() {
        let (x, y) = origin(i);
        let (fill, ink) = colours(look);
        rect(root, (x, y), (x + cell, y + cell), fill)?;
        if let CellLook::Terminal(_) = look {
            // A frame inside the cell marks the episode's end.
            let inset = (cell / 10).max(2);
            for k in 0..(cell / 20).max(2) {
                let (a, b) = (inset + k, cell - inset - k);
                root.draw(&Rectangle::new(
                    [(x + a, y + a), (x + b, y + b)],
                    ink.stroke_width(1),
                ))
                .map_err(drawing_error)?;
            }
        }
    }
    let line_grey = RGBColor(175, 175, 175);
    for r in 0..=g.rows as i32 {
        line(
            root,
            (left, top + r * cell),
            (left + bw, top + r * cell),
            line_grey,
            1,
        )?;
    }
    for c in 0..=g.cols as i32 {
        line(
            root,
            (left + c * cell, top),
            (left + c * cell, top + bh),
            line_grey,
            1,
        )?;
    }
    let acts = |look: CellLook| {
        !matches!(
            look,
            CellLook::Blocked | CellLook::Terminal(_) | CellLook::ToStart(_)
        )
    };
    let arrow_of = |i: usize| {
        g.arrows
            .get(i)
            .copied()
            .flatten()
            .filter(|_| acts(g.cells[i]))
    };
    for i in 0..g.cells.len() {
        if let (Some(a), true) = (arrow_of(i), i != agent) {
            arrow(root, origin(i), cell, a, RGBColor(110, 110, 110))?;
        }
    }
    // Centred labels go under the agent, who stands on them; corner labels over it, so
    // that it never hides them (they are small enough to clear it).
    let labels = |centred: bool| -> Result<()> {
        let cell_f = cell as f32;
        for (i, &look) in g.cells.iter().enumerate() {
            // (text, size and height of its centre as fractions of the cell)
            let label = match (look, centred) {
                (CellLook::Start, false) => ("start".to_string(), 0.2, 0.0),
                (CellLook::Reward(v) | CellLook::ToStart(v), false) => (reward_label(v), 0.25, 0.0),
                (CellLook::Terminal(v), true) => (reward_label(v), 0.3, 0.5),
                (CellLook::ToStart(_), true) => ("\u{21ba}".to_string(), 0.4, 0.6),
                _ => continue,
            };
            let (words, k, h) = label;
            let room = cell_f * if centred { 0.7 } else { 0.8 };
            let size = fit(font, &words, (cell_f * k).max(9.0), room);
            if size < 7.0 {
                continue;
            }
            let (x, y) = origin(i);
            let at = if centred {
                (x + cell / 2, y + px(f64::from(cell_f * h)))
            } else {
                (x + cell / 10, y + cell / 12 + px(f64::from(size) * 0.4))
            };
            text(root, font, &words, at, size, colours(look).1, centred)?;
        }
        Ok(())
    };
    labels(true)?;
    let (x, y) = origin(agent);
    let centre = (x + cell / 2, y + cell / 2);
    let r = px(f64::from(cell) * 0.25);
    disc(root, centre, r, RGBColor(120, 55, 0))?;
    disc(root, centre, r - (cell / 24).max(1), RGBColor(245, 140, 20))?;
    if let Some(a) = arrow_of(agent) {
        arrow(root, (x, y), cell, a, WHITE)?;
    }
    labels(false)
}

/// `size`, shrunk so that `s` is at most `width` px wide.
fn fit(font: &FontRef, s: &str, size: f32, width: f32) -> f32 {
    let w = glyphs::width(font, s, size);
    if w > width { size * width / w } else { size }
}

/// An arrow centred in the cell at `(x, y)` pointing in direction `action`.
fn arrow(root: &Area, (x, y): (i32, i32), cell: i32, action: usize, c: RGBColor) -> Result<()> {
    let (dx, dy) = match action {
        0 => (0.0, -1.0),
        1 => (0.0, 1.0),
        2 => (-1.0, 0.0),
        _ => (1.0, 0.0),
    };
    let s = f64::from(cell);
    let (cx, cy) = (f64::from(x) + s / 2.0, f64::from(y) + s / 2.0);
    let (half, head, wing, shaft) = (0.22 * s, 0.16 * s, 0.1 * s, (0.025 * s).max(1.0));
    let tip = (cx + dx * half, cy + dy * half);
    let base = (tip.0 - dx * head, tip.1 - dy * head);
    let tail = (cx - dx * half, cy - dy * half);
    // Perpendicular to the direction.
    let (nx, ny) = (-dy, dx);
    polygon(
        root,
        vec![
            (px(tail.0 + nx * shaft), px(tail.1 + ny * shaft)),
            (px(base.0 + nx * shaft), px(base.1 + ny * shaft)),
            (px(base.0 - nx * shaft), px(base.1 - ny * shaft)),
            (px(tail.0 - nx * shaft), px(tail.1 - ny * shaft)),
        ],
        c,
    )?;
    polygon(
        root,
        vec![
            (px(tip.0), px(tip.1)),
            (px(base.0 + nx * wing), px(base.1 + ny * wing)),
            (px(base.0 - nx * wing), px(base.1 - ny * wing)),
        ],
        c,
    )
}

/// Draws `s` at `size` px with its capitals centred vertically on `at.1`, starting at
/// `at.0` (or centred on it). Coverage is rounded to eighths to keep the palette small.
fn text(
    root: &Area,
    font: &FontRef,
    s: &str,
    at: (i32, i32),
    size: f32,
    c: RGBColor,
    centred: bool,
) -> Result<()> {
    let cap = glyphs::cap_height(font, size, 0.73);
    let start = if centred {
        at.0 as f32 - glyphs::width(font, s, size) / 2.0
    } else {
        at.0 as f32
    };
    let pixels = glyphs::coverage(font, s, size, start, at.1 as f32 + cap / 2.0);
    for (x, y, v) in pixels {
        let v = (v.clamp(0.0, 1.0) * 8.0).round() / 8.0;
        if v > 0.0 {
            root.draw_pixel((x, y), &c.mix(f64::from(v)))
                .map_err(drawing_error)?;
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A temp dir for one test, removed at the end.
    struct TestDir(std::path::PathBuf);

    impl TestDir {
        fn new() -> Self {
            use std::sync::atomic::{AtomicUsize, Ordering};
            static NEXT: AtomicUsize = AtomicUsize::new(0);
            let path = std::env::temp_dir().join(format!(
                "pgrl-render-{}-{}",
                std::process::id(),
                NEXT.fetch_add(1, Ordering::SeqCst)
            ));
            std::fs::create_dir_all(&path).unwrap();
            Self(path)
        }
        fn path(&self) -> &std::path::Path {
            &self.0
        }
    }

    impl Drop for TestDir {
        fn drop(&mut self) {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }

    fn cat_grid() -> GridPicture {
        let mut cells = vec![CellLook::Plain; 25];
        cells[0] = CellLook::Start;
        for (r, c) in [(0, 3), (4, 1)] {
            cells[r * 5 + c] = CellLook::Reward(-8.0);
        }
        for (r, c) in [(2, 1), (2, 2), (2, 3), (3, 2)] {
            cells[r * 5 + c] = CellLook::Blocked;
        }
        cells[24] = CellLook::Terminal(10.0);
        GridPicture {
            rows: 5,
            cols: 5,
            cells,
            arrows: vec![Some(3); 25],
        }
    }

    fn frames_of(scene: impl Fn(usize) -> Scene, n: usize) -> Vec<Frame> {
        (0..n)
            .map(|t| Frame {
                scene: scene(t),
                caption: format!("episode 1  step {t}  return {t}.0"),
            })
            .collect()
    }

    fn decode(path: &Path) -> (u16, u16, Vec<u16>) {
        let mut options = gif::DecodeOptions::new();
        options.set_color_output(gif::ColorOutput::RGBA);
        let mut d = options
            .read_info(std::fs::File::open(path).unwrap())
            .unwrap();
        let (w, h) = (d.width(), d.height());
        let mut delays = Vec::new();
        while let Some(f) = d.read_next_frame().unwrap() {
            delays.push(f.delay);
        }
        (w, h, delays)
    }

    #[test]
    fn every_nth_keeps_at_most_max_frames() {
        assert_eq!(every_nth(500, 250), 2);
        assert_eq!(every_nth(501, 250), 3);
        assert_eq!(every_nth(100, 250), 1);
        assert_eq!(every_nth(0, 250), 1);
        assert_eq!(every_nth(10, 0), 10);
        for len in 0..600 {
            let k = every_nth(len, 97);
            assert!((0..len).step_by(k).count() <= 97, "{len}");
        }
    }

    #[test]
    fn a_gif_has_one_frame_per_frame_given() {
        let dir = TestDir::new();
        let cases = [
            (
                "cartpole.gif",
                frames_of(
                    |t| Scene::CartPole {
                        x: t as f64 * 0.1,
                        theta: 0.05 * t as f64,
                    },
                    7,
                ),
            ),
            (
                "acrobot.gif",
                frames_of(
                    |t| Scene::Acrobot {
                        theta1: t as f64,
                        theta2: 0.5,
                    },
                    3,
                ),
            ),
            (
                "mountaincar.gif",
                frames_of(
                    |t| Scene::MountainCar {
                        position: -1.2 + 0.3 * t as f64,
                        goal: 0.5,
                    },
                    7,
                ),
            ),
            (
                "pendulum.gif",
                frames_of(
                    |t| Scene::Pendulum {
                        theta: 0.7 * t as f64,
                        torque: Some(0.6 * t as f64 - 2.0),
                    },
                    7,
                ),
            ),
            (
                "grid.gif",
                frames_of(
                    |t| Scene::Grid {
                        grid: cat_grid(),
                        agent: t,
                    },
                    5,
                ),
            ),
        ];
        for (name, frames) in cases {
            let path = dir.path().join(name);
            let size = default_size(&frames[0].scene);
            write_gif(&path, &frames, 40, size).unwrap();
            let (w, h, delays) = decode(&path);
            assert_eq!((u32::from(w), u32::from(h)), size, "{name}");
            assert_eq!(delays, vec![4; frames.len()], "{name}");
        }
        // Only the GIFs: no temporary file is left behind.
        assert_eq!(std::fs::read_dir(dir.path()).unwrap().count(), 5);
    }

    #[test]
    fn a_cartpole_episode_stays_small() {
        // 50 of the 250 frames that a 500-step episode keeps: a fifth of the 2 MB budget.
        let dir = TestDir::new();
        let path = dir.path().join("c.gif");
        let frames = frames_of(
            |t| {
                let s = t as f64 * 0.1;
                Scene::CartPole {
                    x: 1.5 * s.sin(),
                    theta: 0.2 * (1.7 * s).sin(),
                }
            },
            50,
        );
        write_gif(&path, &frames, 40, (480, 320)).unwrap();
        let bytes = std::fs::metadata(&path).unwrap().len();
        assert!(bytes <= 2_000_000 / 5, "{bytes} bytes");
    }

    #[test]
    fn bad_input_is_an_error_naming_the_path() {
        let dir = TestDir::new();
        let one = frames_of(|_| Scene::CartPole { x: 0.0, theta: 0.0 }, 1);
        let missing = dir.path().join("no/such/dir/a.gif");
        let e = write_gif(&missing, &one, 40, (480, 320)).unwrap_err();
        assert!(
            format!("{e:#}").contains(&missing.display().to_string()),
            "{e:#}"
        );

        let path = dir.path().join("a.gif");
        for size in [(0, 320), (480, 10), (5000, 320)] {
            let e = write_gif(&path, &one, 40, size).unwrap_err();
            assert!(format!("{e:#}").contains("a.gif"), "{e:#}");
        }
        assert!(write_gif(&path, &[], 40, (480, 320)).is_err());
        let mut grid = cat_grid();
        let bad_agent = frames_of(
            |_| Scene::Grid {
                grid: grid.clone(),
                agent: 25,
            },
            1,
        );
        assert!(write_gif(&path, &bad_agent, 40, (336, 382)).is_err());
        grid.cells.pop();
        let bad_cells = frames_of(
            |_| Scene::Grid {
                grid: grid.clone(),
                agent: 0,
            },
            1,
        );
        assert!(write_gif(&path, &bad_cells, 40, (336, 382)).is_err());
        assert!(!path.exists());
    }

    #[test]
    fn wild_states_are_drawn_without_panic() {
        let dir = TestDir::new();
        let path = dir.path().join("w.gif");
        let wild = [f64::NAN, f64::INFINITY, f64::NEG_INFINITY, 1e300, -7.0];
        let frames: Vec<Frame> = wild
            .iter()
            .flat_map(|&v| {
                [
                    Scene::CartPole { x: v, theta: v },
                    Scene::Acrobot {
                        theta1: v,
                        theta2: v,
                    },
                    Scene::MountainCar {
                        position: v,
                        goal: v,
                    },
                    Scene::Pendulum {
                        theta: v,
                        torque: Some(v),
                    },
                ]
            })
            .map(|scene| Frame {
                scene,
                caption: String::new(),
            })
            .collect();
        write_gif(&path, &frames, 40, (200, 150)).unwrap();
        assert_eq!(decode(&path).2.len(), wild.len() * 4);
    }

    #[test]
    fn a_failed_write_leaves_the_old_file() {
        let dir = TestDir::new();
        let path = dir.path().join("a.gif");
        let one = frames_of(|_| Scene::CartPole { x: 0.0, theta: 0.0 }, 2);
        write_gif(&path, &one, 40, (480, 320)).unwrap();
        assert!(write_gif(&path, &one, 40, (1, 1)).is_err());
        assert_eq!(decode(&path).2.len(), 2);
    }

    #[test]
    fn reward_labels_are_signed() {
        assert_eq!(reward_label(10.0), "+10");
        assert_eq!(reward_label(-8.0), "\u{2212}8");
        assert_eq!(reward_label(-0.05), "\u{2212}0.05");
        assert_eq!(reward_label(0.5), "+0.5");
    }
}

//! Text rasterised with ab_glyph from the embedded DejaVu Sans, for plots (`plot.rs`) and
//! renders (`render.rs`): plotters 0.3.7's own ab_glyph text drops each glyph's left side
//! bearing (uneven letter spacing, "lea rning"), and an embedded font needs no system
//! fonts. DejaVu Sans is in `assets/fonts/`, from the upstream 2.37 release as packaged on
//! npm as `dejavu-fonts-ttf` (Bitstream Vera / Arev licence beside it).

use ab_glyph::{Font, FontRef, PxScale, ScaleFont, point};
use anyhow::{Result, anyhow};

/// The embedded font file.
pub static FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSans.ttf");

/// The embedded font, parsed.
pub fn font() -> Result<FontRef<'static>> {
    FontRef::try_from_slice(FONT)
        .map_err(|_| anyhow!("the embedded font DejaVuSans.ttf is invalid"))
}

/// The height of a capital H above the baseline at `size` px (`fallback` × size without
/// one).
pub fn cap_height(font: &FontRef, size: f32, fallback: f32) -> f32 {
    let f = font.as_scaled(PxScale::from(size));
    f.outline_glyph(f.scaled_glyph('H'))
        .map_or(fallback * size, |g| -g.px_bounds().min.y)
}

/// Width of `s` at `size` px: advances plus kerning, as [`coverage`] lays it out.
pub fn width(font: &FontRef, s: &str, size: f32) -> f32 {
    let f = font.as_scaled(PxScale::from(size));
    let mut w = 0.0;
    let mut prev = None;
    for c in s.chars() {
        let id = f.glyph_id(c);
        if let Some(p) = prev {
            w += f.kern(p, id);
        }
        w += f.h_advance(id);
        prev = Some(id);
    }
    w
}

/// The coverage (0 to about 1) of each pixel `s` touches at `size` px, its first glyph's
/// origin at `x`, its baseline at `baseline`: `(x, y, coverage)`, a pixel once per glyph.
pub fn coverage(font: &FontRef, s: &str, size: f32, x: f32, baseline: f32) -> Vec<(i32, i32, f32)> {
    let scale = PxScale::from(size);
    let f = font.as_scaled(scale);
    let mut pixels = Vec::new();
    let mut caret = x;
    let mut prev = None;
    for ch in s.chars() {
        let id = f.glyph_id(ch);
        if let Some(p) = prev {
            caret += f.kern(p, id);
        }
        let glyph = id.with_scale_and_position(scale, point(caret, baseline));
        if let Some(outline) = f.outline_glyph(glyph) {
            let b = outline.px_bounds();
            outline.draw(|gx, gy, v| {
                pixels.push((b.min.x as i32 + gx as i32, b.min.y as i32 + gy as i32, v))
            });
        }
        caret += f.h_advance(id);
        prev = Some(id);
    }
    pixels
}

//! pygame's drawing calls as Gymnasium's classic-control renderers use them, on
//! [`RgbImage`] through [`Coverage`]; and pygame's `Vector2.rotate_rad`.

use super::{Coverage, Rgb, RgbImage};

/// `gfxdraw.aapolygon` followed by `gfxdraw.filled_polygon`: pygame truncates the
/// vertices to integers, fills the pixels whose centres are inside, and the anti-aliased
/// outline adds half a pixel all round, hence the 0.5 growth. Convex polygons only.
pub fn aa_filled_polygon(img: &mut RgbImage, pts: &[(f64, f64)], color: Rgb) {
    let pts: Vec<(f64, f64)> = pts.iter().map(|&(x, y)| (x.trunc(), y.trunc())).collect();
    let mut mask = Coverage::new(img.width, img.height);
    mask.add_convex_polygon(&pts, 0.5);
    img.paint(&mask, color);
}

/// `gfxdraw.aacircle` followed by `gfxdraw.filled_circle` at an integer centre and radius:
/// the filled pixels reach radius `r` and the anti-aliased rim half a pixel beyond.
pub fn aa_filled_circle(img: &mut RgbImage, x: i64, y: i64, r: i64, color: Rgb) {
    if r < 0 {
        return;
    }
    let mut mask = Coverage::new(img.width, img.height);
    mask.add_disk(x as f64, y as f64, r as f64 + 0.5);
    img.paint(&mask, color);
}

/// `pygame.draw.aalines(closed=False)`: the segments are drawn one after the other, so
/// the pixels at shared endpoints are blended twice, as in pygame.
pub fn aalines(img: &mut RgbImage, pts: &[(f64, f64)], color: Rgb) {
    for w in pts.windows(2) {
        aaline(img, w[0], w[1], color);
    }
}

/// `pygame.draw.aaline` (blend on): Xiaolin Wu's line with the conventions pygame uses:
/// pixel centres on integers, single precision (pygame takes the points as C floats),
/// every column along the major axis gets one pixel of ink split between the two pixels the
/// line passes between, the end columns are weighted by how much of them the segment spans,
/// and colours blend with truncation.
pub fn aaline(img: &mut RgbImage, from: (f64, f64), to: (f64, f64), color: Rgb) {
    let (mut p0, mut p1) = ((from.0 as f32, from.1 as f32), (to.0 as f32, to.1 as f32));
    if ![p0.0, p0.1, p1.0, p1.1].iter().all(|v| v.is_finite()) {
        return;
    }
    if (p1.0 - p0.0).abs() < 1e-4 && (p1.1 - p0.1).abs() < 1e-4 {
        // A zero-length line is one pixel at full strength.
        blend_trunc(img, (p0.0 + 0.5).floor() as i64, (p0.1 + 0.5).floor() as i64, color, 1.0);
        return;
    }
    // Walk along the major axis; `steep` lines swap the roles of x and y.
    let steep = (p1.1 - p0.1).abs() > (p1.0 - p0.0).abs();
    if steep {
        p0 = (p0.1, p0.0);
        p1 = (p1.1, p1.0);
    }
    if p0.0 > p1.0 {
        std::mem::swap(&mut p0, &mut p1);
    }
    let gradient = (p1.1 - p0.1) / (p1.0 - p0.0);
    // Splits `weight` between the two pixels of `column` around the minor coordinate.
    let mut column = |major: i64, minor: f32, weight: f32| {
        let below = minor.floor();
        let frac = minor - below;
        for (m, w) in [(below as i64, 1.0 - frac), (below as i64 + 1, frac)] {
            if w > 0.0 {
                let (x, y) = if steep { (m, major) } else { (major, m) };
                blend_trunc(img, x, y, color, w * weight);
            }
        }
    };

    let first = p0.0.floor();
    let mut minor = p0.1 + gradient * (first - p0.0);
    column(first as i64, minor, 1.0 - (p0.0 - first));
    let last = p1.0.ceil();
    column(last as i64, p1.1 + gradient * (last - p1.0), 1.0 - (last - p1.0));
    // Accumulated in f32 like the reference, which decides a few rounding ties.
    minor += gradient;
    for major in first as i64 + 1..last as i64 {
        column(major, minor, 1.0);
        minor += gradient;
    }
}

/// Blends with opacity `b` and truncates, as pygame's anti-aliased lines do.
fn blend_trunc(img: &mut RgbImage, x: i64, y: i64, color: Rgb, brightness: f32) {
    let Some(bg) = img.get(x, y) else { return };
    let mut out = [0u8; 3];
    for ((o, &c), &b) in out.iter_mut().zip(&color).zip(&bg) {
        *o = (brightness * c as f32 + (1.0 - brightness) * b as f32).clamp(0.0, 255.0) as u8;
    }
    img.set(x, y, out);
}

/// `gfxdraw.vline`: the pixels of column `x` from row `y1` to `y2` inclusive, no blending.
pub fn vline(img: &mut RgbImage, x: i64, y1: i64, y2: i64, color: Rgb) {
    let (lo, hi) = (y1.min(y2), y1.max(y2));
    // Clip first so an absurd range cannot loop for long.
    for y in lo.max(0)..=hi.min(img.height as i64 - 1) {
        img.set(x, y, color);
    }
}

/// pygame's `Vector2.rotate_rad`: the angle is reduced to [0, 2π) and multiples of 90° (within
/// pygame's epsilon 1e-6) rotate exactly, which decides where truncated vertices land.
pub(crate) fn rotate_rad((x, y): (f64, f64), angle: f64) -> (f64, f64) {
    const EPS: f64 = 1e-6;
    let tau = 2.0 * std::f64::consts::PI;
    let mut a = angle % tau;
    if a < 0.0 {
        a += tau;
    }
    let half_pi = std::f64::consts::FRAC_PI_2;
    if (a + EPS) % half_pi < 2.0 * EPS {
        match ((a + EPS) / half_pi) as i64 {
            1 => return (-y, x),
            2 => return (-x, -y),
            3 => return (y, -x),
            _ => return (x, y),
        }
    }
    let (s, c) = a.sin_cos();
    (c * x - s * y, s * x + c * y)
}

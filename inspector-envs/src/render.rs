//! A small software rasterizer that reproduces the pygame drawing calls Gymnasium's
//! classic-control `render()` methods make, so native envs can produce `rgb_array` frames
//! without Python: shapes anti-aliased by coverage on an 8×8 grid per pixel ([`Coverage`]), the
//! pygame calls mapped onto it in [`gfx`]. Details (pygame's conventions, which call becomes
//! what): docs/envs.md, "Rendering".

use std::io::Cursor;

/// An RGB8 image, row-major, 3 bytes per pixel (what Gymnasium's `rgb_array` holds).
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbImage {
    pub width: u32,
    pub height: u32,
    /// `width * height * 3` bytes, row by row from the top.
    pub data: Vec<u8>,
}

/// Why a PNG could not be read into an [`RgbImage`].
#[derive(Debug, thiserror::Error)]
pub enum PngError {
    #[error("PNG decoding failed: {0}")]
    Decode(#[from] png::DecodingError),
    #[error("unsupported PNG pixel format {0:?}/{1:?} (expected 8-bit RGB, RGBA or grayscale)")]
    Unsupported(png::ColorType, png::BitDepth),
}

pub type Rgb = [u8; 3];
pub const WHITE: Rgb = [255, 255, 255];
pub const BLACK: Rgb = [0, 0, 0];

impl RgbImage {
    /// An image filled with one colour.
    pub fn new(width: u32, height: u32, fill: Rgb) -> Self {
        let n = width as usize * height as usize;
        let mut data = Vec::with_capacity(n * 3);
        for _ in 0..n {
            data.extend_from_slice(&fill);
        }
        Self { width, height, data }
    }

    fn index(&self, x: i64, y: i64) -> Option<usize> {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return None;
        }
        let i = (y as usize * self.width as usize + x as usize) * 3;
        // The fields are public, so a hand-built image may be short; never index past it.
        (i + 3 <= self.data.len()).then_some(i)
    }

    /// The pixel at `(x, y)`, or `None` outside the image.
    pub fn get(&self, x: i64, y: i64) -> Option<Rgb> {
        self.index(x, y).map(|i| [self.data[i], self.data[i + 1], self.data[i + 2]])
    }

    /// Sets one pixel; coordinates outside the image are ignored (pygame clips the same way).
    pub fn set(&mut self, x: i64, y: i64, color: Rgb) {
        if let Some(i) = self.index(x, y) {
            self.data[i..i + 3].copy_from_slice(&color);
        }
    }

    /// Blends `color` over the pixel with opacity `alpha` in [0, 1].
    pub fn blend(&mut self, x: i64, y: i64, color: Rgb, alpha: f64) {
        if let Some(i) = self.index(x, y) {
            let a = alpha.clamp(0.0, 1.0);
            for (c, &target) in self.data[i..i + 3].iter_mut().zip(&color) {
                let v = *c as f64 + (target as f64 - *c as f64) * a;
                *c = v.round().clamp(0.0, 255.0) as u8;
            }
        }
    }

    /// Paints a coverage mask in one colour (each pixel blended with its covered fraction).
    pub fn paint(&mut self, mask: &Coverage, color: Rgb) {
        let Some((x0, y0, x1, y1)) = mask.bbox else {
            return;
        };
        for y in y0..=y1 {
            for x in x0..=x1 {
                let c = mask.coverage(x, y);
                if c > 0.0 {
                    self.blend(x as i64, y as i64, color, c);
                }
            }
        }
    }

    /// A frame observation (H × W × C values 0–255, row-major) as an image: grayscale
    /// channels replicated, a fourth (alpha) channel dropped.
    pub fn from_frame(height: usize, width: usize, channels: usize, obs: &[f32]) -> Self {
        let px = |v: f32| v.round().clamp(0.0, 255.0) as u8;
        let data = obs
            .chunks_exact(channels.max(1))
            .flat_map(|p| if p.len() >= 3 { [px(p[0]), px(p[1]), px(p[2])] } else { [px(p[0]); 3] })
            .collect();
        Self { width: width as u32, height: height as u32, data }
    }

    /// Mirrors the image top to bottom (Gymnasium flips its y-up drawing before returning it).
    pub fn flip_vertical(&mut self) {
        let row = self.width as usize * 3;
        let h = self.height as usize;
        if row == 0 || self.data.len() < row * h {
            return;
        }
        for y in 0..h / 2 {
            let (top, bottom) = self.data.split_at_mut((h - 1 - y) * row);
            top[y * row..(y + 1) * row].swap_with_slice(&mut bottom[..row]);
        }
    }

    /// Encodes as an RGB8 PNG. Returns an empty vector for an image the PNG format cannot
    /// hold (zero width or height, or `data` of the wrong length); see [`RgbImage::try_to_png`].
    pub fn to_png(&self) -> Vec<u8> {
        self.try_to_png().unwrap_or_default()
    }

    /// Encodes as an RGB8 PNG, reporting malformed images as errors.
    pub fn try_to_png(&self) -> Result<Vec<u8>, png::EncodingError> {
        let mut out = Vec::new();
        {
            let mut encoder = png::Encoder::new(&mut out, self.width, self.height);
            encoder.set_color(png::ColorType::Rgb);
            encoder.set_depth(png::BitDepth::Eight);
            encoder.set_compression(png::Compression::Best);
            let mut writer = encoder.write_header()?;
            writer.write_image_data(&self.data)?;
            writer.finish()?;
        }
        Ok(out)
    }

    /// Decodes an 8-bit RGB, RGBA (alpha dropped) or grayscale PNG.
    pub fn from_png(bytes: &[u8]) -> Result<Self, PngError> {
        let decoder = png::Decoder::new(Cursor::new(bytes));
        let mut reader = decoder.read_info()?;
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf)?;
        let channels = match (info.color_type, info.bit_depth) {
            (png::ColorType::Rgb, png::BitDepth::Eight) => 3,
            (png::ColorType::Rgba, png::BitDepth::Eight) => 4,
            (png::ColorType::Grayscale, png::BitDepth::Eight) => 1,
            (c, d) => return Err(PngError::Unsupported(c, d)),
        };
        let (width, height) = (info.width, info.height);
        let mut data = Vec::with_capacity(width as usize * height as usize * 3);
        for y in 0..height as usize {
            let line = &buf[y * info.line_size..][..width as usize * channels];
            for px in line.chunks_exact(channels) {
                match channels {
                    1 => data.extend_from_slice(&[px[0]; 3]),
                    _ => data.extend_from_slice(&px[..3]),
                }
            }
        }
        Ok(Self { width, height, data })
    }

    /// Mean absolute difference per channel (R, G, B) against an image of the same size,
    /// `None` when the sizes differ.
    pub fn mean_abs_diff(&self, other: &RgbImage) -> Option<[f64; 3]> {
        if self.width != other.width
            || self.height != other.height
            || self.data.len() != other.data.len()
            || self.data.is_empty()
        {
            return None;
        }
        let mut sum = [0u64; 3];
        for (i, (&a, &b)) in self.data.iter().zip(&other.data).enumerate() {
            sum[i % 3] += a.abs_diff(b) as u64;
        }
        let n = (self.data.len() / 3) as f64;
        Some(sum.map(|s| s as f64 / n))
    }
}

/// Samples per pixel side; `N * N` must fit the `u64` mask.
const N: usize = 8;

/// Offset of sample `i` of the supersampling grid from the pixel centre.
fn sub(i: usize) -> f64 {
    (i as f64 + 0.5) / N as f64 - 0.5
}

/// Sub-pixel coverage of a shape (or a union of shapes): a bit mask of the 8×8 samples per
/// pixel, so overlapping parts of one union are not blended twice.
pub struct Coverage {
    width: u32,
    height: u32,
    bits: Vec<u64>,
    /// Inclusive pixel bounds of everything set so far.
    bbox: Option<(u32, u32, u32, u32)>,
}

impl Coverage {
    pub fn new(width: u32, height: u32) -> Self {
        Self { width, height, bits: vec![0; width as usize * height as usize], bbox: None }
    }

    /// Covered fraction of pixel `(x, y)`, 0 outside the mask.
    pub fn coverage(&self, x: u32, y: u32) -> f64 {
        if x >= self.width || y >= self.height {
            return 0.0;
        }
        self.bits[y as usize * self.width as usize + x as usize].count_ones() as f64 / (N * N) as f64
    }

    /// Adds every sample inside `inside` within the bounds `(xmin, ymin, xmax, ymax)`.
    /// Non-finite bounds (a shape thrown to infinity by extreme states) add nothing.
    pub fn add_where(&mut self, bounds: (f64, f64, f64, f64), inside: impl Fn(f64, f64) -> bool) {
        let (xmin, ymin, xmax, ymax) = bounds;
        if ![xmin, ymin, xmax, ymax].iter().all(|v| v.is_finite()) || self.bits.is_empty() {
            return;
        }
        let clamp_x = |v: f64| v.clamp(0.0, (self.width - 1) as f64) as u32;
        let clamp_y = |v: f64| v.clamp(0.0, (self.height - 1) as f64) as u32;
        if xmax < -1.0 || ymax < -1.0 || xmin > self.width as f64 || ymin > self.height as f64 {
            return;
        }
        let (x0, x1) = (clamp_x((xmin - 0.5).floor()), clamp_x((xmax + 0.5).ceil()));
        let (y0, y1) = (clamp_y((ymin - 0.5).floor()), clamp_y((ymax + 0.5).ceil()));
        for py in y0..=y1 {
            for px in x0..=x1 {
                let mut m = 0u64;
                for j in 0..N {
                    for i in 0..N {
                        if inside(px as f64 + sub(i), py as f64 + sub(j)) {
                            m |= 1 << (j * N + i);
                        }
                    }
                }
                if m != 0 {
                    self.bits[py as usize * self.width as usize + px as usize] |= m;
                    self.bbox = Some(match self.bbox {
                        None => (px, py, px, py),
                        Some((a, b, c, d)) => (a.min(px), b.min(py), c.max(px), d.max(py)),
                    });
                }
            }
        }
    }

    /// A convex polygon grown by `grow` pixels (a rounded dilation: the points within `grow`
    /// of the outline count too). Degenerate polygons become their outline of width 2·`grow`.
    pub fn add_convex_polygon(&mut self, pts: &[(f64, f64)], grow: f64) {
        if pts.is_empty() {
            return;
        }
        let area2: f64 = edges(pts).map(|(a, b)| a.0 * b.1 - b.0 * a.1).sum();
        let bounds = bounds_of(pts, grow);
        self.add_where(bounds, |x, y| {
            // Strictly inside: on the interior side of every edge (sign follows orientation).
            let interior = area2 != 0.0
                && edges(pts).all(|(a, b)| {
                    let cross = (b.0 - a.0) * (y - a.1) - (b.1 - a.1) * (x - a.0);
                    cross * area2.signum() >= 0.0
                });
            interior || edges(pts).any(|(a, b)| segment_distance((x, y), a, b) <= grow)
        });
    }

    /// A disk of radius `r` around `(cx, cy)`.
    pub fn add_disk(&mut self, cx: f64, cy: f64, r: f64) {
        let r2 = r * r;
        self.add_where((cx - r, cy - r, cx + r, cy + r), |x, y| (x - cx).powi(2) + (y - cy).powi(2) <= r2);
    }
}

/// The closed polygon's edges as (start, end) pairs.
fn edges(pts: &[(f64, f64)]) -> impl Iterator<Item = ((f64, f64), (f64, f64))> + '_ {
    pts.iter().copied().zip(pts.iter().copied().cycle().skip(1))
}

fn bounds_of(pts: &[(f64, f64)], grow: f64) -> (f64, f64, f64, f64) {
    pts.iter().fold(
        (f64::INFINITY, f64::INFINITY, f64::NEG_INFINITY, f64::NEG_INFINITY),
        |(a, b, c, d), &(x, y)| (a.min(x - grow), b.min(y - grow), c.max(x + grow), d.max(y + grow)),
    )
}

fn segment_distance(p: (f64, f64), a: (f64, f64), b: (f64, f64)) -> f64 {
    let (dx, dy) = (b.0 - a.0, b.1 - a.1);
    let len2 = dx * dx + dy * dy;
    let t = if len2 > 0.0 { (((p.0 - a.0) * dx + (p.1 - a.1) * dy) / len2).clamp(0.0, 1.0) } else { 0.0 };
    ((p.0 - a.0 - t * dx).powi(2) + (p.1 - a.1 - t * dy).powi(2)).sqrt()
}

/// pygame's drawing calls as Gymnasium's classic-control renderers use them.
pub mod gfx {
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

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn axis_aligned_square_has_exact_coverage() {
        let mut mask = Coverage::new(10, 10);
        // Pixel centres 2..=5 inside, edges on pixel boundaries.
        mask.add_convex_polygon(&[(1.5, 1.5), (5.5, 1.5), (5.5, 5.5), (1.5, 5.5)], 0.0);
        assert_eq!(mask.coverage(1, 3), 0.0);
        assert_eq!(mask.coverage(2, 3), 1.0);
        assert_eq!(mask.coverage(5, 5), 1.0);
        assert_eq!(mask.coverage(6, 5), 0.0);
        // Half a pixel of growth moves the edge to the next boundary.
        let mut grown = Coverage::new(10, 10);
        grown.add_convex_polygon(&[(2.0, 2.0), (5.0, 2.0), (5.0, 5.0), (2.0, 5.0)], 0.5);
        assert_eq!(grown.coverage(3, 2), 1.0);
        assert_eq!(grown.coverage(5, 4), 1.0);
        assert_eq!(grown.coverage(6, 4), 0.0);
    }

    #[test]
    fn disk_area_is_close_to_pi_r_squared() {
        let mut mask = Coverage::new(40, 40);
        mask.add_disk(20.0, 20.0, 8.0);
        let area: f64 =
            (0..40).flat_map(|y| (0..40).map(move |x| (x, y))).map(|(x, y)| mask.coverage(x, y)).sum();
        assert!((area - std::f64::consts::PI * 64.0).abs() < 2.0, "area {area}");
    }

    #[test]
    fn aaline_puts_one_pixel_of_ink_per_column() {
        let mut img = RgbImage::new(20, 20, WHITE);
        gfx::aaline(&mut img, (2.0, 5.0), (12.0, 10.3), BLACK);
        for x in 3..12 {
            let ink: f64 = (0..20).map(|y| 1.0 - img.get(x, y).unwrap()[0] as f64 / 255.0).sum();
            assert!((ink - 1.0).abs() < 0.02, "column {x}: {ink}");
        }
        // Steep lines put it per row instead.
        let mut img = RgbImage::new(20, 20, WHITE);
        gfx::aaline(&mut img, (5.0, 2.0), (9.7, 15.0), BLACK);
        for y in 3..15 {
            let ink: f64 = (0..20).map(|x| 1.0 - img.get(x, y).unwrap()[0] as f64 / 255.0).sum();
            assert!((ink - 1.0).abs() < 0.02, "row {y}: {ink}");
        }
    }

    #[test]
    fn png_round_trip_and_flip() {
        let mut img = RgbImage::new(3, 2, WHITE);
        img.set(0, 0, [1, 2, 3]);
        img.set(2, 1, [200, 100, 50]);
        let back = RgbImage::from_png(&img.to_png()).unwrap();
        assert_eq!(back, img);
        img.flip_vertical();
        assert_eq!(img.get(0, 1), Some([1, 2, 3]));
        assert_eq!(img.get(2, 0), Some([200, 100, 50]));
        assert_eq!(img.get(3, 0), None);
    }

    #[test]
    fn malformed_images_do_not_panic() {
        let bad = RgbImage { width: 4, height: 4, data: vec![0; 5] };
        assert!(bad.to_png().is_empty());
        assert_eq!(bad.get(3, 3), None);
        let mut bad = bad;
        bad.set(3, 3, BLACK);
        bad.flip_vertical();
        assert!(RgbImage::from_png(b"not a png").is_err());
        let mut img = RgbImage::new(4, 4, WHITE);
        gfx::aa_filled_polygon(&mut img, &[(f64::NAN, 0.0), (1e300, 2.0), (3.0, -1e300)], BLACK);
        gfx::aa_filled_circle(&mut img, i64::MAX, i64::MIN, 3, BLACK);
        gfx::vline(&mut img, 1, i64::MIN, i64::MAX, BLACK);
        assert_eq!(img.get(1, 0), Some(BLACK));
        let mut empty = RgbImage::new(0, 5, WHITE);
        gfx::aa_filled_circle(&mut empty, 0, 0, 3, BLACK);
        gfx::aalines(&mut empty, &[(0.0, 0.0), (3.0, 4.0)], BLACK);
        assert!(empty.to_png().is_empty());
    }

    #[test]
    fn rotate_rad_matches_pygame_special_cases() {
        assert_eq!(rotate_rad((1.5, 2.5), std::f64::consts::FRAC_PI_2), (-2.5, 1.5));
        let (x, y) = rotate_rad((1.0, 0.0), 0.3);
        assert!((x - 0.3f64.cos()).abs() < 1e-15 && (y - 0.3f64.sin()).abs() < 1e-15);
    }
}

//! A small software rasterizer that reproduces the pygame drawing calls Gymnasium's
//! classic-control `render()` methods make, so native envs can produce `rgb_array` frames
//! without Python: shapes anti-aliased by coverage on an 8×8 grid per pixel ([`Coverage`]), the
//! pygame calls mapped onto it in [`gfx`]. Details (pygame's conventions, which call becomes
//! what): docs/envs.md, "Rendering".

mod coverage;
pub mod gfx;

pub use coverage::Coverage;
pub(crate) use gfx::rotate_rad;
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
        let Some((x0, y0, x1, y1)) = mask.bounds() else {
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

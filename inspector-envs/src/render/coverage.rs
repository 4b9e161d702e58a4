//! Sub-pixel coverage: shapes (convex polygons, disks, unions of them) rasterised on an 8×8
//! grid of samples per pixel, which is how the renderers anti-alias like pygame.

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
    /// Inclusive pixel bounds `(x0, y0, x1, y1)` of everything set so far.
    pub fn bounds(&self) -> Option<(u32, u32, u32, u32)> {
        self.bbox
    }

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

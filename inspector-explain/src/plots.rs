//! SVG plots of a model's prototypes and metrics: each prototype's action distribution (the
//! paper's Figures 3, 4 and 8), the τ distribution, the pruning curve (Figure 5) and the
//! deletion/insertion curves. Plain SVG with text in the viewer's sans-serif font, so the server
//! and the self-contained reports embed the same files and nothing needs a font at build time.

use crate::fidelity::FidelityReport;
use crate::model::{Head, ProtoNet};
use crate::pruning::PruningSweep;
use inspector_envs::BoxSpace;
use std::fmt::Write;

const W: f64 = 480.0;
const H: f64 = 300.0;
const LEFT: f64 = 58.0;
const RIGHT: f64 = 16.0;
const TOP: f64 = 30.0;
const BOTTOM: f64 = 44.0;
const PALETTE: [&str; 6] = ["#1f77b4", "#d62728", "#2ca02c", "#ff7f0e", "#9467bd", "#8c564b"];

/// One line (with an optional ± band) of a chart.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Half-widths of a shaded band around the line.
    pub band: Option<Vec<f64>>,
    pub dashed: bool,
}

/// A line chart over data ranges, drawn with axes, ticks, labels and a legend.
pub struct LineChart {
    pub title: String,
    pub x_label: String,
    pub y_label: String,
    pub series: Vec<Series>,
    /// Vertical markers (x, label).
    pub markers: Vec<(f64, String)>,
}

/// Escapes text for HTML and SVG content and attribute values.
pub fn esc(s: &str) -> String {
    s.replace('&', "&amp;").replace('<', "&lt;").replace('>', "&gt;").replace('"', "&quot;")
}

/// "Nice" tick positions covering [lo, hi].
fn ticks(lo: f64, hi: f64, target: usize) -> Vec<f64> {
    let span = (hi - lo).abs().max(1e-12);
    let raw = span / target as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| span / s <= target as f64)
        .unwrap_or(10.0 * mag);
    let mut t = (lo / step).ceil() * step;
    let mut out = Vec::new();
    while t <= hi + step * 1e-9 {
        out.push(if t.abs() < step * 1e-9 { 0.0 } else { t });
        t += step;
    }
    out
}

fn fmt_tick(v: f64) -> String {
    if v.abs() >= 1000.0 || (v.fract() == 0.0 && v.abs() < 1e6) {
        format!("{v:.0}")
    } else if v.abs() >= 1.0 {
        format!("{v:.1}")
    } else {
        let s = format!("{v:.3}");
        s.trim_end_matches('0').trim_end_matches('.').to_string()
    }
}

/// The opening of every plot: the canvas, a white background and the title.
fn open_svg(title: &str) -> String {
    format!(
        r#"<svg xmlns="http://www.w3.org/2000/svg" width="{W}" height="{H}" viewBox="0 0 {W} {H}" font-family="DejaVu Sans, Arial, sans-serif" font-size="11"><rect width="100%" height="100%" fill="white"/><text x="{}" y="18" text-anchor="middle" font-size="13" font-weight="bold">{}</text>"#,
        W / 2.0,
        esc(title)
    )
}

/// Horizontal grid lines with their labels at the y `ticks`, placed by `py`.
fn y_grid(s: &mut String, ticks: Vec<f64>, py: impl Fn(f64) -> f64) {
    for t in ticks {
        let y = py(t);
        let _ = write!(
            s,
            r##"<line x1="{LEFT}" x2="{}" y1="{y:.1}" y2="{y:.1}" stroke="#e5e5e5"/><text x="{}" y="{:.1}" text-anchor="end">{}</text>"##,
            W - RIGHT,
            LEFT - 4.0,
            y + 4.0,
            fmt_tick(t)
        );
    }
}

impl LineChart {
    pub fn to_svg(&self) -> String {
        let all = self.series.iter().flat_map(|s| {
            s.points.iter().enumerate().flat_map(move |(i, &(x, y))| {
                let b = s.band.as_ref().map(|b| b[i]).unwrap_or(0.0);
                [(x, y - b), (x, y + b)]
            })
        });
        let (mut x0, mut x1, mut y0, mut y1) =
            (f64::INFINITY, f64::NEG_INFINITY, f64::INFINITY, f64::NEG_INFINITY);
        for (x, y) in all.filter(|(x, y)| x.is_finite() && y.is_finite()) {
            x0 = x0.min(x);
            x1 = x1.max(x);
            y0 = y0.min(y);
            y1 = y1.max(y);
        }
        if !x0.is_finite() {
            (x0, x1, y0, y1) = (0.0, 1.0, 0.0, 1.0);
        }
        if x1 - x0 < 1e-12 {
            x1 = x0 + 1.0;
        }
        if y1 - y0 < 1e-12 {
            y0 -= 0.5;
            y1 += 0.5;
        }
        let pad = 0.05 * (y1 - y0);
        let (y0, y1) = (y0 - pad, y1 + pad);
        let px = |x: f64| LEFT + (x - x0) / (x1 - x0) * (W - LEFT - RIGHT);
        let py = |y: f64| TOP + (1.0 - (y - y0) / (y1 - y0)) * (H - TOP - BOTTOM);
        let mut s = open_svg(&self.title);
        y_grid(&mut s, ticks(y0, y1, 5), py);
        for t in ticks(x0, x1, 6) {
            let x = px(t);
            let _ = write!(
                s,
                r##"<line x1="{x:.1}" x2="{x:.1}" y1="{}" y2="{}" stroke="#999"/><text x="{x:.1}" y="{}" text-anchor="middle">{}</text>"##,
                H - BOTTOM,
                H - BOTTOM + 4.0,
                H - BOTTOM + 16.0,
                fmt_tick(t)
            );
        }
        let _ = write!(
            s,
            r##"<rect x="{LEFT}" y="{TOP}" width="{}" height="{}" fill="none" stroke="#333"/><text x="{}" y="{}" text-anchor="middle">{}</text><text transform="translate(14 {}) rotate(-90)" text-anchor="middle">{}</text>"##,
            W - LEFT - RIGHT,
            H - TOP - BOTTOM,
            (LEFT + W - RIGHT) / 2.0,
            H - 8.0,
            esc(&self.x_label),
            (TOP + H - BOTTOM) / 2.0,
            esc(&self.y_label)
        );
        for (x, label) in &self.markers {
            let xx = px(*x);
            // Labels near the right edge run leftwards so they stay inside the plot.
            let (lx, anchor) = if xx > W - RIGHT - 90.0 { (xx - 3.0, "end") } else { (xx + 3.0, "start") };
            let _ = write!(
                s,
                r##"<line x1="{xx:.1}" x2="{xx:.1}" y1="{TOP}" y2="{}" stroke="#555" stroke-dasharray="2 3"/><text x="{lx:.1}" y="{}" font-size="10" text-anchor="{anchor}">{}</text>"##,
                H - BOTTOM,
                TOP + 12.0,
                esc(label)
            );
        }
        for (k, series) in self.series.iter().enumerate() {
            let color = PALETTE[k % PALETTE.len()];
            if let Some(band) = &series.band {
                let upper = series
                    .points
                    .iter()
                    .zip(band)
                    .map(|(&(x, y), b)| format!("{:.1},{:.1}", px(x), py(y + b)));
                let lower = series
                    .points
                    .iter()
                    .zip(band)
                    .rev()
                    .map(|(&(x, y), b)| format!("{:.1},{:.1}", px(x), py(y - b)));
                let pts: Vec<String> = upper.chain(lower).collect();
                let _ = write!(
                    s,
                    r#"<polygon points="{}" fill="{color}" fill-opacity="0.15" stroke="none"/>"#,
                    pts.join(" ")
                );
            }
            let pts: Vec<String> = series
                .points
                .iter()
                .filter(|(x, y)| x.is_finite() && y.is_finite())
                .map(|&(x, y)| format!("{:.1},{:.1}", px(x), py(y)))
                .collect();
            let dash = if series.dashed { r#" stroke-dasharray="5 4""# } else { "" };
            let _ = write!(
                s,
                r#"<polyline points="{}" fill="none" stroke="{color}" stroke-width="2"{dash}/>"#,
                pts.join(" ")
            );
            let ly = TOP + 14.0 + 14.0 * k as f64;
            let lx = W - RIGHT - 150.0;
            let _ = write!(
                s,
                r#"<line x1="{lx}" x2="{}" y1="{}" y2="{}" stroke="{color}" stroke-width="2"{dash}/><text x="{}" y="{ly}">{}</text>"#,
                lx + 18.0,
                ly - 4.0,
                ly - 4.0,
                lx + 22.0,
                esc(&series.label)
            );
        }
        s.push_str("</svg>");
        s
    }
}

/// Prototype `i`'s action Gaussians N(μ_i, σ_i), one per action dimension, before tanh (as the
/// paper's Figures 3, 4 and 8 draw them): the policy's action is tanh(u) rescaled to the bounds,
/// so |u| ≳ 3 is a saturated action. Drawn before the squashing because after it a saturated
/// prototype (|μ| ≫ 1, most of the high-τ ones) is a spike at the bound that shows nothing.
/// `None` where the model has no per-prototype Gaussian the agent samples from: a linear
/// prediction layer (Shared-PW-Net), or gSDE, whose noise comes from the latent.
pub fn gaussian_svg(net: &ProtoNet, i: usize, space: &BoxSpace) -> Option<String> {
    let (Head::Mixture { tau, mu, sigma }, true) = (&net.head, net.sigma_is_sampled()) else {
        return None;
    };
    let a = net.act_dim;
    let (mu, sigma) = (&mu[i * a..(i + 1) * a], &sigma[i * a..(i + 1) * a]);
    let mut series = Vec::new();
    let mut markers = Vec::new();
    let (mut lo_u, mut hi_u) = (-3.0f64, 3.0f64);
    for j in 0..net.act_dim {
        let (mu, sigma) = (mu[j] as f64, sigma[j] as f64);
        lo_u = lo_u.min(mu - 4.0 * sigma);
        hi_u = hi_u.max(mu + 4.0 * sigma);
    }
    for j in 0..net.act_dim {
        let (mu, sigma) = (mu[j] as f64, sigma[j] as f64);
        let points = (0..=400)
            .map(|k| {
                let u = lo_u + (hi_u - lo_u) * k as f64 / 400.0;
                let z = (u - mu) / sigma;
                (u, (-0.5 * z * z).exp() / (sigma * (2.0 * std::f64::consts::PI).sqrt()))
            })
            .collect();
        let (lo, hi) = (space.low[j] as f64, space.high[j] as f64);
        let mode = lo + 0.5 * (mu.tanh() + 1.0) * (hi - lo);
        series.push(Series {
            label: format!("a[{j}]: μ={mu:.2}, σ={sigma:.2}"),
            points,
            band: None,
            dashed: false,
        });
        markers.push((mu, format!("a[{j}] = {mode:.2}")));
    }
    let chart = LineChart {
        title: format!("Prototype {i}: action Gaussian (τ = {:.2})", tau[i]),
        x_label: "u before tanh (action = tanh(u), rescaled to the bounds)".into(),
        y_label: "density".into(),
        series,
        markers,
    };
    Some(chart.to_svg())
}

/// Every prototype's importance as bars, sorted descending, labelled with the prototype
/// index: τ (eq. 10) for ProtoSAC, ‖W_{·i}‖₂ (eq. 9's column) for Shared-PW-Net.
pub fn importance_svg(net: &ProtoNet) -> String {
    let (name, title) = match net.head {
        Head::Mixture { .. } => ("τ", "Prototype importance τ (eq. 10)"),
        Head::Linear { .. } => ("‖W·i‖", "Prototype importance ‖W·i‖₂ (eq. 9's prediction layer)"),
    };
    let tau = &net.importance();
    let mut order: Vec<usize> = (0..tau.len()).collect();
    order.sort_by(|&i, &j| tau[j].total_cmp(&tau[i]).then(i.cmp(&j)));
    let max = tau.iter().cloned().fold(0f32, f32::max).max(1e-6) as f64;
    let n = tau.len().max(1) as f64;
    let bw = (W - LEFT - RIGHT) / n;
    let py = |v: f64| TOP + (1.0 - v / max) * (H - TOP - BOTTOM);
    let mut s = open_svg(title);
    y_grid(&mut s, ticks(0.0, max, 5), py);
    for (rank, &i) in order.iter().enumerate() {
        let x = LEFT + rank as f64 * bw;
        let y = py(tau[i] as f64);
        let _ = write!(
            s,
            r##"<rect x="{:.1}" y="{y:.1}" width="{:.1}" height="{:.1}" fill="#1f77b4"><title>prototype {i}: {name} = {:.4}</title></rect>"##,
            x + 0.1 * bw,
            0.8 * bw,
            (H - BOTTOM - y).max(0.0),
            tau[i]
        );
        if bw >= 12.0 || rank % ((12.0 / bw).ceil() as usize).max(1) == 0 {
            let _ = write!(
                s,
                r#"<text x="{:.1}" y="{}" text-anchor="middle" font-size="9">{i}</text>"#,
                x + 0.5 * bw,
                H - BOTTOM + 12.0
            );
        }
    }
    let _ = write!(
        s,
        r##"<line x1="{LEFT}" x2="{}" y1="{}" y2="{}" stroke="#333"/><text x="{}" y="{}" text-anchor="middle">prototype (sorted by {name})</text><text transform="translate(14 {}) rotate(-90)" text-anchor="middle">{name}</text></svg>"##,
        W - RIGHT,
        H - BOTTOM,
        H - BOTTOM,
        (LEFT + W - RIGHT) / 2.0,
        H - 8.0,
        (TOP + H - BOTTOM) / 2.0
    );
    s
}

/// Return ± std against the number of prototypes kept (paper Figure 5).
pub fn pruning_svg(sweep: &PruningSweep) -> String {
    let points: Vec<(f64, f64)> = sweep.points.iter().map(|p| (p.kept as f64, p.mean)).collect();
    let band = sweep.points.iter().map(|p| p.std).collect();
    let markers =
        sweep.smallest_kept_95.map(|k| vec![(k as f64, format!("95%: {k} kept"))]).unwrap_or_default();
    LineChart {
        title: format!("Pruning the least important prototypes ({} episodes each)", sweep.episodes),
        x_label: "prototypes kept".into(),
        y_label: "return".into(),
        series: vec![Series { label: "mean ± std".into(), points, band: Some(band), dashed: false }],
        markers,
    }
    .to_svg()
}

/// Deletion and insertion curves with their random-order baselines.
pub fn curves_svg(report: &FidelityReport) -> String {
    let n = report.n_prototypes.max(1) as f64;
    let line = |label: String, c: &crate::fidelity::Curve, dashed: bool| Series {
        label,
        points: c.k.iter().zip(&c.deviation).map(|(&k, &d)| (k as f64 / n, d)).collect(),
        band: None,
        dashed,
    };
    LineChart {
        title: "Deletion / insertion by prototype weight".into(),
        x_label: "fraction of prototypes removed (deletion) / kept (insertion)".into(),
        y_label: "squared action deviation".into(),
        series: vec![
            line(format!("deletion, AUC {:.3}", report.deletion.auc), &report.deletion, false),
            line(
                format!("random del., AUC {:.3}", report.deletion_random.auc),
                &report.deletion_random,
                true,
            ),
            line(format!("insertion, AUC {:.3}", report.insertion.auc), &report.insertion, false),
            line(
                format!("random ins., AUC {:.3}", report.insertion_random.auc),
                &report.insertion_random,
                true,
            ),
        ],
        markers: Vec::new(),
    }
    .to_svg()
}

//! Log–log scatter plots as PNG (run time against error): decade grid lines with labels, one
//! colour per series, Pareto-front points ringed.

use super::canvas::Canvas;
use super::write_atomic;
use std::path::Path;

pub struct PlotPoint {
    pub x: f64,
    pub y: f64,
    pub series: usize,
    pub highlighted: bool,
}

const COLOURS: [[u8; 3]; 4] = [[31, 119, 180], [214, 39, 40], [44, 160, 44], [148, 103, 189]];

/// Writes the plot of `points` (positive x and y) with axis titles and a legend of `series`.
pub fn write_loglog_plot(path: &Path, points: &[PlotPoint], x_title: &str, y_title: &str, series: &[&str]) -> std::io::Result<()> {
    let (w, h, left, right, top, bottom) = (900usize, 640usize, 90usize, 30usize, 80usize, 70usize);
    let mut cv = Canvas::new(w, h);
    let good: Vec<&PlotPoint> = points.iter().filter(|p| p.x > 0.0 && p.y > 0.0 && p.x.is_finite() && p.y.is_finite()).collect();
    let range = |f: &dyn Fn(&PlotPoint) -> f64| {
        let lo = good.iter().map(|p| f(p).log10()).fold(f64::INFINITY, f64::min).floor();
        let hi = good.iter().map(|p| f(p).log10()).fold(f64::NEG_INFINITY, f64::max).ceil();
        if lo.is_finite() && hi > lo {
            (lo, hi)
        } else {
            (-1.0, 1.0)
        }
    };
    let ((x0, x1), (y0, y1)) = (range(&|p| p.x), range(&|p| p.y));
    let (pw, ph) = (w - left - right, h - top - bottom);
    let px = |x: f64| left as f64 + (x.log10() - x0) / (x1 - x0) * pw as f64;
    let py = |y: f64| top as f64 + (y1 - y.log10()) / (y1 - y0) * ph as f64;
    let (grey, black) = ([220, 220, 220], [0, 0, 0]);
    for d in x0 as i32..=x1 as i32 {
        let x = px(10f64.powi(d)) as usize;
        cv.rect(x, top, 1, ph, grey);
        cv.text(x.saturating_sub(12), top + ph + 8, &format!("1e{d}"), 2, black);
    }
    for d in y0 as i32..=y1 as i32 {
        let y = py(10f64.powi(d)) as usize;
        cv.rect(left, y, pw, 1, grey);
        cv.text(left.saturating_sub(48), y.saturating_sub(5), &format!("1e{d}"), 2, black);
    }
    cv.rect(left, top, pw, 1, black);
    cv.rect(left, top + ph, pw, 1, black);
    cv.rect(left, top, 1, ph, black);
    cv.rect(left + pw, top, 1, ph, black);
    cv.text(left + pw / 2 - 4 * 2 * x_title.len() / 2, h - 28, x_title, 2, black);
    cv.text(8, 12, y_title, 2, black);
    for p in &good {
        let (cx, cy) = (px(p.x), py(p.y));
        let c = COLOURS[p.series % COLOURS.len()];
        let r: f64 = if p.highlighted { 7.0 } else { 4.0 };
        for dy in -8i32..=8 {
            for dx in -8i32..=8 {
                let d = ((dx * dx + dy * dy) as f64).sqrt();
                let (x, y) = ((cx as i32 + dx) as usize, (cy as i32 + dy) as usize);
                if d <= 4.0 {
                    cv.set(x, y, c);
                } else if p.highlighted && d <= r && d > r - 1.5 {
                    cv.set(x, y, black);
                }
            }
        }
    }
    // The legend sits above the plot area, clear of the data.
    for (k, name) in series.iter().enumerate() {
        let y = 8 + 18 * k;
        cv.rect(left + pw - 300, y, 10, 10, COLOURS[k % COLOURS.len()]);
        cv.text(left + pw - 284, y, name, 2, black);
    }
    cv.text(left + pw - 300, 8 + 18 * series.len(), "ringed: pareto front", 2, black);
    write_atomic(path, &cv.png()?)
}

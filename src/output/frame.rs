//! PNG frames in the manner of the source paper's Figure 1: the channel outline, the background
//! shaded by |u|, particles as filled disks with an orientation mark, a colour bar, and the time.
//! Text uses a built-in 3×5 pixel font: no system font and no display are needed.

use super::canvas::Canvas;
use super::write_atomic;
use crate::fem::Disk;
use crate::particles::Particle;
use std::path::Path;

pub struct FrameScene<'a> {
    pub lo: [f64; 2],
    pub hi: [f64; 2],
    /// |u| at a point of the domain.
    pub speed: &'a dyn Fn([f64; 2]) -> f64,
    pub particles: &'a [Particle],
    pub obstacles: &'a [Disk],
    pub time: f64,
}

/// A perceptually ordered map (viridis control points), t ∈ [0, 1].
fn colormap(t: f64) -> [u8; 3] {
    const STOPS: [[f64; 3]; 5] = [[68.0, 1.0, 84.0], [59.0, 82.0, 139.0], [33.0, 145.0, 140.0], [94.0, 201.0, 98.0], [253.0, 231.0, 37.0]];
    let t = t.clamp(0.0, 1.0) * 4.0;
    let k = (t.floor() as usize).min(3);
    let f = t - k as f64;
    [0, 1, 2].map(|c| (STOPS[k][c] + f * (STOPS[k + 1][c] - STOPS[k][c])).round() as u8)
}

/// Renders the frame at `px_per_m` pixels per metre and writes it as PNG (atomically).
pub fn write_frame(path: &Path, s: &FrameScene, px_per_m: f64) -> std::io::Result<()> {
    let (lx, ly) = (s.hi[0] - s.lo[0], s.hi[1] - s.lo[1]);
    let (cw, ch) = ((lx * px_per_m).round().max(1.0) as usize, (ly * px_per_m).round().max(1.0) as usize);
    let (margin, top, bar) = (12, 28, 16);
    let label_w = 4 * 2 * 7;
    let (w, h) = (margin + cw + margin + bar + 6 + label_w + margin, top + ch + margin);
    let mut cv = Canvas::new(w, h);
    // Background |u|, pixel centres; the range is this frame's maximum.
    let mut speeds = vec![0.0; cw * ch];
    for j in 0..ch {
        for i in 0..cw {
            let p = [s.lo[0] + (i as f64 + 0.5) / px_per_m, s.hi[1] - (j as f64 + 0.5) / px_per_m];
            speeds[j * cw + i] = (s.speed)(p);
        }
    }
    let u_max = speeds.iter().cloned().fold(0.0, f64::max).max(1e-300);
    for j in 0..ch {
        for i in 0..cw {
            cv.set(margin + i, top + j, colormap(speeds[j * cw + i] / u_max));
        }
    }
    let to_px = |p: [f64; 2]| ((p[0] - s.lo[0]) * px_per_m, (s.hi[1] - p[1]) * px_per_m);
    let mut disk = |c: [f64; 2], r: f64, fill: [u8; 3], mark: Option<f64>| {
        let (cx, cy) = to_px(c);
        let rp = r * px_per_m;
        let (x0, x1) = ((cx - rp).floor().max(0.0) as usize, ((cx + rp).ceil() as usize).min(cw));
        let (y0, y1) = ((cy - rp).floor().max(0.0) as usize, ((cy + rp).ceil() as usize).min(ch));
        for y in y0..y1 {
            for x in x0..x1 {
                let d = ((x as f64 + 0.5 - cx).powi(2) + (y as f64 + 0.5 - cy).powi(2)).sqrt();
                if d <= rp {
                    cv.set(margin + x, top + y, if d > rp - 1.2 { [20, 20, 20] } else { fill });
                }
            }
        }
        if let Some(theta) = mark {
            let steps = (rp.ceil() as usize).max(1);
            for k in 0..steps {
                let f = k as f64 / steps as f64 * rp;
                let (x, y) = (cx + f * theta.cos(), cy - f * theta.sin());
                if x >= 0.0 && y >= 0.0 {
                    cv.set(margin + x as usize, top + y as usize, [20, 20, 20]);
                }
            }
        }
    };
    for o in s.obstacles {
        disk(o.center, o.radius, [120, 120, 120], None);
    }
    for p in s.particles {
        disk(p.x, p.radius, [235, 235, 235], Some(p.theta));
    }
    // Channel outline.
    let black = [0, 0, 0];
    cv.rect(margin - 1, top - 1, cw + 2, 1, black);
    cv.rect(margin - 1, top + ch, cw + 2, 1, black);
    cv.rect(margin - 1, top - 1, 1, ch + 2, black);
    cv.rect(margin + cw, top - 1, 1, ch + 2, black);
    // Colour bar with its range.
    let bx = margin + cw + margin;
    for j in 0..ch {
        cv.rect(bx, top + j, bar, 1, colormap(1.0 - j as f64 / (ch.max(2) - 1) as f64));
    }
    cv.text(bx + bar + 6, top, &format!("{u_max:.3e}"), 2, black);
    cv.text(bx + bar + 6, top + ch - 10, "0", 2, black);
    cv.text(margin, 6, &format!("t = {:.3} s   |u| m/s", s.time), 3, black);
    write_atomic(path, &cv.png()?)
}

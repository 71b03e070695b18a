//! Pictures the program draws itself: field maps (damage, displacement, error) with a
//! colour bar, and line charts (load–displacement), written as PNG. Text is rendered
//! with the embedded DejaVu Sans (assets/, its licence beside it).

mod canvas;
pub mod png;

pub use canvas::{Canvas, Rgb};

/// Colour of `t` ∈ [0, 1] on the viridis map (11 control points, linear between).
pub fn viridis(t: f64) -> Rgb {
    const P: [[f64; 3]; 11] = [
        [68.0, 1.0, 84.0],
        [72.0, 35.0, 116.0],
        [64.0, 67.0, 135.0],
        [52.0, 94.0, 141.0],
        [41.0, 120.0, 142.0],
        [32.0, 144.0, 140.0],
        [34.0, 167.0, 132.0],
        [68.0, 190.0, 112.0],
        [121.0, 209.0, 81.0],
        [189.0, 222.0, 38.0],
        [253.0, 231.0, 37.0],
    ];
    let t = if t.is_finite() {
        t.clamp(0.0, 1.0)
    } else {
        0.0
    } * 10.0;
    let k = (t.floor() as usize).min(9);
    let f = t - k as f64;
    let c: [u8; 3] = std::array::from_fn(|i| (P[k][i] + f * (P[k + 1][i] - P[k][i])).round() as u8);
    Rgb(c[0], c[1], c[2])
}

/// "Nice" tick values covering `[lo, hi]`, about `n` of them.
pub fn ticks(lo: f64, hi: f64, n: usize) -> Vec<f64> {
    if !(hi > lo) || !lo.is_finite() || !hi.is_finite() {
        return vec![lo];
    }
    let raw = (hi - lo) / n.max(1) as f64;
    let mag = 10f64.powf(raw.log10().floor());
    let step = [1.0, 2.0, 2.5, 5.0, 10.0]
        .iter()
        .map(|m| m * mag)
        .find(|s| *s >= raw)
        .unwrap_or(10.0 * mag);
    let start = (lo / step).ceil() * step;
    let mut v = Vec::new();
    let mut x = start;
    while x <= hi + 1e-9 * step {
        v.push(if x.abs() < 1e-12 * step { 0.0 } else { x });
        x += step;
    }
    v
}

/// Short label for a tick value.
pub fn label(v: f64) -> String {
    let a = v.abs();
    if a == 0.0 {
        "0".into()
    } else if !(1e-3..1e4).contains(&a) {
        let s = format!("{v:.3e}");
        let (m, e) = s.split_once('e').unwrap_or((&s, "0"));
        let m = if m.contains('.') {
            m.trim_end_matches('0').trim_end_matches('.')
        } else {
            m
        };
        format!("{m}e{e}")
    } else {
        let s = format!("{v:.4}");
        let s = s.trim_end_matches('0').trim_end_matches('.').to_string();
        if s == "-0" {
            "0".into()
        } else {
            s
        }
    }
}

/// A field on points of a plane: each point a filled square of side `cell` (m).
pub struct FieldMap<'a> {
    /// Title above the map.
    pub title: &'a str,
    /// Label of the colour bar (with unit).
    pub bar_label: &'a str,
    /// Point positions (m), drawn positions (already deformed if wanted).
    pub points: &'a [[f64; 2]],
    /// Values.
    pub values: &'a [f64],
    /// Square side (m).
    pub cell: f64,
    /// Colour range; `None`: the values' min and max.
    pub range: Option<(f64, f64)>,
    /// Axis labels.
    pub axes: (&'a str, &'a str),
    /// Line segments drawn over the map (m): the PD/FEM interface.
    pub outline: &'a [([f64; 2], [f64; 2])],
    /// Triangles over `points` (indices): where given, the map is these triangles
    /// shaded between their corners' values (a mesh), not squares of side `cell`.
    pub triangles: &'a [[usize; 3]],
}

impl FieldMap<'_> {
    /// Draws the map into a new canvas.
    pub fn draw(&self) -> Canvas {
        let (w, h) = (980u32, 820u32);
        let mut c = Canvas::new(w, h);
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in self.points {
            x0 = x0.min(p[0] - 0.5 * self.cell);
            x1 = x1.max(p[0] + 0.5 * self.cell);
            y0 = y0.min(p[1] - 0.5 * self.cell);
            y1 = y1.max(p[1] + 0.5 * self.cell);
        }
        let (lo, hi) = self.range.unwrap_or_else(|| {
            let lo = self
                .values
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(f64::INFINITY, f64::min);
            let hi = self
                .values
                .iter()
                .copied()
                .filter(|v| v.is_finite())
                .fold(f64::NEG_INFINITY, f64::max);
            (lo, hi)
        });
        let (lo, hi) = if hi > lo {
            (lo, hi)
        } else {
            (lo - 0.5, lo + 0.5)
        };
        // Plot box keeps the aspect ratio.
        let (bx0, by0, bw, bh) = (110.0, 60.0, 680.0, 680.0);
        let sx = bw / (x1 - x0);
        let sy = bh / (y1 - y0);
        let s = sx.min(sy);
        let (ox, oy) = (
            bx0 + 0.5 * (bw - s * (x1 - x0)),
            by0 + 0.5 * (bh - s * (y1 - y0)),
        );
        let to_px = |x: f64, y: f64| (ox + s * (x - x0), oy + s * (y1 - y));
        // Half a pixel of overlap: on a deformed shape the squares must not round apart.
        let half = 0.5 * self.cell * s + 0.5;
        if self.triangles.is_empty() {
            for (p, v) in self.points.iter().zip(self.values) {
                let (px, py) = to_px(p[0], p[1]);
                let col = viridis((v - lo) / (hi - lo));
                c.fill_rect(px - half, py - half, px + half, py + half, col);
            }
        }
        for t in self.triangles {
            let corner = |k: usize| to_px(self.points[t[k]][0], self.points[t[k]][1]);
            let v = [0, 1, 2].map(|k| self.values[t[k]]);
            // A corner without a value (a PD point has no element stress) greys the
            // triangle out rather than leaving a hole.
            let grey = v.iter().any(|x| !x.is_finite());
            c.fill_triangle([corner(0), corner(1), corner(2)], v, |x| {
                if grey {
                    Rgb(200, 200, 200)
                } else {
                    viridis((x - lo) / (hi - lo))
                }
            });
        }
        for (a, b) in self.outline {
            let (ax, ay) = to_px(a[0], a[1]);
            let (bx, by) = to_px(b[0], b[1]);
            c.line(ax, ay, bx, by, Rgb(255, 255, 255));
        }
        let frame = Rgb(40, 40, 40);
        let (fx0, fy0) = to_px(x0, y1);
        let (fx1, fy1) = to_px(x1, y0);
        c.rect(fx0, fy0, fx1, fy1, frame);
        for t in ticks(x0, x1, 6) {
            let (px, _) = to_px(t, y0);
            c.line(px, fy1, px, fy1 + 6.0, frame);
            c.text(px, fy1 + 10.0, &label(t), 15.0, frame, 0.5);
        }
        for t in ticks(y0, y1, 6) {
            let (_, py) = to_px(x0, t);
            c.line(fx0 - 6.0, py, fx0, py, frame);
            c.text(fx0 - 10.0, py - 8.0, &label(t), 15.0, frame, 1.0);
        }
        c.text(0.5 * (fx0 + fx1), fy1 + 34.0, self.axes.0, 17.0, frame, 0.5);
        c.text_vertical(22.0, 0.5 * (fy0 + fy1), self.axes.1, 17.0, frame);
        c.text(0.5 * w as f64, 18.0, self.title, 20.0, frame, 0.5);
        // Colour bar.
        let (cb0, cb1, ct, cbm) = (840.0, 870.0, by0 + 40.0, by0 + bh - 40.0);
        for k in 0..(cbm - ct) as usize {
            let t = 1.0 - k as f64 / (cbm - ct);
            c.fill_rect(cb0, ct + k as f64, cb1, ct + k as f64 + 1.0, viridis(t));
        }
        c.rect(cb0, ct, cb1, cbm, frame);
        for t in ticks(lo, hi, 6) {
            let py = cbm - (t - lo) / (hi - lo) * (cbm - ct);
            c.line(cb1, py, cb1 + 5.0, py, frame);
            c.text(cb1 + 8.0, py - 8.0, &label(t), 14.0, frame, 0.0);
        }
        c.text(
            0.5 * (cb0 + cb1),
            ct - 26.0,
            self.bar_label,
            15.0,
            frame,
            0.5,
        );
        c
    }
}

/// A line chart of one or more series.
pub struct LineChart<'a> {
    /// Title.
    pub title: &'a str,
    /// Axis labels (with units).
    pub axes: (&'a str, &'a str),
    /// (legend, points) per series.
    pub series: Vec<(String, Vec<(f64, f64)>)>,
}

impl LineChart<'_> {
    /// Draws the chart into a new canvas.
    pub fn draw(&self) -> Canvas {
        let (w, h) = (900u32, 640u32);
        let mut c = Canvas::new(w, h);
        let pts = self
            .series
            .iter()
            .flat_map(|s| s.1.iter())
            .filter(|p| p.0.is_finite() && p.1.is_finite());
        let (mut x0, mut x1, mut y0, mut y1) = (
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
        );
        for p in pts {
            x0 = x0.min(p.0);
            x1 = x1.max(p.0);
            y0 = y0.min(p.1);
            y1 = y1.max(p.1);
        }
        if !(x1 > x0) {
            x1 = x0 + 1.0;
        }
        y0 = y0.min(0.0);
        if !(y1 > y0) {
            y1 = y0 + 1.0;
        }
        let pad = 0.05 * (y1 - y0);
        y1 += pad;
        let (bx0, by0, bx1, by1) = (110.0, 50.0, 860.0, 560.0);
        let to_px = |x: f64, y: f64| {
            (
                bx0 + (x - x0) / (x1 - x0) * (bx1 - bx0),
                by1 - (y - y0) / (y1 - y0) * (by1 - by0),
            )
        };
        let frame = Rgb(40, 40, 40);
        let grid = Rgb(225, 225, 225);
        for t in ticks(x0, x1, 8) {
            let (px, _) = to_px(t, y0);
            c.line(px, by0, px, by1, grid);
            c.line(px, by1, px, by1 + 6.0, frame);
            c.text(px, by1 + 10.0, &label(t), 15.0, frame, 0.5);
        }
        for t in ticks(y0, y1, 8) {
            let (_, py) = to_px(x0, t);
            c.line(bx0, py, bx1, py, grid);
            c.line(bx0 - 6.0, py, bx0, py, frame);
            c.text(bx0 - 10.0, py - 8.0, &label(t), 15.0, frame, 1.0);
        }
        c.rect(bx0, by0, bx1, by1, frame);
        let colours = [
            Rgb(31, 119, 180),
            Rgb(214, 39, 40),
            Rgb(44, 160, 44),
            Rgb(148, 103, 189),
        ];
        for (k, (name, s)) in self.series.iter().enumerate() {
            let col = colours[k % colours.len()];
            // Every series after the first is dashed (longer dashes for later ones), so
            // that one lying on another, as two symmetric crack tips do, shows through.
            let mut dash = Dash::new(k);
            for pair in s.windows(2) {
                let (a, b) = (to_px(pair[0].0, pair[0].1), to_px(pair[1].0, pair[1].1));
                dash.line(&mut c, a, b, col);
            }
            let ly = by0 + 14.0 + 22.0 * k as f64;
            Dash::new(k).line(&mut c, (bx1 - 200.0, ly), (bx1 - 170.0, ly), col);
            c.text(bx1 - 162.0, ly - 9.0, name, 15.0, frame, 0.0);
        }
        c.text(0.5 * (bx0 + bx1), by1 + 36.0, self.axes.0, 17.0, frame, 0.5);
        c.text_vertical(24.0, 0.5 * (by0 + by1), self.axes.1, 17.0, frame);
        c.text(0.5 * w as f64, 16.0, self.title, 20.0, frame, 0.5);
        c
    }
}

/// A dash pattern carried along a polyline: series 0 solid; series k > 0 dashes of
/// 6 + 4k px with gaps of 5 px, so that no two series share a pattern.
struct Dash {
    on: f64,
    off: f64,
    /// Arc length (px) into the current period.
    at: f64,
}

impl Dash {
    fn new(series: usize) -> Self {
        let on = if series == 0 {
            f64::INFINITY
        } else {
            6.0 + 4.0 * series as f64
        };
        Self {
            on,
            off: 5.0,
            at: 0.0,
        }
    }

    fn line(&mut self, c: &mut Canvas, a: (f64, f64), b: (f64, f64), col: Rgb) {
        let len = ((b.0 - a.0).powi(2) + (b.1 - a.1).powi(2)).sqrt();
        if !len.is_finite() {
            return;
        }
        if self.on.is_infinite() {
            c.thick_line(a.0, a.1, b.0, b.1, col);
            return;
        }
        let at = |s: f64| (a.0 + (b.0 - a.0) * s / len, a.1 + (b.1 - a.1) * s / len);
        let period = self.on + self.off;
        let mut s = 0.0;
        while s < len {
            let left = if self.at < self.on {
                self.on - self.at
            } else {
                period - self.at
            };
            let step = left.min(len - s);
            if self.at < self.on {
                let (p, q) = (at(s), at(s + step));
                c.thick_line(p.0, p.1, q.0, q.1, col);
            }
            s += step;
            self.at = (self.at + step) % period;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ticks_are_round_and_cover_the_range() {
        assert_eq!(
            ticks(0.0, 1.0, 5),
            vec![0.0, 0.2, 0.4, 0.6000000000000001, 0.8, 1.0]
        );
        let t = ticks(-0.5, 0.5, 4);
        assert!(t.contains(&0.0) && t.len() >= 3);
        assert_eq!(label(0.25), "0.25");
        assert_eq!(label(2.5e-7), "2.5e-7");
        assert_eq!(label(1.5e-4), "1.5e-4");
        assert_eq!(label(1e-4), "1e-4");
    }
}

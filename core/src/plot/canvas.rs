use ab_glyph::{point, Font, FontRef, PxScale, ScaleFont};
use std::sync::OnceLock;

/// An RGB colour.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Rgb(pub u8, pub u8, pub u8);

static FONT_BYTES: &[u8] = include_bytes!("../../assets/DejaVuSans.ttf");

fn font() -> &'static FontRef<'static> {
    static F: OnceLock<FontRef<'static>> = OnceLock::new();
    F.get_or_init(|| FontRef::try_from_slice(FONT_BYTES).expect("embedded font is valid"))
}

/// A white RGB raster with drawing primitives in pixel coordinates (y down).
pub struct Canvas {
    /// Width (px).
    pub width: u32,
    /// Height (px).
    pub height: u32,
    /// Pixels, row-major RGB.
    pub rgb: Vec<u8>,
}

impl Canvas {
    /// A white canvas.
    pub fn new(width: u32, height: u32) -> Self {
        Self {
            width,
            height,
            rgb: vec![255; (width * height * 3) as usize],
        }
    }

    fn blend(&mut self, x: i64, y: i64, c: Rgb, a: f32) {
        if x < 0 || y < 0 || x >= self.width as i64 || y >= self.height as i64 {
            return;
        }
        let k = ((y as u32 * self.width + x as u32) * 3) as usize;
        let a = a.clamp(0.0, 1.0);
        for (o, v) in [c.0, c.1, c.2].iter().enumerate() {
            let p = self.rgb[k + o] as f32;
            self.rgb[k + o] = (p + (*v as f32 - p) * a).round() as u8;
        }
    }

    /// Fills the rectangle with corners (x0, y0), (x1, y1).
    pub fn fill_rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        let (xa, xb) = (x0.min(x1).round() as i64, x0.max(x1).round() as i64);
        let (ya, yb) = (y0.min(y1).round() as i64, y0.max(y1).round() as i64);
        for y in ya..yb.max(ya + 1) {
            for x in xa..xb.max(xa + 1) {
                self.blend(x, y, c, 1.0);
            }
        }
    }

    /// Fills the triangle with corners `p` (px), each pixel coloured by `colour` of the
    /// corner values `v` interpolated linearly (barycentric) to the pixel's centre.
    pub fn fill_triangle(&mut self, p: [(f64, f64); 3], v: [f64; 3], colour: impl Fn(f64) -> Rgb) {
        let area = (p[1].0 - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (p[1].1 - p[0].1);
        if area.abs() < 1e-12 {
            return;
        }
        let xa = p
            .iter()
            .map(|q| q.0)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as i64;
        let xb = p
            .iter()
            .map(|q| q.0)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min(self.width as f64) as i64;
        let ya = p
            .iter()
            .map(|q| q.1)
            .fold(f64::INFINITY, f64::min)
            .floor()
            .max(0.0) as i64;
        let yb = p
            .iter()
            .map(|q| q.1)
            .fold(f64::NEG_INFINITY, f64::max)
            .ceil()
            .min(self.height as f64) as i64;
        // A pixel whose centre is within half a pixel of an edge counts as inside, so
        // that neighbouring triangles leave no white seams between them.
        let slack = 0.5
            * [(0, 1), (1, 2), (2, 0)]
                .iter()
                .map(|&(a, b)| ((p[b].0 - p[a].0).powi(2) + (p[b].1 - p[a].1).powi(2)).sqrt())
                .fold(0.0, f64::max)
            / area.abs();
        for y in ya..yb {
            for x in xa..xb {
                let (cx, cy) = (x as f64 + 0.5, y as f64 + 0.5);
                let w1 =
                    ((cx - p[0].0) * (p[2].1 - p[0].1) - (p[2].0 - p[0].0) * (cy - p[0].1)) / area;
                let w2 =
                    ((p[1].0 - p[0].0) * (cy - p[0].1) - (cx - p[0].0) * (p[1].1 - p[0].1)) / area;
                let w0 = 1.0 - w1 - w2;
                if w0 >= -slack && w1 >= -slack && w2 >= -slack {
                    let t = w0.clamp(0.0, 1.0) * v[0]
                        + w1.clamp(0.0, 1.0) * v[1]
                        + w2.clamp(0.0, 1.0) * v[2];
                    let norm = w0.clamp(0.0, 1.0) + w1.clamp(0.0, 1.0) + w2.clamp(0.0, 1.0);
                    self.blend(x, y, colour(t / norm), 1.0);
                }
            }
        }
    }

    /// A one-pixel line.
    pub fn line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        let n = (x1 - x0).abs().max((y1 - y0).abs()).ceil().max(1.0) as usize;
        for k in 0..=n {
            let t = k as f64 / n as f64;
            self.blend(
                (x0 + t * (x1 - x0)).round() as i64,
                (y0 + t * (y1 - y0)).round() as i64,
                c,
                1.0,
            );
        }
    }

    /// A two-pixel line.
    pub fn thick_line(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        for (dx, dy) in [(0.0, 0.0), (1.0, 0.0), (0.0, 1.0), (1.0, 1.0)] {
            self.line(
                x0 + dx - 0.5,
                y0 + dy - 0.5,
                x1 + dx - 0.5,
                y1 + dy - 0.5,
                c,
            );
        }
    }

    /// Rectangle outline.
    pub fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: Rgb) {
        self.line(x0, y0, x1, y0, c);
        self.line(x1, y0, x1, y1, c);
        self.line(x1, y1, x0, y1, c);
        self.line(x0, y1, x0, y0, c);
    }

    fn text_width(s: &str, size: f32) -> f64 {
        let f = font().as_scaled(PxScale::from(size));
        s.chars().map(|ch| f.h_advance(f.glyph_id(ch))).sum::<f32>() as f64
    }

    /// Text of pixel height `size` whose top edge is at `y`; `ax` ∈ [0, 1] anchors it
    /// horizontally (0 left, 0.5 centre, 1 right) at `x`.
    pub fn text(&mut self, x: f64, y: f64, s: &str, size: f32, c: Rgb, ax: f64) {
        let f = font().as_scaled(PxScale::from(size));
        let mut pen = x - ax * Self::text_width(s, size);
        let base = y + f.ascent() as f64;
        for ch in s.chars() {
            let id = f.glyph_id(ch);
            let g = id.with_scale_and_position(PxScale::from(size), point(pen as f32, base as f32));
            if let Some(o) = font().outline_glyph(g) {
                let b = o.px_bounds();
                o.draw(|gx, gy, cov| {
                    self.blend(
                        b.min.x as i64 + gx as i64,
                        b.min.y as i64 + gy as i64,
                        c,
                        cov,
                    )
                });
            }
            pen += f.h_advance(id) as f64;
        }
    }

    /// Text rotated 90° (reading upwards), centred at (x, y).
    pub fn text_vertical(&mut self, x: f64, y: f64, s: &str, size: f32, c: Rgb) {
        let w = Self::text_width(s, size).ceil() as u32 + 4;
        let h = (size * 1.4).ceil() as u32;
        let mut tmp = Canvas::new(w, h);
        tmp.text(2.0, 0.0, s, size, c, 0.0);
        for ty in 0..h {
            for tx in 0..w {
                let k = ((ty * w + tx) * 3) as usize;
                let px = Rgb(tmp.rgb[k], tmp.rgb[k + 1], tmp.rgb[k + 2]);
                if px != Rgb(255, 255, 255) {
                    // (tx, ty) → (x − h/2 + ty, y + w/2 − tx)
                    let (dx, dy) = (
                        x - h as f64 / 2.0 + ty as f64,
                        y + w as f64 / 2.0 - tx as f64,
                    );
                    self.blend(dx.round() as i64, dy.round() as i64, px, 1.0);
                }
            }
        }
    }

    /// The canvas as PNG bytes.
    pub fn to_png(&self) -> Vec<u8> {
        super::png::encode_rgb(self.width, self.height, &self.rgb)
    }
}

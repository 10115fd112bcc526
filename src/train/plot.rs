//! Loss curves as a PNG: a small software rasterizer (lines, rectangles, a
//! 5×7 bitmap font) over an RGB buffer, written with the `png` crate. No
//! plotting dependency for two panels of lines.
//!
//! Panel 1: the training loss terms against the step, log₁₀ y axis, each
//! smoothed by a trailing moving average. Panel 2 (when given): validation
//! figures (AP, IoU, ...) against the step, linear y axis.

use std::path::Path;

/// One named curve: (x, y) points in x order.
#[derive(Clone, Debug, PartialEq)]
pub struct Series {
    pub name: String,
    pub points: Vec<(f64, f64)>,
}

/// An RGB image.
pub struct Canvas {
    pub width: usize,
    pub height: usize,
    pub pixels: Vec<[u8; 3]>,
}

type Rgb = [u8; 3];
const WHITE: Rgb = [255, 255, 255];
const BLACK: Rgb = [0, 0, 0];
const GRID: Rgb = [225, 225, 225];
/// Distinct line colours (Tableau 10).
const PALETTE: [Rgb; 10] = [
    [31, 119, 180],
    [255, 127, 14],
    [44, 160, 44],
    [214, 39, 40],
    [148, 103, 189],
    [140, 86, 75],
    [227, 119, 194],
    [127, 127, 127],
    [188, 189, 34],
    [23, 190, 207],
];

impl Canvas {
    pub fn new(width: usize, height: usize) -> Self {
        Self {
            width,
            height,
            pixels: vec![WHITE; width * height],
        }
    }

    fn put(&mut self, x: i64, y: i64, c: Rgb) {
        if x >= 0 && y >= 0 && (x as usize) < self.width && (y as usize) < self.height {
            self.pixels[y as usize * self.width + x as usize] = c;
        }
    }

    /// A filled axis-aligned rectangle.
    pub fn rect(&mut self, x0: i64, y0: i64, x1: i64, y1: i64, c: Rgb) {
        for y in y0.min(y1)..=y0.max(y1) {
            for x in x0.min(x1)..=x0.max(x1) {
                self.put(x, y, c);
            }
        }
    }

    /// A line (Bresenham), `thick` pixels wide.
    pub fn line(&mut self, (x0, y0): (i64, i64), (x1, y1): (i64, i64), c: Rgb, thick: i64) {
        let (dx, dy) = ((x1 - x0).abs(), -(y1 - y0).abs());
        let (sx, sy) = (if x0 < x1 { 1 } else { -1 }, if y0 < y1 { 1 } else { -1 });
        let (mut x, mut y, mut err) = (x0, y0, dx + dy);
        loop {
            self.rect(x, y, x + thick - 1, y + thick - 1, c);
            if x == x1 && y == y1 {
                break;
            }
            let e2 = 2 * err;
            if e2 >= dy {
                err += dy;
                x += sx;
            }
            if e2 <= dx {
                err += dx;
                y += sy;
            }
        }
    }

    /// Text in the 5×7 font at `scale`, top-left at (x, y). Unknown glyphs
    /// draw as a box.
    pub fn text(&mut self, x: i64, y: i64, text: &str, c: Rgb, scale: i64) {
        for (i, ch) in text.chars().enumerate() {
            let rows = glyph(ch);
            let left = x + i as i64 * 6 * scale;
            for (r, bits) in rows.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        let (px, py) = (left + col * scale, y + r as i64 * scale);
                        self.rect(px, py, px + scale - 1, py + scale - 1, c);
                    }
                }
            }
        }
    }

    /// Writes the canvas as an 8-bit RGB PNG.
    pub fn save_png(&self, path: &Path) -> anyhow::Result<()> {
        crate::formats::png::write_rgb(path, self.width, self.height, &self.pixels)
    }
}

/// Width of `text` in pixels at `scale`.
fn text_width(text: &str, scale: i64) -> i64 {
    text.chars().count() as i64 * 6 * scale
}

/// A trailing moving average over `window` points.
pub fn smooth(points: &[(f64, f64)], window: usize) -> Vec<(f64, f64)> {
    let window = window.max(1);
    let mut sum = 0.0;
    let mut out = Vec::with_capacity(points.len());
    for (i, &(x, y)) in points.iter().enumerate() {
        sum += y;
        if i >= window {
            sum -= points[i - window].1;
        }
        out.push((x, sum / (i + 1).min(window) as f64));
    }
    out
}

/// Draws one panel of `series` into the rectangle (left, top, width, height)
/// of the canvas.
pub fn draw_panel(
    canvas: &mut Canvas,
    area: (i64, i64, i64, i64),
    title: &str,
    series: &[Series],
    log_y: bool,
) {
    let (left, top, width, height) = area;
    let (px0, py0) = (left + 70, top + 30);
    let (px1, py1) = (left + width - 170, top + height - 35);
    canvas.text(left + 70, top + 8, title, BLACK, 2);
    let transform = |y: f64| if log_y { y.max(1e-12).log10() } else { y };
    let all = series
        .iter()
        .flat_map(|s| s.points.iter())
        .filter(|p| p.1.is_finite() && (!log_y || p.1 > 0.0));
    let (mut x_min, mut x_max, mut y_min, mut y_max) = (
        f64::INFINITY,
        f64::NEG_INFINITY,
        f64::INFINITY,
        f64::NEG_INFINITY,
    );
    for &(x, y) in all {
        x_min = x_min.min(x);
        x_max = x_max.max(x);
        y_min = y_min.min(transform(y));
        y_max = y_max.max(transform(y));
    }
    if !x_min.is_finite() {
        canvas.text(px0 + 10, py0 + 10, "no data", BLACK, 2);
        return;
    }
    if x_max <= x_min {
        x_max = x_min + 1.0;
    }
    if log_y {
        (y_min, y_max) = (y_min.floor(), y_max.ceil().max(y_min.floor() + 1.0));
    } else {
        let pad = ((y_max - y_min) * 0.05).max(1e-3);
        (y_min, y_max) = (y_min.min(0.0), y_max + pad);
    }
    let to_px = |x: f64, y: f64| {
        let u = (x - x_min) / (x_max - x_min);
        let v = (transform(y) - y_min) / (y_max - y_min);
        (
            (px0 as f64 + u * (px1 - px0) as f64).round() as i64,
            (py1 as f64 - v * (py1 - py0) as f64).round() as i64,
        )
    };
    // Grid and tick labels.
    let y_ticks: Vec<f64> = if log_y {
        (y_min as i64..=y_max as i64)
            .map(|e| 10f64.powi(e as i32))
            .collect()
    } else {
        (0..=5)
            .map(|i| y_min + (y_max - y_min) * i as f64 / 5.0)
            .collect()
    };
    for y in y_ticks {
        let (_, py) = to_px(x_min, y);
        canvas.line((px0, py), (px1, py), GRID, 1);
        let label = if log_y {
            format!("1e{}", y.log10().round() as i64)
        } else {
            format!("{y:.2}")
        };
        canvas.text(px0 - 8 - text_width(&label, 1), py - 3, &label, BLACK, 1);
    }
    for i in 0..=5 {
        let x = x_min + (x_max - x_min) * i as f64 / 5.0;
        let (px, _) = to_px(x, if log_y { 10f64.powf(y_min) } else { y_min });
        canvas.line((px, py0), (px, py1), GRID, 1);
        let label = format!("{}", x.round() as i64);
        canvas.text(px - text_width(&label, 1) / 2, py1 + 8, &label, BLACK, 1);
    }
    canvas.text(px1 - text_width("step", 1), py1 + 20, "step", BLACK, 1);
    canvas.line((px0, py0), (px0, py1), BLACK, 1);
    canvas.line((px0, py1), (px1, py1), BLACK, 1);
    // Curves and legend.
    for (k, s) in series.iter().enumerate() {
        let colour = PALETTE[k % PALETTE.len()];
        let visible: Vec<(i64, i64)> = s
            .points
            .iter()
            .filter(|p| p.1.is_finite() && (!log_y || p.1 > 0.0))
            .map(|&(x, y)| to_px(x, y))
            .collect();
        for pair in visible.windows(2) {
            canvas.line(pair[0], pair[1], colour, 2);
        }
        if let [only] = visible[..] {
            canvas.rect(only.0 - 2, only.1 - 2, only.0 + 2, only.1 + 2, colour);
        }
        let ly = py0 + 4 + k as i64 * 16;
        canvas.rect(px1 + 14, ly, px1 + 30, ly + 8, colour);
        canvas.text(px1 + 36, ly + 1, &s.name, BLACK, 1);
    }
}

/// The full figure: training terms (log y) and, if any, validation figures.
pub fn render(losses: &[Series], validation: &[Series], title: &str) -> Canvas {
    let (width, panel) = (1000i64, 420i64);
    let panels = if validation.is_empty() { 1 } else { 2 };
    let mut canvas = Canvas::new(width as usize, (panel * panels) as usize);
    draw_panel(&mut canvas, (0, 0, width, panel), title, losses, true);
    if !validation.is_empty() {
        draw_panel(
            &mut canvas,
            (0, panel, width, panel),
            "validation",
            validation,
            false,
        );
    }
    canvas
}

/// 5×7 glyph rows (bit 4 = leftmost column); letters are drawn lower-case.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_lowercase() {
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        'a' => [0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E],
        'c' => [0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E],
        'd' => [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F],
        'e' => [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'f' => [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08],
        'g' => [0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E],
        'j' => [0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0C],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E],
        'p' => [0x00, 0x00, 0x1E, 0x11, 0x1E, 0x10, 0x10],
        'q' => [0x00, 0x00, 0x0D, 0x13, 0x0F, 0x01, 0x01],
        'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E],
        't' => [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06],
        'u' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D],
        'v' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'w' => [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A],
        'x' => [0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11],
        'y' => [0x00, 0x00, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        'z' => [0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '_' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x1F],
        '+' => [0x00, 0x04, 0x04, 0x1F, 0x04, 0x04, 0x00],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        ' ' => [0; 7],
        _ => [0x1F, 0x11, 0x11, 0x11, 0x11, 0x11, 0x1F],
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_is_a_trailing_mean() {
        let points: Vec<(f64, f64)> = (0..5).map(|i| (i as f64, i as f64)).collect();
        let s = smooth(&points, 2);
        assert_eq!(
            s.iter().map(|p| p.1).collect::<Vec<_>>(),
            vec![0.0, 0.5, 1.5, 2.5, 3.5]
        );
    }

    #[test]
    fn render_draws_each_series_in_its_colour_and_writes_a_png() {
        let losses = vec![
            Series {
                name: "total".into(),
                points: (1..50).map(|i| (i as f64, 10.0 / i as f64)).collect(),
            },
            Series {
                name: "view".into(),
                points: (1..50).map(|i| (i as f64, 0.1)).collect(),
            },
        ];
        let validation = vec![Series {
            name: "ap".into(),
            points: vec![(10.0, 0.1), (40.0, 0.3)],
        }];
        let canvas = render(&losses, &validation, "loss");
        assert_eq!((canvas.width, canvas.height), (1000, 840));
        for colour in &PALETTE[..2] {
            let count = canvas.pixels.iter().filter(|p| *p == colour).count();
            assert!(count > 500, "colour {colour:?} drawn {count} px");
        }
        let path = std::env::temp_dir().join(format!("occugrasp-plot-{}.png", std::process::id()));
        canvas.save_png(&path).unwrap();
        let decoder =
            png::Decoder::new(std::io::BufReader::new(std::fs::File::open(&path).unwrap()));
        let reader = decoder.read_info().unwrap();
        assert_eq!((reader.info().width, reader.info().height), (1000, 840));
        std::fs::remove_file(path).unwrap();
    }

    #[test]
    fn an_empty_panel_says_so_instead_of_failing() {
        let canvas = render(
            &[Series {
                name: "total".into(),
                points: vec![],
            }],
            &[],
            "loss",
        );
        assert!(canvas.pixels.contains(&BLACK));
    }
}

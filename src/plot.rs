//! Figures for the experiment reports (plotters): line charts over time and the image-plane
//! view of feature paths, each written as PNG and SVG.
//!
//! Text is drawn with DejaVu Sans read from the system (Debian package `fonts-dejavu-core`,
//! installed by `scripts/setup.sh`), so no font library is linked.

use plotters::coord::Shift;
use plotters::prelude::*;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

const FONT_PATHS: [&str; 2] = [
    "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf",
    "/usr/share/fonts/dejavu/DejaVuSans.ttf",
];

/// Register the figure font once per process.
fn ensure_font() -> Result<(), String> {
    static FONT: OnceLock<Result<(), String>> = OnceLock::new();
    FONT.get_or_init(|| {
        let path = FONT_PATHS
            .iter()
            .find(|p| Path::new(p).exists())
            .ok_or_else(|| {
                format!(
                    "no figure font: none of {FONT_PATHS:?} exists (install the Debian package \
                     fonts-dejavu-core, e.g. with ./scripts/setup.sh)"
                )
            })?;
        let bytes = std::fs::read(path).map_err(|e| format!("cannot read font {path}: {e}"))?;
        plotters::style::register_font("sans-serif", FontStyle::Normal, Box::leak(bytes.into()))
            .map_err(|_| format!("font {path} is not a usable TrueType font"))
    })
    .clone()
}

/// One curve of a line chart.
pub struct Series {
    pub label: String,
    pub points: Vec<(f64, f64)>,
    /// Error bars `(x, low, high)` drawn in the curve's colour (confidence intervals); empty for
    /// none.
    pub intervals: Vec<(f64, f64, f64)>,
}

impl Series {
    /// A curve without error bars.
    pub fn line(label: impl Into<String>, points: Vec<(f64, f64)>) -> Self {
        Self {
            label: label.into(),
            points,
            intervals: Vec::new(),
        }
    }
}

/// A line chart of `series`, with optional vertical markers (x, label) such as state changes.
pub struct LineChart<'a> {
    pub title: &'a str,
    pub x_label: &'a str,
    pub y_label: &'a str,
    pub series: &'a [Series],
    pub markers: &'a [(f64, String)],
}

/// Feature paths in the image plane (paper Fig. 7): where each feature started, its predicted
/// goal, the straight path IBVS would ideally follow and the path it took.
pub struct ImagePlaneChart<'a> {
    pub title: &'a str,
    pub width_px: u32,
    pub height_px: u32,
    pub initial_px: &'a [(f64, f64)],
    pub goal_px: &'a [(f64, f64)],
    pub paths_px: &'a [Vec<(f64, f64)>],
}

fn palette(i: usize) -> RGBColor {
    const C: [RGBColor; 8] = [
        RGBColor(31, 119, 180),
        RGBColor(214, 39, 40),
        RGBColor(44, 160, 44),
        RGBColor(148, 103, 189),
        RGBColor(255, 127, 14),
        RGBColor(23, 190, 207),
        RGBColor(140, 86, 75),
        RGBColor(127, 127, 127),
    ];
    C[i % C.len()]
}

fn err<E: std::fmt::Debug>(e: E) -> String {
    format!("plotting: {e:?}")
}

/// `stem.png` and `stem.svg`.
fn outputs(stem: &Path) -> (PathBuf, PathBuf) {
    (stem.with_extension("png"), stem.with_extension("svg"))
}

fn draw_lines<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &LineChart<'_>,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(err)?;
    let pts = c.series.iter().flat_map(|s| {
        s.points
            .iter()
            .copied()
            .chain(s.intervals.iter().map(|&(x, _, high)| (x, high)))
    });
    let (mut x0, mut x1, mut y1) = (f64::INFINITY, f64::NEG_INFINITY, 0.0f64);
    for (x, y) in pts.filter(|p| p.0.is_finite() && p.1.is_finite()) {
        x0 = x0.min(x);
        x1 = x1.max(x);
        y1 = y1.max(y);
    }
    if !x0.is_finite() {
        (x0, x1) = (0.0, 1.0);
    }
    if x1 <= x0 {
        x1 = x0 + 1.0;
    }
    let y1 = if y1 > 0.0 { y1 * 1.05 } else { 1.0 };
    let mut chart = ChartBuilder::on(root)
        .caption(c.title, ("sans-serif", 22))
        .margin(12)
        .x_label_area_size(40)
        .y_label_area_size(60)
        .build_cartesian_2d(x0..x1, 0.0..y1)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc(c.x_label)
        .y_desc(c.y_label)
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(err)?;
    for (x, label) in c.markers {
        let grey = RGBColor(150, 150, 150);
        chart
            .draw_series(LineSeries::new([(*x, 0.0), (*x, y1)], grey.stroke_width(1)))
            .map_err(err)?;
        chart
            .draw_series([Text::new(
                label.clone(),
                (*x, y1 * 0.97),
                ("sans-serif", 12).into_font().color(&grey),
            )])
            .map_err(err)?;
    }
    for (i, s) in c.series.iter().enumerate() {
        let colour = palette(i);
        chart
            .draw_series(LineSeries::new(
                s.points.iter().copied().filter(|p| p.1.is_finite()),
                colour.stroke_width(2),
            ))
            .map_err(err)?
            .label(s.label.clone())
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(2)));
        let cap = (x1 - x0) * 0.006;
        for &(x, low, high) in s
            .intervals
            .iter()
            .filter(|b| b.1.is_finite() && b.2.is_finite())
        {
            let bar = [
                vec![(x, low), (x, high)],
                vec![(x - cap, low), (x + cap, low)],
                vec![(x - cap, high), (x + cap, high)],
            ];
            chart
                .draw_series(
                    bar.into_iter()
                        .map(|l| PathElement::new(l, colour.stroke_width(1))),
                )
                .map_err(err)?;
        }
        // Sparse series (a sweep) are points as much as a line.
        if s.points.len() <= 20 {
            chart
                .draw_series(
                    s.points
                        .iter()
                        .filter(|p| p.1.is_finite())
                        .map(|p| Circle::new(*p, 4, colour.filled())),
                )
                .map_err(err)?;
        }
    }
    if c.series.len() > 1 {
        chart
            .configure_series_labels()
            .background_style(WHITE.mix(0.85))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .draw()
            .map_err(err)?;
    }
    root.present().map_err(err)
}

/// Write `c` as `stem.png` and `stem.svg`.
pub fn line_chart(stem: &Path, c: &LineChart<'_>) -> Result<(), String> {
    ensure_font()?;
    let (png, svg) = outputs(stem);
    draw_lines(&BitMapBackend::new(&png, (900, 500)).into_drawing_area(), c)?;
    let r = draw_lines(&SVGBackend::new(&svg, (900, 500)).into_drawing_area(), c);
    r
}

fn draw_image_plane<DB: DrawingBackend>(
    root: &DrawingArea<DB, Shift>,
    c: &ImagePlaneChart<'_>,
) -> Result<(), String> {
    root.fill(&WHITE).map_err(err)?;
    let (w, h) = (c.width_px as f64, c.height_px as f64);
    // Image rows grow downwards: the y axis runs from h at the bottom to 0 at the top.
    let mut chart = ChartBuilder::on(root)
        .caption(c.title, ("sans-serif", 20))
        .margin(12)
        .x_label_area_size(36)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..w, h..0.0)
        .map_err(err)?;
    chart
        .configure_mesh()
        .x_desc("u (px)")
        .y_desc("v (px)")
        .label_style(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    let ideal = RGBColor(150, 150, 150);
    let actual = RGBColor(31, 119, 180);
    for (a, b) in c.initial_px.iter().zip(c.goal_px) {
        chart
            .draw_series(LineSeries::new([*a, *b], ideal.stroke_width(1)))
            .map_err(err)?;
    }
    chart
        .draw_series(LineSeries::new([], ideal.stroke_width(1)))
        .map_err(err)?
        .label("ideal IBVS path")
        .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], ideal.stroke_width(1)));
    for (i, p) in c.paths_px.iter().enumerate() {
        let s = chart
            .draw_series(LineSeries::new(p.iter().copied(), actual.stroke_width(2)))
            .map_err(err)?;
        if i == 0 {
            s.label("actual path").legend(move |(x, y)| {
                PathElement::new([(x, y), (x + 18, y)], actual.stroke_width(2))
            });
        }
    }
    let red = RGBColor(214, 39, 40);
    let green = RGBColor(44, 160, 44);
    chart
        .draw_series(
            c.initial_px
                .iter()
                .map(|p| Circle::new(*p, 5, red.filled())),
        )
        .map_err(err)?
        .label("initial features")
        .legend(move |(x, y)| Circle::new((x + 9, y), 5, red.filled()));
    chart
        .draw_series(
            c.goal_px
                .iter()
                .map(|p| Cross::new(*p, 6, green.stroke_width(2))),
        )
        .map_err(err)?
        .label("predicted goal features")
        .legend(move |(x, y)| Cross::new((x + 9, y), 6, green.stroke_width(2)));
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 13))
        .draw()
        .map_err(err)?;
    root.present().map_err(err)
}

/// Write `c` as `stem.png` and `stem.svg`.
pub fn image_plane_chart(stem: &Path, c: &ImagePlaneChart<'_>) -> Result<(), String> {
    ensure_font()?;
    let (png, svg) = outputs(stem);
    let size = (c.width_px + 80, c.height_px + 90);
    draw_image_plane(&BitMapBackend::new(&png, size).into_drawing_area(), c)?;
    let r = draw_image_plane(&SVGBackend::new(&svg, size).into_drawing_area(), c);
    r
}

/// Write `text` in white at the top left of `img` (frame strips).
pub fn caption(img: &mut hal::RgbImage, text: &str) -> Result<(), String> {
    ensure_font()?;
    let (w, h) = (img.width, img.height);
    let root = BitMapBackend::with_buffer(&mut img.data, (w, h)).into_drawing_area();
    root.draw(&Text::new(
        text.to_string(),
        (6, 3),
        ("sans-serif", 15).into_font().color(&WHITE),
    ))
    .map_err(err)?;
    root.present().map_err(err)
}

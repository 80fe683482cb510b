//! PNG line plots of recorded time series.
//!
//! A figure is a grid of [`Panel`]s; each panel has a title, axis labels,
//! one or more [`Series`] drawn as lines in distinct colours, and optional
//! labelled horizontal dashed reference lines (a ±0.13 rad tilt bound, a
//! saturation limit). [`render_png`] draws the grid into one PNG file.
//!
//! Long series are reduced before drawing to a min/max envelope per pixel
//! column: for every column of the plot area the lowest and highest sample
//! that falls into it are kept, in the order they occurred, and drawn as one
//! vertical stroke at the column's centre. A signal that
//! chatters far faster than one pixel column can show (a sliding-mode
//! control input switching at 500 Hz over minutes) is therefore drawn as the
//! solid band it really spans instead of an aliased or thinned-out line, and
//! drawing costs O(samples) plus O(width) line segments, however long the
//! recording.
//!
//! ```no_run
//! # fn main() -> Result<(), twip_monitor::PlotError> {
//! use twip_monitor::{render_png, Panel, Series};
//! let t: Vec<f64> = (0..1000).map(|i| i as f64 * 1e-3).collect();
//! let theta = Series::new("theta", t.iter().map(|&t| (t, 0.1 * (10.0 * t).sin())));
//! let panel = Panel::new("Tilt", "t [s]", "theta [rad]")
//!     .with_series(theta)
//!     .with_reference("+0.13 rad bound", 0.13)
//!     .with_reference("-0.13 rad bound", -0.13);
//! render_png("tilt.png".as_ref(), &[panel], 1, (800, 400))?;
//! # Ok(()) }
//! ```

use std::path::{Path, PathBuf};

use plotters::prelude::*;

/// The smallest panel [`render_png`] accepts, in pixels (width, height):
/// below it the title, tick labels and axis labels leave no plot area.
pub const MIN_PANEL_SIZE_PX: (u32, u32) = (160, 120);

/// The largest figure [`render_png`] draws, in pixels along either side.
/// The whole image is held in memory (3 bytes a pixel) before encoding.
pub const MAX_FIGURE_SIDE_PX: u32 = 16_384;

/// What can go wrong rendering a figure with [`render_png`].
///
/// Every variant names the output file; the `Display` text says which file
/// and what went wrong.
#[derive(Debug, thiserror::Error)]
pub enum PlotError {
    /// The figure has no panels.
    #[error("plot {}: no panels to draw", path.display())]
    NoPanels {
        /// The PNG that was to be written.
        path: PathBuf,
    },
    /// The grid was asked for zero columns.
    #[error("plot {}: the panel grid needs at least one column", path.display())]
    ZeroColumns {
        /// The PNG that was to be written.
        path: PathBuf,
    },
    /// The panel size is below [`MIN_PANEL_SIZE_PX`].
    #[error(
        "plot {}: panel size {width}x{height} px is below the minimum {}x{} px",
        path.display(), MIN_PANEL_SIZE_PX.0, MIN_PANEL_SIZE_PX.1
    )]
    PanelTooSmall {
        /// The PNG that was to be written.
        path: PathBuf,
        /// Requested panel width in pixels.
        width: u32,
        /// Requested panel height in pixels.
        height: u32,
    },
    /// The whole figure would exceed [`MAX_FIGURE_SIDE_PX`] along a side.
    #[error(
        "plot {}: figure of {width}x{height} px exceeds the maximum side of {} px",
        path.display(), MAX_FIGURE_SIDE_PX
    )]
    FigureTooLarge {
        /// The PNG that was to be written.
        path: PathBuf,
        /// Figure width in pixels (columns × panel width).
        width: u64,
        /// Figure height in pixels (rows × panel height).
        height: u64,
    },
    /// Drawing a panel failed, e.g. no usable font was found.
    #[error("plot {}: drawing panel {panel:?} failed: {message}", path.display())]
    Draw {
        /// The PNG that was to be written.
        path: PathBuf,
        /// Title of the panel being drawn.
        panel: String,
        /// The plotting backend's description of the failure.
        message: String,
    },
    /// Encoding or writing the PNG file failed (missing directory,
    /// permissions, disk full, ...).
    #[error("plot {}: cannot write PNG: {message}", path.display())]
    Save {
        /// The PNG that was to be written.
        path: PathBuf,
        /// The backend's description of the failure.
        message: String,
    },
}

/// One line of a panel: a label for the legend and its (x, y) points.
///
/// Points are drawn in the order given; non-finite points are skipped.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Series {
    /// Legend label.
    pub label: String,
    /// The points, normally in increasing x (time) order.
    pub points: Vec<(f64, f64)>,
}

impl Series {
    /// A series from a label and anything yielding `(x, y)` points: a `Vec`,
    /// or e.g. `t.iter().zip(&y).map(|(&t, &y)| (t, y))`.
    pub fn new(label: impl Into<String>, points: impl IntoIterator<Item = (f64, f64)>) -> Self {
        Series {
            label: label.into(),
            points: points.into_iter().collect(),
        }
    }
}

/// One chart of a figure.
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Panel {
    /// Caption above the chart.
    pub title: String,
    /// Description of the x axis, e.g. `"t [s]"`.
    pub x_label: String,
    /// Description of the y axis, e.g. `"theta [rad]"`.
    pub y_label: String,
    /// The lines, drawn in order, each in its own colour.
    pub series: Vec<Series>,
    /// Horizontal dashed lines: (legend label, y). Lines sharing a label
    /// share a colour and one legend entry, so `+bound` and `-bound` can be
    /// given the same label.
    pub reference_lines: Vec<(String, f64)>,
}

impl Panel {
    /// An empty panel with a title and axis labels.
    pub fn new(title: impl Into<String>, x_label: impl Into<String>, y_label: impl Into<String>) -> Self {
        Panel {
            title: title.into(),
            x_label: x_label.into(),
            y_label: y_label.into(),
            series: Vec::new(),
            reference_lines: Vec::new(),
        }
    }

    /// Adds a line.
    #[must_use]
    pub fn with_series(mut self, series: Series) -> Self {
        self.series.push(series);
        self
    }

    /// Adds a labelled horizontal dashed reference line at `y`.
    #[must_use]
    pub fn with_reference(mut self, label: impl Into<String>, y: f64) -> Self {
        self.reference_lines.push((label.into(), y));
        self
    }
}

/// Tableau 10: distinguishable, and readable on white.
const SERIES_COLOURS: [RGBColor; 10] = [
    RGBColor(31, 119, 180),
    RGBColor(255, 127, 14),
    RGBColor(44, 160, 44),
    RGBColor(214, 39, 40),
    RGBColor(148, 103, 189),
    RGBColor(140, 86, 75),
    RGBColor(227, 119, 194),
    RGBColor(127, 127, 127),
    RGBColor(188, 189, 34),
    RGBColor(23, 190, 207),
];

/// Reference lines are dashed and dark, so they read as annotations.
const REFERENCE_COLOURS: [RGBColor; 4] = [
    RGBColor(0, 0, 0),
    RGBColor(160, 0, 0),
    RGBColor(0, 0, 150),
    RGBColor(0, 110, 0),
];

/// The font family every text of a figure uses: [`FONT_TTF`], registered under this name.
pub(crate) const FONT: &str = "sans-serif";

/// DejaVu Sans, shipped in the crate (`fonts/`, licence in `fonts/LICENSE-DejaVu.txt`) and
/// rendered by plotters' pure-Rust `ab_glyph` backend: no system font, fontconfig or FreeType.
/// It covers the Greek letters and symbols of the rig's labels (φ, τ, x̄, ±).
const FONT_TTF: &[u8] = include_bytes!("../fonts/DejaVuSans.ttf");

/// Registers [`FONT_TTF`] as [`FONT`] once per process; false if the font did not parse.
pub(crate) fn font_registered() -> bool {
    static REGISTERED: std::sync::OnceLock<bool> = std::sync::OnceLock::new();
    *REGISTERED.get_or_init(|| plotters::style::register_font(FONT, FontStyle::Normal, FONT_TTF).is_ok())
}

/// Renders `panels` into one PNG at `path`, laid out row by row in a grid of
/// `columns` columns, each cell `panel_size_px` = (width, height) pixels.
///
/// The image is `columns × width` by `ceil(panels / columns) × height`
/// pixels; cells past the last panel stay white. Each panel gets its title,
/// axis labels, and a legend when it has more than one series or any
/// reference line. Axis ranges span all finite points and reference lines,
/// padded by 5 % on each side; a flat or empty range is widened so it is
/// never zero.
pub fn render_png(path: &Path, panels: &[Panel], columns: usize, panel_size_px: (u32, u32)) -> Result<(), PlotError> {
    let (pw, ph) = panel_size_px;
    if panels.is_empty() {
        return Err(PlotError::NoPanels {
            path: path.to_path_buf(),
        });
    }
    if columns == 0 {
        return Err(PlotError::ZeroColumns {
            path: path.to_path_buf(),
        });
    }
    if pw < MIN_PANEL_SIZE_PX.0 || ph < MIN_PANEL_SIZE_PX.1 {
        return Err(PlotError::PanelTooSmall {
            path: path.to_path_buf(),
            width: pw,
            height: ph,
        });
    }
    if !font_registered() {
        return Err(PlotError::Draw {
            path: path.to_path_buf(),
            panel: "(font)".into(),
            message: "the embedded DejaVu Sans font did not parse".into(),
        });
    }
    let rows = panels.len().div_ceil(columns);
    let width = (columns as u64).saturating_mul(u64::from(pw));
    let height = (rows as u64).saturating_mul(u64::from(ph));
    let max = u64::from(MAX_FIGURE_SIDE_PX);
    let (Ok(w32), Ok(h32)) = (u32::try_from(width), u32::try_from(height)) else {
        return Err(PlotError::FigureTooLarge {
            path: path.to_path_buf(),
            width,
            height,
        });
    };
    if width > max || height > max {
        return Err(PlotError::FigureTooLarge {
            path: path.to_path_buf(),
            width,
            height,
        });
    }

    // Draw into memory and write the file only once everything is drawn, so
    // a failed drawing leaves no half-drawn PNG behind.
    let mut rgb = vec![0u8; w32 as usize * h32 as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w32, h32)).into_drawing_area();
        let draw_err = |panel: &str, message: String| PlotError::Draw {
            path: path.to_path_buf(),
            panel: panel.to_owned(),
            message,
        };
        root.fill(&WHITE).map_err(|e| draw_err("(background)", e.to_string()))?;
        let cells = root.split_evenly((rows, columns));
        for (panel, cell) in panels.iter().zip(&cells) {
            draw_panel(cell, panel, panel_size_px).map_err(|m| draw_err(&panel.title, m))?;
        }
        root.present().map_err(|e| draw_err("(figure)", e.to_string()))?;
    }
    image::save_buffer_with_format(path, &rgb, w32, h32, image::ColorType::Rgb8, image::ImageFormat::Png).map_err(|e| {
        PlotError::Save {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    })
}

/// Draws one panel into its cell; the error is the backend's message.
fn draw_panel(
    cell: &DrawingArea<BitMapBackend<'_>, plotters::coord::Shift>,
    panel: &Panel,
    (pw, ph): (u32, u32),
) -> Result<(), String> {
    // Text and margins scale with the panel, within readable limits.
    let scale = f64::from(pw.min(ph * 2)) / 800.0;
    let px = |base: f64, lo: f64, hi: f64| (base * scale).clamp(lo, hi);
    let caption_px = px(28.0, 12.0, 30.0);
    let label_px = px(19.0, 10.0, 20.0);
    let margin = px(12.0, 4.0, 16.0) as u32;
    let x_area = (label_px * 2.8) as u32;
    let y_area = (label_px * 5.0) as u32;

    // Only points that are drawn count: both coordinates finite.
    let drawn = || {
        panel
            .series
            .iter()
            .flat_map(|s| &s.points)
            .filter(|(x, y)| x.is_finite() && y.is_finite())
    };
    let (x0, x1) = axis_range(drawn().map(|p| p.0));
    let (y0, y1) = axis_range(drawn().map(|p| p.1).chain(panel.reference_lines.iter().map(|r| r.1)));

    let mut chart = ChartBuilder::on(cell)
        .caption(&panel.title, (FONT, caption_px))
        .margin(margin)
        .x_label_area_size(x_area)
        .y_label_area_size(y_area)
        .build_cartesian_2d(x0..x1, y0..y1)
        .map_err(|e| e.to_string())?;

    // As many ticks as fit: x labels need ~4.5 em apart, y labels ~2.5 em.
    let (plot_w, plot_h) = chart.plotting_area().dim_in_pixel();
    let x_ticks = ((f64::from(plot_w) / (label_px * 4.5)) as usize).clamp(2, 10);
    let y_ticks = ((f64::from(plot_h) / (label_px * 2.5)) as usize).clamp(2, 10);
    let x_fmt = |v: &f64| tick_label(*v, x1 - x0, x_ticks);
    let y_fmt = |v: &f64| tick_label(*v, y1 - y0, y_ticks);
    chart
        .configure_mesh()
        .x_labels(x_ticks)
        .y_labels(y_ticks)
        .max_light_lines(4)
        .x_desc(&panel.x_label)
        .y_desc(&panel.y_label)
        .label_style((FONT, label_px))
        .axis_desc_style((FONT, label_px))
        .x_label_formatter(&x_fmt)
        .y_label_formatter(&y_fmt)
        .light_line_style(RGBColor(235, 235, 235))
        .bold_line_style(RGBColor(205, 205, 205))
        .draw()
        .map_err(|e| e.to_string())?;

    let plot_columns = plot_w.max(1) as usize;
    let legend = panel.series.len() > 1 || !panel.reference_lines.is_empty();
    let legend_line = (label_px * 1.4) as i32;

    for (i, series) in panel.series.iter().enumerate() {
        let colour = SERIES_COLOURS[i % SERIES_COLOURS.len()];
        let points = envelope(&series.points, (x0, x1), plot_columns);
        let drawn = chart
            .draw_series(LineSeries::new(points, colour.stroke_width(1)))
            .map_err(|e| e.to_string())?;
        if legend {
            drawn
                .label(series.label.as_str())
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + legend_line, y)], colour.stroke_width(3)));
        }
    }

    let mut ref_labels: Vec<&str> = Vec::new();
    for (label, y) in &panel.reference_lines {
        if !y.is_finite() {
            continue;
        }
        let (k, first) = match ref_labels.iter().position(|l| l == label) {
            Some(k) => (k, false),
            None => {
                ref_labels.push(label);
                (ref_labels.len() - 1, true)
            }
        };
        let style = REFERENCE_COLOURS[k % REFERENCE_COLOURS.len()].stroke_width(1);
        let dash = (label_px * 0.5).max(3.0) as u32;
        let drawn = chart
            .draw_series(DashedLineSeries::new([(x0, *y), (x1, *y)], dash, dash * 2 / 3, style))
            .map_err(|e| e.to_string())?;
        if first {
            drawn.label(label.as_str()).legend(move |(x, y)| {
                // A dashed swatch: two short strokes with a gap.
                let third = legend_line / 3;
                EmptyElement::at((x, y))
                    + PathElement::new(vec![(0, 0), (third, 0)], style.stroke_width(2))
                    + PathElement::new(vec![(2 * third, 0), (legend_line, 0)], style.stroke_width(2))
            });
        }
    }

    if legend {
        chart
            .configure_series_labels()
            .position(SeriesLabelPosition::UpperRight)
            .label_font((FONT, label_px * 0.9))
            .legend_area_size(legend_line + legend_line / 2)
            .background_style(WHITE.mix(0.85))
            .border_style(RGBColor(150, 150, 150))
            .draw()
            .map_err(|e| e.to_string())?;
    }
    Ok(())
}

/// The padded range of the finite values: 5 % of the span on each side; a
/// flat range is widened by 5 % of its magnitude (±0.5 around zero); no
/// values at all gives (0, 1).
///
/// The result is kept within ±[`AXIS_LIMIT`] so that its span stays finite:
/// plotters' tick placement never terminates on an infinite span.
fn axis_range(values: impl Iterator<Item = f64>) -> (f64, f64) {
    let (lo, hi) = values
        .filter(|v| v.is_finite())
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        return (0.0, 1.0);
    }
    let lo = lo.clamp(-AXIS_LIMIT, AXIS_LIMIT);
    let hi = hi.clamp(-AXIS_LIMIT, AXIS_LIMIT);
    let mid = lo / 2.0 + hi / 2.0;
    let half = hi / 2.0 - lo / 2.0;
    // A span too small for f64 to resolve around its midpoint counts as flat.
    let half = if half > mid.abs() * 1e-12 && half > f64::MIN_POSITIVE {
        // Half-span plus 5 % of the full span.
        half * 1.1
    } else if mid != 0.0 {
        mid.abs() * 0.05
    } else {
        0.5
    };
    ((mid - half).max(-AXIS_LIMIT), (mid + half).min(AXIS_LIMIT))
}

/// Axis ranges are clamped to ±this, so that a span is at most 0.8 × f64::MAX.
const AXIS_LIMIT: f64 = f64::MAX / 2.5;

/// A tick label with as many decimals as an axis of `span` with at most
/// `ticks` ticks calls for: plotters' default prints at most 5 decimals, so a
/// 1e-6 wide axis would read `0.0` at every tick.
pub(crate) fn tick_label(v: f64, span: f64, ticks: usize) -> String {
    // Snap accumulated rounding error (e.g. -1.2e-17) at zero.
    let v = if v.abs() < span.abs() * 1e-9 { 0.0 } else { v };
    let usable = span > 0.0 && span.is_finite();
    let magnitude = v.abs().max(span.abs());
    if usable && (1e-3..1e6).contains(&magnitude) {
        format!("{v:.*}", tick_decimals(span, ticks))
    } else if v == 0.0 {
        "0".to_owned()
    } else {
        let digits = if usable {
            // Significant digits needed to tell ticks ~span/ticks apart.
            (v.abs() / (span / ticks.max(1) as f64)).log10().ceil().clamp(1.0, 15.0) as usize
        } else {
            3
        };
        format!("{v:.digits$e}")
    }
}

/// Decimals that show every tick exactly. Plotters puts at most `ticks`
/// ticks on an axis, on multiples of a 1-2-5 step, so the step is at least
/// the smallest 1-2-5 number ≥ span/ticks, and needs no more decimals than
/// it.
fn tick_decimals(span: f64, ticks: usize) -> usize {
    let target = span / ticks.max(1) as f64;
    let k = target.log10().floor();
    let unit = 10f64.powf(k);
    let exponent = if [1.0, 2.0, 5.0].iter().any(|m| m * unit >= target * (1.0 - 1e-9)) {
        k
    } else {
        k + 1.0
    };
    (-exponent).clamp(0.0, 15.0) as usize
}

/// Reduces `points` to a min/max envelope over `columns` equal x buckets of
/// `x_range` (one per pixel column of the plot area): for each bucket, the
/// lowest and the highest y, in the order they occurred, both placed at the
/// bucket's centre x (one point when they are the same sample).
///
/// Placing both at the centre makes every column a vertical stroke from its
/// minimum to its maximum, so a band of chatter is drawn solid: with the
/// samples' own x, the strokes of neighbouring columns can round into the
/// same pixel and leave white gaps. The shift is at most half a column.
///
/// Non-finite points are dropped. The reduction applies only when the
/// finite points are in non-decreasing x order and there are more than two
/// per column; otherwise they are returned as they are (a phase portrait,
/// say, must keep its path).
fn envelope(points: &[(f64, f64)], x_range: (f64, f64), columns: usize) -> Vec<(f64, f64)> {
    let finite = || points.iter().copied().filter(|(x, y)| x.is_finite() && y.is_finite());
    let columns = columns.max(1);
    let count = finite().count();
    let sorted = {
        let mut prev = f64::NEG_INFINITY;
        finite().all(|(x, _)| {
            let ok = x >= prev;
            prev = x;
            ok
        })
    };
    if count <= 2 * columns || !sorted {
        return finite().collect();
    }

    let (x0, x1) = x_range;
    let width = (x1 - x0) / columns as f64;
    let bucket = |x: f64| (((x - x0) / width) as usize).min(columns - 1);
    let centre = |b: usize| x0 + (b as f64 + 0.5) * width;

    /// The running extremes of one bucket: (sample index, y) of each.
    struct Column {
        bucket: usize,
        min: (usize, f64),
        max: (usize, f64),
    }
    let mut out = Vec::with_capacity(2 * columns);
    let mut emit = |c: &Column| {
        let x = centre(c.bucket);
        let (first, second) = if c.min.0 <= c.max.0 {
            (c.min, c.max)
        } else {
            (c.max, c.min)
        };
        out.push((x, first.1));
        if second.0 != first.0 {
            out.push((x, second.1));
        }
    };
    let mut current: Option<Column> = None;
    for (i, (x, y)) in finite().enumerate() {
        let b = bucket(x);
        match current.as_mut() {
            Some(c) if c.bucket == b => {
                if y < c.min.1 {
                    c.min = (i, y);
                }
                if y > c.max.1 {
                    c.max = (i, y);
                }
            }
            _ => {
                if let Some(c) = &current {
                    emit(c);
                }
                current = Some(Column {
                    bucket: b,
                    min: (i, y),
                    max: (i, y),
                });
            }
        }
    }
    if let Some(c) = &current {
        emit(c);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A square wave switching between -1 and +1 every `half_period`
    /// samples, one sample per `dt`.
    fn square(n: usize, half_period: usize, dt: f64) -> Vec<(f64, f64)> {
        (0..n)
            .map(|i| {
                let y = if (i / half_period).is_multiple_of(2) { 1.0 } else { -1.0 };
                (i as f64 * dt, y)
            })
            .collect()
    }

    fn bucket_of(x: f64, (x0, x1): (f64, f64), columns: usize) -> usize {
        (((x - x0) / (x1 - x0) * columns as f64) as usize).min(columns - 1)
    }

    #[test]
    fn envelope_of_square_wave_keeps_both_extremes_in_every_column() {
        // 250 000 samples at 10 kHz, switching at 500 Hz (10 samples per
        // level): 25 s of chatter into 700 columns, ~357 samples a column.
        let points = square(250_000, 10, 1e-4);
        let range = axis_range(points.iter().map(|p| p.0));
        let columns = 700;
        let env = envelope(&points, range, columns);

        assert!(env.len() <= 2 * columns, "{} points kept", env.len());
        let mut seen = vec![(false, false); columns];
        for &(x, y) in &env {
            let c = bucket_of(x, range, columns);
            if y == 1.0 {
                seen[c].0 = true;
            } else if y == -1.0 {
                seen[c].1 = true;
            } else {
                panic!("envelope invented the value {y}");
            }
        }
        // Every column that holds data must hold both levels.
        let mut columns_with_data = 0;
        for (c, &(hi, lo)) in seen.iter().enumerate() {
            let has_data = points.iter().any(|p| bucket_of(p.0, range, columns) == c);
            if has_data {
                columns_with_data += 1;
                assert!(hi && lo, "column {c}: max kept {hi}, min kept {lo}");
            }
        }
        // The data spans about 1/1.1 of the padded range.
        assert!(columns_with_data > columns * 9 / 10 - 2, "{columns_with_data}");
        // Time order is preserved.
        assert!(env.windows(2).all(|w| w[0].0 <= w[1].0));
    }

    #[test]
    fn envelope_keeps_a_single_spike() {
        let mut points: Vec<(f64, f64)> = (0..100_000).map(|i| (i as f64, 0.0)).collect();
        points[54_321].1 = 7.5;
        points[12_345].1 = -3.0;
        let range = (0.0, 100_000.0);
        let env = envelope(&points, range, 500);
        assert!(env.len() <= 1000);
        // Each spike survives, in its own column (placed at the centre).
        let at = |y: f64| -> Vec<usize> {
            env.iter()
                .filter(|p| p.1 == y)
                .map(|p| bucket_of(p.0, range, 500))
                .collect()
        };
        assert_eq!(at(7.5), [bucket_of(54_321.0, range, 500)]);
        assert_eq!(at(-3.0), [bucket_of(12_345.0, range, 500)]);
        // A flat column collapses to one point; the spike columns keep two.
        assert_eq!(env.len(), 502);
    }

    #[test]
    fn envelope_leaves_short_or_unsorted_series_alone_and_drops_non_finite() {
        let short = vec![(0.0, 1.0), (1.0, f64::NAN), (2.0, 3.0), (f64::INFINITY, 0.0)];
        assert_eq!(envelope(&short, (0.0, 2.0), 100), vec![(0.0, 1.0), (2.0, 3.0)]);
        // A circle traced 100 times: x goes back and forth.
        let circle: Vec<(f64, f64)> = (0..10_000)
            .map(|i| {
                let a = i as f64 * 0.0628;
                (a.cos(), a.sin())
            })
            .collect();
        assert_eq!(envelope(&circle, (-1.0, 1.0), 50), circle);
    }

    #[test]
    fn axis_ranges_are_padded_and_never_empty() {
        let (lo, hi) = axis_range([0.0, 10.0].into_iter());
        assert!((lo + 0.5).abs() < 1e-12 && (hi - 10.5).abs() < 1e-12, "{lo} {hi}");
        let (lo, hi) = axis_range([2.0, 2.0, f64::NAN].into_iter());
        assert!(lo < 2.0 && hi > 2.0, "flat: {lo} {hi}");
        let (lo, hi) = axis_range([0.0; 3].into_iter());
        assert!(lo < 0.0 && hi > 0.0, "flat zero: {lo} {hi}");
        let (lo, hi) = axis_range([f64::NAN, f64::INFINITY].into_iter());
        assert_eq!((lo, hi), (0.0, 1.0));
        let (lo, hi) = axis_range([-f64::MAX, f64::MAX].into_iter());
        assert!(lo.is_finite() && hi.is_finite() && lo < hi);
        let (lo, hi) = axis_range([1e6, 1e6 + 1e-9].into_iter());
        assert!(lo < 1e6 && hi > 1e6 + 1e-9 && hi - lo > 0.0);
    }

    #[test]
    fn tick_labels_resolve_small_spans() {
        assert_eq!(tick_label(0.15, 0.3, 10), "0.15");
        assert_eq!(tick_label(-1.2e-17, 0.3, 10), "0.00");
        assert_eq!(tick_label(5.0, 20.0, 10), "5");
        assert_eq!(tick_label(2.5, 5.0, 10), "2.5");
        assert_eq!(tick_label(-0.13, 0.29, 10), "-0.13");
        // Fewer ticks, coarser steps, fewer decimals.
        assert_eq!(tick_label(0.5, 1.0, 2), "0.5");
        assert_eq!(tick_label(10.0, 20.0, 3), "10");
        assert_ne!(tick_label(1.0e-6, 5e-6, 10), tick_label(2.0e-6, 5e-6, 10));
        assert_ne!(tick_label(1.0e7, 1e6, 10), tick_label(1.1e7, 1e6, 10));
    }

    // --- rendering -----------------------------------------------------

    /// Where a rendering test writes its figure: `TWIP_MONITOR_PLOT_DIR` if
    /// set (to look at the figures), else the test's temporary directory.
    fn out_dir(tmp: &tempfile::TempDir) -> PathBuf {
        std::env::var_os("TWIP_MONITOR_PLOT_DIR").map_or_else(|| tmp.path().to_path_buf(), PathBuf::from)
    }

    const PNG_SIGNATURE: [u8; 8] = [0x89, b'P', b'N', b'G', b'\r', b'\n', 0x1a, b'\n'];

    /// Width and height from the IHDR chunk, which must come first.
    fn png_size(bytes: &[u8]) -> (u32, u32) {
        assert!(bytes.len() > 33, "too short for a PNG");
        assert_eq!(bytes[..8], PNG_SIGNATURE, "not a PNG signature");
        assert_eq!(&bytes[12..16], b"IHDR", "first chunk is not IHDR");
        let w = u32::from_be_bytes(bytes[16..20].try_into().unwrap());
        let h = u32::from_be_bytes(bytes[20..24].try_into().unwrap());
        (w, h)
    }

    /// Decodes an RGB(A) PNG into (width, height, rgb pixels).
    fn decode(path: &Path) -> (u32, u32, Vec<[u8; 3]>) {
        let decoder = png::Decoder::new(std::fs::File::open(path).unwrap());
        let mut reader = decoder.read_info().unwrap();
        let mut buf = vec![0; reader.output_buffer_size()];
        let info = reader.next_frame(&mut buf).unwrap();
        let channels = match info.color_type {
            png::ColorType::Rgb => 3,
            png::ColorType::Rgba => 4,
            other => panic!("unexpected colour type {other:?}"),
        };
        let px = buf[..info.buffer_size()]
            .chunks_exact(channels)
            .map(|c| [c[0], c[1], c[2]])
            .collect();
        (info.width, info.height, px)
    }

    fn demo_panels(n: usize) -> Vec<Panel> {
        let t: Vec<f64> = (0..n).map(|i| i as f64 * 1e-4).collect();
        vec![
            Panel::new("Tilt angle", "t [s]", "theta [rad]")
                .with_series(Series::new(
                    "theta",
                    t.iter().map(|&t| (t, 0.1 * (-t).exp() * (6.0 * t).cos())),
                ))
                .with_reference("±0.13 rad bound", 0.13)
                .with_reference("±0.13 rad bound", -0.13),
            Panel::new("Control input (chattering)", "t [s]", "u [N m]").with_series(Series::new(
                "u",
                square(n, 10, 1e-4).into_iter().map(|(t, s)| (t, 0.5 * s + (-t).exp())),
            )),
            Panel::new("Sliding variable", "t [s]", "s [-]")
                .with_series(Series::new("s", t.iter().map(|&t| (t, 1e-6 * (50.0 * t).sin()))))
                .with_series(Series::new("s_ref", t.iter().map(|&t| (t, 0.0)))),
            Panel::new("Flat with gaps", "t [s]", "v [m/s]").with_series(Series::new(
                "v",
                t.iter()
                    .enumerate()
                    .map(|(i, &t)| (t, if i % 1000 == 7 { f64::NAN } else { 2.0 })),
            )),
        ]
    }

    #[test]
    fn renders_a_multi_panel_png() {
        let dir = tempfile::tempdir().unwrap();
        let path = out_dir(&dir).join("multi_panel.png");
        let panels = demo_panels(20_000);
        // 4 panels in 3 columns: 2 rows, the last two cells empty.
        render_png(&path, &panels, 3, (400, 300)).unwrap();

        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(png_size(&bytes), (3 * 400, 2 * 300));

        let (w, h, px) = decode(&path);
        assert_eq!((w, h), (1200, 600));
        let at = |x: u32, y: u32| px[(y * w + x) as usize];
        let white = [255, 255, 255];
        let non_white = |x0: u32, x1: u32, y0: u32, y1: u32| {
            (y0..y1)
                .flat_map(|y| (x0..x1).map(move |x| (x, y)))
                .filter(|&(x, y)| at(x, y) != white)
                .count()
        };
        // Every drawn panel's middle (the plot area) has ink in it.
        for (cx, cy) in [(0, 0), (1, 0), (2, 0), (0, 1)] {
            let n = non_white(cx * 400 + 120, cx * 400 + 360, cy * 300 + 80, cy * 300 + 220);
            assert!(n > 100, "panel ({cx},{cy}) plot area nearly blank: {n}");
        }
        // The unused cells are blank.
        assert_eq!(non_white(400, 1200, 300, 600), 0);

        // The chattering control input (panel 2) is drawn as a solid band:
        // in its middle column the series colour spans many rows.
        let RGBColor(r, g, b) = SERIES_COLOURS[0];
        let blue = [r, g, b];
        let blue_in_column = |x: u32| (0..300).filter(|&y| at(x, y) == blue).count();
        let band: Vec<u32> = (400..800).filter(|&x| blue_in_column(x) > 0).collect();
        let (first, last) = (band[0], band[band.len() - 1]);
        assert!(last - first > 250, "band only {first}..{last}");
        // ... with no gaps: every pixel column across it is a tall stroke.
        for x in first..=last {
            let n = blue_in_column(x);
            assert!(n > 30, "column {x} of the chatter band has {n} px");
        }
        // The title font was found and drawn: ink above the plot area.
        assert!(non_white(10, 390, 0, 30) > 50, "no title drawn");
    }

    #[test]
    fn png_is_not_blank_by_size() {
        // Without decoding: a blank white image of the same size compresses
        // to a few kB; a drawn figure cannot.
        let dir = tempfile::tempdir().unwrap();
        let blank = dir.path().join("blank.png");
        {
            let root = BitMapBackend::new(&blank, (800, 600)).into_drawing_area();
            root.fill(&WHITE).unwrap();
            root.present().unwrap();
        }
        let path = dir.path().join("fig.png");
        render_png(&path, &demo_panels(5_000), 2, (400, 300)).unwrap();
        let blank_len = std::fs::metadata(&blank).unwrap().len();
        let fig_len = std::fs::metadata(&path).unwrap().len();
        assert_eq!(png_size(&std::fs::read(&path).unwrap()), (800, 600));
        assert!(fig_len > 4 * blank_len, "{fig_len} vs blank {blank_len}");
    }

    #[test]
    fn legend_only_when_needed() {
        // One series, no reference: no legend box. Compare against the same
        // panel with a second, one-point series, which adds a legend.
        let dir = tempfile::tempdir().unwrap();
        let s = Series::new("x", (0..100).map(|i| (f64::from(i), f64::from(i))));
        let plain = Panel::new("p", "t", "x").with_series(s.clone());
        let with_legend = Panel::new("p", "t", "x")
            .with_series(s)
            .with_series(Series::new("y", [(0.0, 0.0)]));
        let a = dir.path().join("a.png");
        let b = dir.path().join("b.png");
        render_png(&a, &[plain], 1, (400, 300)).unwrap();
        render_png(&b, &[with_legend], 1, (400, 300)).unwrap();
        let (w, _, pa) = decode(&a);
        let (_, _, pb) = decode(&b);
        // The legend sits in the upper right of the plot area.
        let differs = (40..120)
            .flat_map(|y| (250..390).map(move |x| (y * w + x) as usize))
            .filter(|&i| pa[i] != pb[i])
            .count();
        assert!(differs > 100, "no legend drawn: {differs} px differ");
    }

    #[test]
    fn bad_arguments_are_errors_naming_the_file() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("fig.png");
        let p = [Panel::new("a", "x", "y")];
        let e = render_png(&path, &[], 1, (400, 300)).unwrap_err();
        assert!(matches!(e, PlotError::NoPanels { .. }));
        assert!(e.to_string().contains("fig.png"), "{e}");
        assert!(matches!(
            render_png(&path, &p, 0, (400, 300)),
            Err(PlotError::ZeroColumns { .. })
        ));
        assert!(matches!(
            render_png(&path, &p, 1, (10, 300)),
            Err(PlotError::PanelTooSmall { .. })
        ));
        assert!(matches!(
            render_png(&path, &p, 100, (400, 300)),
            Err(PlotError::FigureTooLarge { .. })
        ));
        assert!(matches!(
            render_png(&path, &p, usize::MAX, (u32::MAX, u32::MAX)),
            Err(PlotError::FigureTooLarge { .. })
        ));
        assert!(!path.exists());

        let missing = dir.path().join("no-such-dir").join("fig.png");
        let e = render_png(&missing, &p, 1, (400, 300)).unwrap_err();
        assert!(matches!(e, PlotError::Save { .. }), "{e:?}");
        assert!(e.to_string().contains("no-such-dir"), "{e}");
    }

    #[test]
    fn odd_panels_render() {
        // Empty panel, reference-only panel, all-NaN series, the smallest
        // panel size, extreme magnitudes: drawn, not panicking or hanging.
        let dir = tempfile::tempdir().unwrap();
        let path = out_dir(&dir).join("odd_panels.png");
        let panels = [
            Panel::new("empty", "x", "y"),
            Panel::new("reference only", "x", "y").with_reference("limit", 3.0),
            Panel::new("nan", "x", "y").with_series(Series::new("n", [(f64::NAN, 1.0)])),
            Panel::new("huge", "x", "y").with_series(Series::new("h", [(0.0, -f64::MAX), (1.0, f64::MAX)])),
            Panel::new("tiny", "x", "y").with_series(Series::new("t", [(0.0, 1e-300), (1e-300, 2e-300)])),
        ];
        let (w, h) = MIN_PANEL_SIZE_PX;
        render_png(&path, &panels, 2, (w, h)).unwrap();
        assert_eq!(png_size(&std::fs::read(&path).unwrap()), (2 * w, 3 * h));
    }
}

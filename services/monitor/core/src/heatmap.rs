//! PNG heatmaps of a metric over a two-parameter grid, with a region boundary drawn.
//!
//! A [`Heatmap`] is a grid of cells, one per (x, y) point of a sweep, coloured by a value on a
//! perceptual colour scale (viridis, readable in grey), with a colour bar beside it. Cells can be
//! marked (in a sweep: the pendulum fell); marked cells are drawn grey and left out of the colour
//! scale, and the boundary between marked and unmarked cells is drawn as a thick black line, so
//! the edge of the stable region reads at a glance. [`render_heatmap`] writes it in the style of
//! [`crate::render_png`] (same font, tick labels and error type).

use std::path::Path;

use plotters::prelude::*;

use crate::plot::{FONT, PlotError, tick_label};

/// A metric over a grid: `values[j * x.len() + i]` belongs to (x[i], y[j]).
#[derive(Debug, Clone, PartialEq, Default)]
pub struct Heatmap {
    /// Caption above the map.
    pub title: String,
    /// Description of the x axis.
    pub x_label: String,
    /// Description of the y axis.
    pub y_label: String,
    /// Description of the colour scale.
    pub value_label: String,
    /// The x grid, increasing.
    pub x: Vec<f64>,
    /// The y grid, increasing.
    pub y: Vec<f64>,
    /// One value per cell, row by row (y outer, x inner); non-finite cells are drawn grey.
    pub values: Vec<f64>,
    /// One flag per cell, same order; marked cells are grey and bounded by a black line.
    pub marked: Vec<bool>,
    /// Legend text for the marked cells, e.g. "fell".
    pub marked_label: String,
}

/// Grey of marked and non-finite cells.
const MARKED_GREY: RGBColor = RGBColor(200, 200, 200);

/// Viridis at 9 stops (matplotlib's), interpolated linearly between them.
const VIRIDIS: [(u8, u8, u8); 9] = [
    (68, 1, 84),
    (71, 44, 122),
    (59, 81, 139),
    (44, 113, 142),
    (33, 144, 141),
    (39, 173, 129),
    (92, 200, 99),
    (170, 220, 50),
    (253, 231, 37),
];

/// The colour of `f` in [0, 1] on the viridis scale.
fn viridis(f: f64) -> RGBColor {
    let f = if f.is_finite() { f.clamp(0.0, 1.0) } else { 0.0 };
    let pos = f * (VIRIDIS.len() - 1) as f64;
    let i = (pos.floor() as usize).min(VIRIDIS.len() - 2);
    let w = pos - i as f64;
    let mix = |a: u8, b: u8| (f64::from(a) + w * (f64::from(b) - f64::from(a))).round() as u8;
    let (a, b) = (VIRIDIS[i], VIRIDIS[i + 1]);
    RGBColor(mix(a.0, b.0), mix(a.1, b.1), mix(a.2, b.2))
}

/// Cell edges of a grid: midpoints between neighbours, half a spacing beyond the ends.
fn edges(grid: &[f64]) -> Vec<f64> {
    match grid {
        [] => vec![0.0, 1.0],
        [only] => vec![only - 0.5, only + 0.5],
        _ => {
            let n = grid.len();
            let mut e = Vec::with_capacity(n + 1);
            e.push(grid[0] - 0.5 * (grid[1] - grid[0]));
            e.extend(grid.windows(2).map(|w| 0.5 * (w[0] + w[1])));
            e.push(grid[n - 1] + 0.5 * (grid[n - 1] - grid[n - 2]));
            e
        }
    }
}

/// The map's shape and the figure's size, before anything is drawn.
fn check(
    path: &Path,
    map: &Heatmap,
    size_px: (u32, u32),
    draw_err: &dyn Fn(String) -> PlotError,
) -> Result<(), PlotError> {
    let (w, h) = size_px;
    let cells = map.x.len() * map.y.len();
    if !crate::plot::font_registered() {
        return Err(draw_err("the embedded DejaVu Sans font did not parse".into()));
    }
    if cells == 0 {
        return Err(PlotError::NoPanels {
            path: path.to_path_buf(),
        });
    }
    if map.values.len() != cells || map.marked.len() != cells {
        return Err(draw_err(format!(
            "{} x {} grid needs {cells} values and marks, got {} and {}",
            map.x.len(),
            map.y.len(),
            map.values.len(),
            map.marked.len()
        )));
    }
    if w < 2 * crate::MIN_PANEL_SIZE_PX.0 || h < crate::MIN_PANEL_SIZE_PX.1 {
        return Err(PlotError::PanelTooSmall {
            path: path.to_path_buf(),
            width: w,
            height: h,
        });
    }
    if w > crate::MAX_FIGURE_SIDE_PX || h > crate::MAX_FIGURE_SIDE_PX {
        return Err(PlotError::FigureTooLarge {
            path: path.to_path_buf(),
            width: u64::from(w),
            height: u64::from(h),
        });
    }
    Ok(())
}

/// The colour scale's range: the shown (unmarked, finite) values', widened when they are one.
fn value_range(map: &Heatmap) -> (f64, f64) {
    let cells = map.x.len() * map.y.len();
    let shown = |k: usize| !map.marked[k] && map.values[k].is_finite();
    let (lo, hi) = (0..cells)
        .filter(|&k| shown(k))
        .map(|k| map.values[k])
        .fold((f64::INFINITY, f64::NEG_INFINITY), |(lo, hi), v| (lo.min(v), hi.max(v)));
    if lo > hi {
        (0.0, 1.0)
    } else if hi > lo {
        (lo, hi)
    } else {
        (lo - 0.5, hi + 0.5)
    }
}

/// The boundary: every cell edge with a marked cell on one side and not on the other.
fn boundary_segments(map: &Heatmap, xe: &[f64], ye: &[f64]) -> Vec<[(f64, f64); 2]> {
    let nx = map.x.len();
    let marked = |i: usize, j: usize| map.marked[j * nx + i];
    let mut segments = Vec::new();
    for j in 0..map.y.len() {
        for i in 0..nx {
            if i + 1 < nx && marked(i, j) != marked(i + 1, j) {
                segments.push([(xe[i + 1], ye[j]), (xe[i + 1], ye[j + 1])]);
            }
            if j + 1 < map.y.len() && marked(i, j) != marked(i, j + 1) {
                segments.push([(xe[i], ye[j + 1]), (xe[i + 1], ye[j + 1])]);
            }
        }
    }
    segments
}

/// Renders `map` into a PNG of `size_px` = (width, height) at `path`.
pub fn render_heatmap(path: &Path, map: &Heatmap, size_px: (u32, u32)) -> Result<(), PlotError> {
    let (w, h) = size_px;
    let cells = map.x.len() * map.y.len();
    let draw_err = |message: String| PlotError::Draw {
        path: path.to_path_buf(),
        panel: map.title.clone(),
        message,
    };
    check(path, map, size_px, &draw_err)?;
    let shown = |k: usize| !map.marked[k] && map.values[k].is_finite();
    let (lo, hi) = value_range(map);

    let mut rgb = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut rgb, (w, h)).into_drawing_area();
        root.fill(&WHITE).map_err(|e| draw_err(e.to_string()))?;
        let bar_px = (w / 7).clamp(90, 160);
        let (main, bar) = root.split_horizontally(w - bar_px);
        let scale = f64::from(w.min(h * 2)) / 800.0;
        let px = |base: f64, lo: f64, hi: f64| (base * scale).clamp(lo, hi);
        let (caption_px, label_px) = (px(28.0, 12.0, 30.0), px(19.0, 10.0, 20.0));

        let (xe, ye) = (edges(&map.x), edges(&map.y));
        let (x0, x1) = (xe[0], xe[xe.len() - 1]);
        let (y0, y1) = (ye[0], ye[ye.len() - 1]);
        let mut chart = ChartBuilder::on(&main)
            .caption(&map.title, (FONT, caption_px))
            .margin(px(12.0, 4.0, 16.0) as u32)
            .x_label_area_size((label_px * 2.8) as u32)
            .y_label_area_size((label_px * 5.0) as u32)
            .build_cartesian_2d(x0..x1, y0..y1)
            .map_err(|e| draw_err(e.to_string()))?;
        // Plotters may place up to twice the ticks asked for: decimals for that many.
        let x_fmt = |v: &f64| tick_label(*v, x1 - x0, 16);
        let y_fmt = |v: &f64| tick_label(*v, y1 - y0, 16);
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(8)
            .y_labels(8)
            .x_desc(&map.x_label)
            .y_desc(&map.y_label)
            .label_style((FONT, label_px))
            .axis_desc_style((FONT, label_px))
            .x_label_formatter(&x_fmt)
            .y_label_formatter(&y_fmt)
            .draw()
            .map_err(|e| draw_err(e.to_string()))?;

        let nx = map.x.len();
        let colour = |k: usize| {
            if shown(k) {
                viridis((map.values[k] - lo) / (hi - lo))
            } else {
                MARKED_GREY
            }
        };
        chart
            .draw_series((0..cells).map(|k| {
                let (i, j) = (k % nx, k / nx);
                Rectangle::new([(xe[i], ye[j]), (xe[i + 1], ye[j + 1])], colour(k).filled())
            }))
            .map_err(|e| draw_err(e.to_string()))?;

        let segments = boundary_segments(map, &xe, &ye);
        let line = BLACK.stroke_width(3);
        let drawn = chart
            .draw_series(segments.into_iter().map(|s| PathElement::new(s.to_vec(), line)))
            .map_err(|e| draw_err(e.to_string()))?;
        if map.marked.iter().any(|&m| m) {
            let legend_line = (label_px * 1.4) as i32;
            drawn
                .label(format!("boundary of: {}", map.marked_label))
                .legend(move |(x, y)| PathElement::new(vec![(x, y), (x + legend_line, y)], line));
            chart
                .draw_series(std::iter::once(Rectangle::new(
                    [(x0, y0), (x0, y0)],
                    MARKED_GREY.filled(),
                )))
                .map_err(|e| draw_err(e.to_string()))?
                .label(format!("{} (grey)", map.marked_label))
                .legend(move |(x, y)| {
                    Rectangle::new(
                        [(x, y - legend_line / 3), (x + legend_line, y + legend_line / 3)],
                        MARKED_GREY.filled(),
                    )
                });
            chart
                .configure_series_labels()
                .position(SeriesLabelPosition::UpperRight)
                .label_font((FONT, label_px * 0.9))
                .background_style(WHITE.mix(0.85))
                .border_style(RGBColor(150, 150, 150))
                .draw()
                .map_err(|e| draw_err(e.to_string()))?;
        }

        // The colour bar.
        let mut bar_chart = ChartBuilder::on(&bar)
            .caption(&map.value_label, (FONT, label_px))
            .margin(px(12.0, 4.0, 16.0) as u32)
            .margin_top(caption_px as u32 + 8)
            .y_label_area_size((label_px * 4.0) as u32)
            .x_label_area_size((label_px * 2.8) as u32)
            .build_cartesian_2d(0.0..1.0, lo..hi)
            .map_err(|e| draw_err(e.to_string()))?;
        let v_fmt = |v: &f64| tick_label(*v, hi - lo, 16);
        bar_chart
            .configure_mesh()
            .disable_mesh()
            .disable_x_axis()
            .y_labels(8)
            .label_style((FONT, label_px * 0.9))
            .y_label_formatter(&v_fmt)
            .draw()
            .map_err(|e| draw_err(e.to_string()))?;
        let steps = 64;
        bar_chart
            .draw_series((0..steps).map(|s| {
                let (a, b) = (f64::from(s) / f64::from(steps), f64::from(s + 1) / f64::from(steps));
                let colour = viridis(0.5 * (a + b));
                Rectangle::new([(0.0, lo + a * (hi - lo)), (1.0, lo + b * (hi - lo))], colour.filled())
            }))
            .map_err(|e| draw_err(e.to_string()))?;
        root.present().map_err(|e| draw_err(e.to_string()))?;
    }
    image::save_buffer_with_format(path, &rgb, w, h, image::ColorType::Rgb8, image::ImageFormat::Png).map_err(|e| {
        PlotError::Save {
            path: path.to_path_buf(),
            message: e.to_string(),
        }
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn edges_bracket_every_grid_point() {
        assert_eq!(edges(&[0.0, 1.0, 3.0]), vec![-0.5, 0.5, 2.0, 4.0]);
        assert_eq!(edges(&[2.0]), vec![1.5, 2.5]);
    }

    #[test]
    fn viridis_runs_dark_to_light() {
        let luma = |c: RGBColor| 0.3 * f64::from(c.0) + 0.59 * f64::from(c.1) + 0.11 * f64::from(c.2);
        let (lo, mid, hi) = (viridis(0.0), viridis(0.5), viridis(1.0));
        assert_eq!((lo.0, lo.1, lo.2), VIRIDIS[0]);
        assert_eq!((hi.0, hi.1, hi.2), VIRIDIS[8]);
        assert!(luma(lo) < luma(mid) && luma(mid) < luma(hi));
    }

    #[test]
    fn renders_a_grid_with_a_boundary_and_rejects_a_short_one() {
        let dir = match tempfile::tempdir() {
            Ok(d) => d,
            Err(e) => panic!("{e}"),
        };
        let (x, y) = (vec![0.0, 0.1, 0.2, 0.3], vec![1.0, 2.0, 3.0]);
        let values: Vec<f64> = (0..12).map(f64::from).collect();
        let marked: Vec<bool> = (0..12).map(|k| k % 4 == 3).collect();
        let mut map = Heatmap {
            title: "J".into(),
            x_label: "τ [s]".into(),
            y_label: "M [kg]".into(),
            value_label: "J".into(),
            x,
            y,
            values,
            marked,
            marked_label: "fell".into(),
        };
        let png = dir.path().join("map.png");
        if let Err(e) = render_heatmap(&png, &map, (640, 400)) {
            panic!("{e}");
        }
        assert!(png.exists());
        map.values.pop();
        let error = render_heatmap(&dir.path().join("bad.png"), &map, (640, 400));
        assert!(matches!(error, Err(PlotError::Draw { .. })), "{error:?}");
    }
}

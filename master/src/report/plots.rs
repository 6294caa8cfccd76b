//! The report's figures, drawn with plotters into PNG and SVG.
//!
//! - [`coverage_figure`]: coverage (%) against cumulative evaluations, median line and
//!   25–75% band across seeds, one line per algorithm (the paper's Figure 3, top row), and
//!   below it the mixing ratio (share of children mutated in parameter space) of the latent
//!   methods (bottom row). Without latent methods the lower panel is left out and the
//!   figure is [`COVERAGE_SIZE_SINGLE`] instead of [`COVERAGE_SIZE`].
//! - [`heatmap_figure`]: one panel per algorithm (one seed each) of the archive projected on
//!   two grid axes; colour = number of filled cells along the collapsed axes, empty cells
//!   light grey, shared colour scale with a colour bar (the paper's Figure 4).
//! - [`refit_cost_figure`]: every timed refit's milliseconds per epoch against its training
//!   rows, one colour per algorithm, and the Theil–Sen line through them.
//!
//! Text is drawn with DejaVu Sans from the `dejavu` crate through plotters' pure-Rust
//! `ab_glyph` path (no fontconfig); colours are the Okabe–Ito palette, and the heatmap
//! scale is viridis (both colour-blind safe).

use std::path::Path;
use std::sync::OnceLock;

use plotters::coord::Shift;
use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use plotters::style::colors::colormaps::ViridisRGB;
use poms_envs::DescriptorAxis;

use super::ReportError;
use super::refit_cost::{CostLine, CostPoint};
use super::stats::BandPoint;

/// Pixel size of the coverage figure with the mixing-ratio panel.
pub const COVERAGE_SIZE: (u32, u32) = (960, 820);
/// Pixel size of the coverage figure without latent methods.
pub const COVERAGE_SIZE_SINGLE: (u32, u32) = (960, 540);
/// Pixel size of the refit-cost figure.
pub const REFIT_COST_SIZE: (u32, u32) = (860, 560);
/// Pixel size of one heatmap panel (the figure adds a colour bar column).
pub const HEATMAP_PANEL: (u32, u32) = (380, 400);
/// Width of the heatmap figure's colour-bar column.
pub const COLOUR_BAR_WIDTH: u32 = 120;
/// Heatmap panels per row.
pub const HEATMAP_COLUMNS: usize = 3;

const FONT: &str = "sans-serif";
const EMPTY_CELL: RGBColor = RGBColor(0xe4, 0xe4, 0xe4);

/// Okabe–Ito palette without yellow (too pale on white): black, orange, sky blue, bluish
/// green, blue, vermillion, reddish purple, then grey.
pub const PALETTE: [RGBColor; 8] = [
    RGBColor(0x00, 0x00, 0x00),
    RGBColor(0xE6, 0x9F, 0x00),
    RGBColor(0x56, 0xB4, 0xE9),
    RGBColor(0x00, 0x9E, 0x73),
    RGBColor(0x00, 0x72, 0xB2),
    RGBColor(0xD5, 0x5E, 0x00),
    RGBColor(0xCC, 0x79, 0xA7),
    RGBColor(0x99, 0x99, 0x99),
];

/// Colours for names outside the paper's eight (variants such as `poms [authors]`): Paul
/// Tol's muted scheme, distinct from every [`PALETTE`] colour.
pub const EXTRA_PALETTE: [RGBColor; 8] = [
    RGBColor(0xCC, 0x66, 0x77),
    RGBColor(0x33, 0x22, 0x88),
    RGBColor(0x44, 0xAA, 0x99),
    RGBColor(0x99, 0x99, 0x33),
    RGBColor(0x88, 0x22, 0x55),
    RGBColor(0x88, 0xCC, 0xEE),
    RGBColor(0xAA, 0x44, 0x99),
    RGBColor(0xDD, 0xCC, 0x77),
];

/// The colour of `algo`: the paper's methods keep one colour across every figure; other
/// names take [`EXTRA_PALETTE`] in order of `index` (their position in the figure's list).
pub fn colour_of(algo: &str, index: usize) -> RGBColor {
    const PREFERRED: [&str; 8] = [
        "poms",
        "mape-iso",
        "poms-pca",
        "mape-isolinedd",
        "dde",
        "poms-no-jacobian",
        "ps-uniform",
        "ps-glorot",
    ];
    match PREFERRED.iter().position(|p| *p == algo) {
        Some(i) => PALETTE[i],
        None => EXTRA_PALETTE[index % EXTRA_PALETTE.len()],
    }
}

/// Registers the embedded font once per process.
pub fn register_font() -> Result<(), ReportError> {
    static LOADED: OnceLock<bool> = OnceLock::new();
    let loaded = *LOADED.get_or_init(|| {
        plotters::style::register_font(FONT, FontStyle::Normal, dejavu::sans::regular()).is_ok()
    });
    if !loaded {
        return Err(ReportError::Plot(
            "the embedded DejaVu Sans font does not load".into(),
        ));
    }
    Ok(())
}

/// One algorithm's aggregated curves.
#[derive(Debug, Clone)]
pub struct AlgoCurves {
    /// Algorithm name (legend).
    pub algo: String,
    /// Number of seeds (legend).
    pub seeds: usize,
    /// Coverage in percent.
    pub coverage: Vec<BandPoint>,
    /// Parameter-space share in `[0, 1]`; empty for methods that are not latent.
    pub mixing: Vec<BandPoint>,
    /// Whether the method is latent (gets a mixing-ratio line).
    pub latent: bool,
}

/// What one heatmap panel shows.
#[derive(Debug, Clone)]
pub struct HeatmapPanel {
    /// Panel title (algorithm and seed).
    pub title: String,
    /// Counts per projected cell, `counts[x][y]`.
    pub counts: Vec<Vec<u32>>,
}

fn plot_err<E: std::error::Error + Send + Sync>(e: DrawingAreaErrorKind<E>) -> ReportError {
    ReportError::Plot(e.to_string())
}

/// Draws one figure twice, `draw(area, args...)` on a `stem.png` and a `stem.svg` of `size`
/// (a macro: the two backends are different types).
macro_rules! png_and_svg {
    ($stem:expr, $size:expr, $draw:ident($($arg:expr),* $(,)?)) => {{
        let png = $stem.with_extension("png");
        $draw(BitMapBackend::new(&png, $size).into_drawing_area(), $($arg),*).map_err(plot_err)?;
        let svg = $stem.with_extension("svg");
        $draw(SVGBackend::new(&svg, $size).into_drawing_area(), $($arg),*).map_err(plot_err)
    }};
}

/// Writes the coverage figure to `stem.png` and `stem.svg`.
pub fn coverage_figure(stem: &Path, title: &str, curves: &[AlgoCurves]) -> Result<(), ReportError> {
    register_font()?;
    let size = if curves.iter().any(|c| c.latent && !c.mixing.is_empty()) {
        COVERAGE_SIZE
    } else {
        COVERAGE_SIZE_SINGLE
    };
    png_and_svg!(stem, size, draw_coverage(title, curves))
}

/// Writes the heatmap figure to `stem.png` and `stem.svg`.
pub fn heatmap_figure(
    stem: &Path,
    title: &str,
    axes: (&DescriptorAxis, &DescriptorAxis),
    panels: &[HeatmapPanel],
) -> Result<(), ReportError> {
    register_font()?;
    let size = heatmap_size(panels.len());
    png_and_svg!(stem, size, draw_heatmaps(title, axes, panels))
}

/// Writes the refit-cost figure to `stem.png` and `stem.svg`: `points` coloured by
/// algorithm in the order of `algos`, and `line` when there is one.
pub fn refit_cost_figure(
    stem: &Path,
    title: &str,
    algos: &[String],
    points: &[CostPoint],
    line: Option<&CostLine>,
) -> Result<(), ReportError> {
    register_font()?;
    png_and_svg!(
        stem,
        REFIT_COST_SIZE,
        draw_refit_cost(title, algos, points, line)
    )
}

/// Pixel size of a heatmap figure with `panels` panels.
pub fn heatmap_size(panels: usize) -> (u32, u32) {
    let columns = panels.clamp(1, HEATMAP_COLUMNS);
    let rows = panels.max(1).div_ceil(HEATMAP_COLUMNS);
    (
        HEATMAP_PANEL.0 * columns as u32 + COLOUR_BAR_WIDTH,
        HEATMAP_PANEL.1 * rows as u32 + 50,
    )
}

/// `12k`, `1.5M`: compact evaluation counts for tick labels.
pub fn compact(x: f64) -> String {
    let trim = |s: String| {
        if s.contains('.') {
            s.trim_end_matches('0').trim_end_matches('.').to_owned()
        } else {
            s
        }
    };
    let a = x.abs();
    if a >= 1e6 {
        format!("{}M", trim(format!("{:.2}", x / 1e6)))
    } else if a >= 1e3 {
        format!("{}k", trim(format!("{:.1}", x / 1e3)))
    } else {
        trim(format!("{x:.0}"))
    }
}

type DrawResult<DB> = Result<(), DrawingAreaErrorKind<<DB as DrawingBackend>::ErrorType>>;

fn draw_coverage<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    curves: &[AlgoCurves],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let inner = root.titled(title, (FONT, 26))?;
    let x_max = curves
        .iter()
        .flat_map(|c| c.coverage.iter().map(|p| p.x))
        .fold(1.0f64, f64::max);
    let y_max = curves
        .iter()
        .flat_map(|c| c.coverage.iter().map(|p| p.y.q75))
        .fold(1.0f64, f64::max);
    let y_max = (y_max * 1.08).clamp(1.0, 100.0);
    let latent: Vec<(usize, &AlgoCurves)> = curves
        .iter()
        .enumerate()
        .filter(|(_, c)| c.latent && !c.mixing.is_empty())
        .collect();
    let (top, bottom) = if latent.is_empty() {
        (inner, None)
    } else {
        let (top, bottom) = inner.split_vertically(inner.dim_in_pixel().1 * 62 / 100);
        (top, Some(bottom))
    };

    let mut chart = xy_chart(&top, x_max, y_max, None)?;
    line_mesh(&mut chart)
        .x_desc("evaluations (cumulative)")
        .y_desc("coverage (%)")
        .x_label_formatter(&|x| compact(*x))
        .y_label_formatter(&|y| format!("{y:.0}"))
        .draw()?;
    for (index, c) in curves.iter().enumerate() {
        let colour = colour_of(&c.algo, index);
        draw_band(&mut chart, &c.coverage, colour)?;
        chart
            .draw_series(LineSeries::new(
                c.coverage.iter().map(|p| (p.x, p.y.median)),
                colour.stroke_width(3),
            ))?
            .label(format!("{} (n={})", c.algo, c.seeds))
            .legend(move |(x, y)| {
                PathElement::new(vec![(x, y), (x + 26, y)], colour.stroke_width(4))
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::LowerRight)?;

    if let Some(bottom) = bottom {
        let mut chart = xy_chart(
            &bottom,
            x_max,
            1.0,
            Some("mixing ratio of the latent methods"),
        )?;
        line_mesh(&mut chart)
            .x_desc("evaluations (cumulative)")
            .y_desc("parameter-space share")
            .x_label_formatter(&|x| compact(*x))
            .y_label_formatter(&|y| format!("{y:.1}"))
            .y_labels(6)
            .draw()?;
        for (index, c) in latent {
            let colour = colour_of(&c.algo, index);
            draw_band(&mut chart, &c.mixing, colour)?;
            chart
                .draw_series(LineSeries::new(
                    c.mixing.iter().map(|p| (p.x, p.y.median)),
                    colour.stroke_width(3),
                ))?
                .label(c.algo.clone())
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 26, y)], colour.stroke_width(4))
                });
        }
        draw_legend(&mut chart, SeriesLabelPosition::UpperRight)?;
    }
    root.present()
}

/// A chart of `f64` by `f64` axes.
type XyChart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// The coverage, mixing and refit-cost figures' axes: `0..x_max` by `0..y_max`, with their
/// margins, label areas and, if given, a caption.
fn xy_chart<'a, DB: DrawingBackend>(
    area: &'a DrawingArea<DB, Shift>,
    x_max: f64,
    y_max: f64,
    caption: Option<&str>,
) -> Result<XyChart<'a, DB>, DrawingAreaErrorKind<DB::ErrorType>> {
    let mut builder = ChartBuilder::on(area);
    builder
        .margin(14)
        .margin_right(28)
        .x_label_area_size(52)
        .y_label_area_size(72);
    if let Some(caption) = caption {
        builder.caption(caption, (FONT, 19));
    }
    builder.build_cartesian_2d(0f64..x_max, 0f64..y_max)
}

/// The line figures' mesh: their fonts, no light lines, faint bold ones; the caller adds
/// the axis names and label formats.
fn line_mesh<'a, 'b, DB: DrawingBackend>(
    chart: &'b mut XyChart<'a, DB>,
) -> plotters::chart::MeshStyle<'a, 'b, RangedCoordf64, RangedCoordf64, DB> {
    let mut mesh = chart.configure_mesh();
    mesh.label_style((FONT, 17))
        .axis_desc_style((FONT, 19))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.12));
    mesh
}

/// The line figures' legend box at `position`.
fn draw_legend<'a, DB: DrawingBackend + 'a>(
    chart: &mut XyChart<'a, DB>,
    position: SeriesLabelPosition,
) -> DrawResult<DB> {
    chart
        .configure_series_labels()
        .position(position)
        .margin(12)
        .label_font((FONT, 17))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK.mix(0.4))
        .draw()
}

fn draw_refit_cost<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    algos: &[String],
    points: &[CostPoint],
    line: Option<&CostLine>,
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let inner = root.titled(title, (FONT, 24))?;
    let x_max = points.iter().map(|p| p.rows as f64).fold(1.0, f64::max) * 1.05;
    let y_max = points
        .iter()
        .map(|p| 1e3 * p.seconds_per_epoch)
        .fold(1e-3, f64::max)
        * 1.1;
    let mut chart = xy_chart(&inner, x_max, y_max, None)?;
    line_mesh(&mut chart)
        .x_desc("policies in the training set")
        .y_desc("ms per epoch")
        .x_label_formatter(&|x| compact(*x))
        .draw()?;
    for (index, algo) in algos.iter().enumerate() {
        let colour = colour_of(algo, index);
        let mine: Vec<(f64, f64)> = points
            .iter()
            .filter(|p| &p.algo == algo)
            .map(|p| (p.rows as f64, 1e3 * p.seconds_per_epoch))
            .collect();
        if mine.is_empty() {
            continue;
        }
        let count = mine.len();
        chart
            .draw_series(
                mine.into_iter()
                    .map(move |xy| Circle::new(xy, 5, colour.mix(0.85).filled())),
            )?
            .label(format!("{algo} ({count} refits)"))
            .legend(move |(x, y)| Circle::new((x + 12, y), 5, colour.filled()));
    }
    if let Some(line) = line {
        let ends = [0.0, x_max].map(|x| (x, 1e3 * line.at(x)));
        chart
            .draw_series(DashedLineSeries::new(
                ends,
                8,
                6,
                BLACK.mix(0.6).stroke_width(2),
            ))?
            .label(format!(
                "{:.2} ms + {:.1} µs per policy",
                1e3 * line.intercept,
                1e6 * line.per_row
            ))
            .legend(|(x, y)| {
                // Two dashes, as the line is drawn.
                let dash = |from: i32| {
                    PathElement::new(
                        vec![(from, 0), (from + 10, 0)],
                        BLACK.mix(0.6).stroke_width(2),
                    )
                };
                EmptyElement::at((x, y)) + dash(0) + dash(16)
            });
    }
    draw_legend(&mut chart, SeriesLabelPosition::UpperLeft)?;
    root.present()
}

/// The 25–75% band as a translucent polygon (upper edge forward, lower edge back).
fn draw_band<DB: DrawingBackend>(
    chart: &mut XyChart<'_, DB>,
    points: &[BandPoint],
    colour: RGBColor,
) -> DrawResult<DB> {
    if points.len() < 2 {
        return Ok(());
    }
    let outline: Vec<(f64, f64)> = points
        .iter()
        .map(|p| (p.x, p.y.q75))
        .chain(points.iter().rev().map(|p| (p.x, p.y.q25)))
        .collect();
    chart.draw_series(std::iter::once(Polygon::new(
        outline,
        colour.mix(0.22).filled(),
    )))?;
    Ok(())
}

fn draw_heatmaps<DB: DrawingBackend>(
    root: DrawingArea<DB, Shift>,
    title: &str,
    (x_axis, y_axis): (&DescriptorAxis, &DescriptorAxis),
    panels: &[HeatmapPanel],
) -> DrawResult<DB> {
    root.fill(&WHITE)?;
    let inner = root.titled(title, (FONT, 24))?;
    let width = inner.dim_in_pixel().0;
    let (grid_area, bar_area) = inner.split_horizontally(width.saturating_sub(COLOUR_BAR_WIDTH));
    let max_count = panels
        .iter()
        .flat_map(|p| p.counts.iter().flatten().copied())
        .max()
        .unwrap_or(0)
        .max(1);
    let colour = |count: u32| -> RGBColor {
        if max_count == 1 {
            ViridisRGB.get_color(0.35f32)
        } else {
            ViridisRGB.get_color_normalized(count as f32, 1.0, max_count as f32)
        }
    };
    let columns = panels.len().clamp(1, HEATMAP_COLUMNS);
    let rows = panels.len().max(1).div_ceil(HEATMAP_COLUMNS);
    let areas = grid_area.split_evenly((rows, columns));
    for (panel, area) in panels.iter().zip(areas.iter()) {
        let mut chart = ChartBuilder::on(area)
            .caption(&panel.title, (FONT, 19))
            .margin(10)
            .x_label_area_size(46)
            .y_label_area_size(58)
            .build_cartesian_2d(x_axis.low..x_axis.high, y_axis.low..y_axis.high)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_desc(x_axis.name)
            .y_desc(y_axis.name)
            .x_labels(5)
            .y_labels(5)
            .label_style((FONT, 14))
            .axis_desc_style((FONT, 16))
            .draw()?;
        let dx = (x_axis.high - x_axis.low) / x_axis.bins as f64;
        let dy = (y_axis.high - y_axis.low) / y_axis.bins as f64;
        chart.draw_series(std::iter::once(Rectangle::new(
            [(x_axis.low, y_axis.low), (x_axis.high, y_axis.high)],
            EMPTY_CELL.filled(),
        )))?;
        chart.draw_series(panel.counts.iter().enumerate().flat_map(|(i, column)| {
            column
                .iter()
                .enumerate()
                .filter(|(_, c)| **c > 0)
                .map(move |(j, &c)| {
                    let x0 = x_axis.low + i as f64 * dx;
                    let y0 = y_axis.low + j as f64 * dy;
                    Rectangle::new([(x0, y0), (x0 + dx, y0 + dy)], colour(c).filled())
                })
        }))?;
    }

    if max_count == 1 {
        // One elite per pixel (a 2-D grid): a key, not a colour bar.
        let key = |y: i32, colour: RGBColor, label: &str| -> DrawResult<DB> {
            bar_area.draw(&Rectangle::new([(10, y), (28, y + 18)], colour.filled()))?;
            bar_area.draw(&Rectangle::new(
                [(10, y), (28, y + 18)],
                BLACK.stroke_width(1),
            ))?;
            bar_area.draw_text(label, &(FONT, 15).into_text_style(&bar_area), (34, y + 1))?;
            Ok(())
        };
        key(60, colour(1), "filled")?;
        key(90, EMPTY_CELL, "empty")?;
        return root.present();
    }
    // Colour bar: one band per count, labelled on the right.
    let mut bar = ChartBuilder::on(&bar_area)
        .margin_top(40)
        .margin_bottom(60)
        .margin_left(10)
        .margin_right(6)
        .y_label_area_size(0)
        .right_y_label_area_size(40)
        .caption("cells", (FONT, 15))
        .build_cartesian_2d(0f64..1f64, 0.5f64..max_count as f64 + 0.5)?;
    bar.configure_mesh()
        .disable_mesh()
        .disable_x_axis()
        .y_labels(max_count.min(10) as usize)
        .y_label_formatter(&|y| format!("{y:.0}"))
        .label_style((FONT, 14))
        .draw()?;
    bar.draw_series((1..=max_count).map(|c| {
        Rectangle::new(
            [(0.0, c as f64 - 0.5), (1.0, c as f64 + 0.5)],
            colour(c).filled(),
        )
    }))?;
    root.present()
}

//! The figure: slot utilisation against slots, measured and bounded.

use std::path::Path;

use plotters::prelude::*;
use poms_master::report::plots::{PALETTE, register_font};

/// One line of the figure: `(slots, utilisation in [0, 1])`.
pub struct Line {
    pub label: String,
    pub points: Vec<(usize, f64)>,
    pub colour: RGBColor,
    pub dashed: bool,
}

/// The colours of the figure's lines, in order (Okabe–Ito, as the report's figures).
pub fn colour(index: usize) -> RGBColor {
    PALETTE[index % PALETTE.len()]
}

/// Writes `lines` to the PNG at `path`.
pub fn utilisation(
    path: &Path,
    title: &str,
    lines: &[Line],
) -> Result<(), Box<dyn std::error::Error>> {
    register_font()?;
    let root = BitMapBackend::new(path, (1000, 620)).into_drawing_area();
    root.fill(&WHITE)?;
    let max_slots = lines
        .iter()
        .flat_map(|l| l.points.iter().map(|p| p.0))
        .max()
        .unwrap_or(2)
        .max(2);
    let x_max = (max_slots as f64).log2().ceil().max(1.0);
    let inner = root.titled(title, ("sans-serif", 24))?;
    let mut chart = ChartBuilder::on(&inner)
        .margin(14)
        .margin_right(30)
        .x_label_area_size(52)
        .y_label_area_size(70)
        // A single experiment's utilisation falls below 1% where a sweep's stays near 100%:
        // a log axis shows both.
        .build_cartesian_2d(0f64..x_max, (0.3f64..110f64).log_scale())?;
    chart
        .configure_mesh()
        .x_desc("slots (simulated single-thread workers)")
        .y_desc("slot utilisation (%, log scale)")
        .x_labels(x_max as usize + 1)
        .x_label_formatter(&|x| format!("{}", 2f64.powf(x.round()) as u64))
        .y_label_formatter(&|y| {
            if *y < 1.0 {
                format!("{y:.1}")
            } else {
                format!("{y:.0}")
            }
        })
        .label_style(("sans-serif", 17))
        .axis_desc_style(("sans-serif", 19))
        .light_line_style(WHITE.mix(0.0))
        .bold_line_style(BLACK.mix(0.12))
        .draw()?;
    for line in lines {
        let points: Vec<(f64, f64)> = line
            .points
            .iter()
            .map(|&(slots, u)| ((slots.max(1) as f64).log2(), (100.0 * u).clamp(0.3, 110.0)))
            .collect();
        let style = ShapeStyle::from(line.colour).stroke_width(3);
        let colour = line.colour;
        if line.dashed {
            chart
                .draw_series(DashedLineSeries::new(points.clone(), 10, 6, style))?
                .label(&line.label)
                .legend(move |(x, y)| {
                    plotters::element::DashedPathElement::new(
                        vec![(x, y), (x + 24, y)],
                        6,
                        4,
                        colour.stroke_width(3),
                    )
                });
        } else {
            chart
                .draw_series(LineSeries::new(points.clone(), style))?
                .label(&line.label)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 24, y)], colour.stroke_width(3))
                });
            chart.draw_series(points.iter().map(|&p| Circle::new(p, 4, colour.filled())))?;
        }
    }
    chart
        .configure_series_labels()
        .position(SeriesLabelPosition::LowerLeft)
        .label_font(("sans-serif", 16))
        .background_style(WHITE.mix(0.9))
        .border_style(BLACK.mix(0.3))
        .draw()?;
    root.present()?;
    Ok(())
}

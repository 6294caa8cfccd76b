//! One rollout drawn as the paths of its tracked bodies (`poms-master render`).

use std::path::Path;

use plotters::prelude::*;

use super::ReportError;
use super::plots::{PALETTE, register_font};

/// Pixel size of a trajectory figure.
pub const TRAJECTORY_SIZE: (u32, u32) = (900, 700);

/// Draws the `(x, y)` path of every tracked point of `trace` (one entry per state, each
/// `[x0, y0, x1, y1, ...]`), labelled with `labels`, into the PNG at `path`. Start states
/// are circles, end states crosses, so direction reads at a glance.
pub fn trajectory_figure(
    path: &Path,
    title: &str,
    trace: &[Vec<f32>],
    labels: &[&str],
) -> Result<(), ReportError> {
    register_font()?;
    let points = trace.first().map_or(0, |s| s.len() / 2);
    if points == 0 {
        return Err(ReportError::Plot(
            "the rollout recorded no positions".into(),
        ));
    }
    let finite = trace.iter().flatten().all(|v| v.is_finite());
    if !finite {
        return Err(ReportError::Plot(
            "the rollout diverged: positions are not finite".into(),
        ));
    }
    let (mut x_min, mut x_max, mut y_min, mut y_max) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
    for state in trace {
        for xy in state.chunks_exact(2) {
            x_min = x_min.min(f64::from(xy[0]));
            x_max = x_max.max(f64::from(xy[0]));
            y_min = y_min.min(f64::from(xy[1]));
            y_max = y_max.max(f64::from(xy[1]));
        }
    }
    // Equal scales on both axes, with a margin, so shapes are not distorted.
    let span = (x_max - x_min).max(y_max - y_min).max(1e-3) * 1.1;
    let (cx, cy) = ((x_min + x_max) / 2.0, (y_min + y_max) / 2.0);
    let x_range = (cx - span / 2.0)..(cx + span / 2.0);
    let y_range = (cy - span * 0.39)..(cy + span * 0.39);
    let y_range = if y_max - y_min > span * 0.78 {
        (cy - span / 2.0)..(cy + span / 2.0)
    } else {
        y_range
    };
    let root = BitMapBackend::new(path, TRAJECTORY_SIZE).into_drawing_area();
    root.fill(&WHITE)
        .map_err(|e| ReportError::Plot(e.to_string()))?;
    let mut chart = ChartBuilder::on(&root)
        .caption(title, ("sans-serif", 16))
        .margin(16)
        .x_label_area_size(40)
        .y_label_area_size(56)
        .build_cartesian_2d(x_range, y_range)
        .map_err(|e| ReportError::Plot(e.to_string()))?;
    chart
        .configure_mesh()
        .x_desc("x")
        .y_desc("y")
        .label_style(("sans-serif", 14))
        .draw()
        .map_err(|e| ReportError::Plot(e.to_string()))?;
    for point in 0..points {
        let colour = PALETTE[point % PALETTE.len()];
        let path_of = trace.iter().filter_map(|s| {
            Some((
                f64::from(*s.get(2 * point)?),
                f64::from(*s.get(2 * point + 1)?),
            ))
        });
        let label = labels.get(point).copied().unwrap_or("point");
        chart
            .draw_series(LineSeries::new(path_of.clone(), colour.stroke_width(2)))
            .map_err(|e| ReportError::Plot(e.to_string()))?
            .label(label)
            .legend(move |(x, y)| PathElement::new([(x, y), (x + 18, y)], colour.stroke_width(3)));
        let mut ends = path_of;
        if let Some(start) = ends.next() {
            chart
                .draw_series([Circle::new(start, 5, colour.filled())])
                .map_err(|e| ReportError::Plot(e.to_string()))?;
        }
        if let Some(end) = ends.next_back() {
            chart
                .draw_series([Cross::new(end, 7, colour.stroke_width(3))])
                .map_err(|e| ReportError::Plot(e.to_string()))?;
        }
    }
    chart
        .configure_series_labels()
        .background_style(WHITE.mix(0.85))
        .border_style(BLACK)
        .label_font(("sans-serif", 14))
        .draw()
        .map_err(|e| ReportError::Plot(e.to_string()))?;
    root.present()
        .map_err(|e| ReportError::Plot(e.to_string()))?;
    Ok(())
}

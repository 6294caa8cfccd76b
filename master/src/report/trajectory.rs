//! One rollout drawn as the paths of its tracked bodies over the arena (`poms-master
//! render`).

use std::path::Path;

use plotters::prelude::*;
use poms_envs::scene::SceneTrace;

use super::ReportError;
use super::plots::{PALETTE, register_font};
use crate::scene::picture::{self, Bodies};

/// Pixel size of a trajectory figure.
pub const TRAJECTORY_SIZE: (u32, u32) = (900, 700);

/// Draws the `(x, y)` path of every tracked point of `trace` (one entry per state, each
/// `[x0, y0, x1, y1, ...]`), labelled with `labels`, into the PNG at `path`. Start states
/// are circles, end states crosses, so direction reads at a glance. With `scene` (the same
/// rollout's bodies), the paths are drawn over the arena (walls, terrain, table) and the
/// bodies as they stand at the start (faint) and at the end.
pub fn trajectory_figure(
    path: &Path,
    title: &str,
    trace: &[Vec<f32>],
    labels: &[&str],
    scene: Option<&SceneTrace>,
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
    let path_points = trace
        .iter()
        .flat_map(|state| state.chunks_exact(2))
        .map(|xy| (f64::from(xy[0]), f64::from(xy[1])));
    // The arena, and the bodies at the first and last state.
    let (arena, start, end) =
        match scene.and_then(|s| Some((s, s.frames.first()?, s.frames.last()?))) {
            Some((s, first, last)) => (
                picture::silhouettes(&s.scene, first, Bodies::Fixed),
                picture::silhouettes(&s.scene, first, Bodies::Moving),
                picture::silhouettes(&s.scene, last, Bodies::Moving),
            ),
            None => Default::default(),
        };
    let Some(mut bounds) = picture::extent(start.iter().chain(&end), path_points) else {
        return Err(ReportError::Plot(
            "the rollout recorded no positions".into(),
        ));
    };
    if let Some(focus) = scene.and_then(|s| picture::focus_in_trace_units(&s.scene)) {
        bounds = picture::union(bounds, focus);
    }
    // Equal scales on both axes, with a margin, so shapes are not distorted (the plotting
    // area is the figure less its caption, margins and label areas).
    let (w, h) = TRAJECTORY_SIZE;
    let (x_range, y_range) = picture::equal_ranges(bounds, 0.05, (w - 32 - 56, h - 32 - 40 - 24));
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
    picture::draw(&mut chart, &arena, 1.0)?;
    picture::draw(&mut chart, &start, 0.3)?;
    picture::draw(&mut chart, &end, 0.75)?;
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

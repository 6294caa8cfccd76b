//! The bodies of a scene drawn flat, seen the way the env is ([`View`]): the arena under
//! `render`'s paths, and the filmstrip of a rollout (a row of states side by side).
//!
//! Every part is projected on the view plane: a box, ball, cylinder or capsule becomes the
//! convex hull of its projected outline, a mesh (terrain, the walker's hull) its projected
//! triangles. Parts are drawn far to near (scenery first), so nearer links cover farther
//! ones. Coordinates are the trace's units ([`Scene::trace_scale`]), so the pictures share
//! their axes with the paths (and, for 2D-Striker, with the descriptor's normalised frame).

use std::path::Path;

use plotters::coord::types::RangedCoordf64;
use plotters::prelude::*;
use poms_envs::scene::{Part, Pose, Role, Scene, SceneTrace, View};

use super::role_colour;
use crate::report::ReportError;
use crate::report::plots::register_font;

/// A chart in trace units.
pub type Chart<'a, DB> = ChartContext<'a, DB, Cartesian2d<RangedCoordf64, RangedCoordf64>>;

/// Pixel size of one filmstrip panel (its width follows the content's shape: this is the
/// widest of a content twice as wide as high).
pub const PANEL_SIZE: (u32, u32) = (620, 340);
/// Most panels in a filmstrip.
pub const MAX_FRAMES: usize = 16;

/// One filled shape of a picture, in trace units.
#[derive(Debug, Clone, PartialEq)]
pub struct Silhouette {
    /// The role of its body (its colour).
    pub role: Role,
    /// Whether it is one triangle of a mesh (filled without an outline, so the mesh does
    /// not show its triangulation).
    pub facet: bool,
    /// Nearness to the viewer (drawn in increasing order, scenery first).
    pub depth: f64,
    /// Scenery under other scenery (a table under its tray's walls): drawn lighter.
    pub underneath: bool,
    /// The polygon.
    pub points: Vec<(f64, f64)>,
}

/// Which bodies of a state to draw.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Bodies {
    /// The fixed ones (arena).
    Fixed,
    /// The moving ones.
    Moving,
    /// All of them.
    All,
}

/// The silhouettes of the bodies of `scene` at the state `poses`, in drawing order.
pub fn silhouettes(scene: &Scene, poses: &[Pose], which: Bodies) -> Vec<Silhouette> {
    let view = scene.view;
    let to_trace = |p: [f64; 2]| {
        (
            p[0] * scene.trace_scale + scene.trace_offset[0],
            p[1] * scene.trace_scale + scene.trace_offset[1],
        )
    };
    let mut out = Vec::new();
    for (body, pose) in scene.bodies.iter().zip(poses) {
        let wanted = match which {
            Bodies::Fixed => body.fixed,
            Bodies::Moving => !body.fixed,
            Bodies::All => true,
        };
        if !wanted {
            continue;
        }
        for part in &body.parts {
            if let Part::Mesh {
                triangles,
                convex: false,
            } = part
            {
                for triangle in triangles {
                    let projected = triangle.map(|p| view.project(pose.apply(p)));
                    let points: Vec<(f64, f64)> =
                        projected.iter().map(|(p, _)| to_trace(*p)).collect();
                    if area(&points).abs() < 1e-12 {
                        continue; // seen edge-on
                    }
                    out.push(Silhouette {
                        role: body.role,
                        facet: true,
                        underneath: false,
                        depth: projected.iter().map(|(_, d)| *d).fold(f64::MIN, f64::max),
                        points,
                    });
                }
                continue;
            }
            let outline = part.outline_points(pose, view);
            let projected: Vec<([f64; 2], f64)> =
                outline.iter().map(|p| view.project(*p)).collect();
            let points: Vec<(f64, f64)> = projected.iter().map(|(p, _)| to_trace(*p)).collect();
            out.push(Silhouette {
                role: body.role,
                facet: false,
                underneath: false,
                depth: projected.iter().map(|(_, d)| *d).fold(f64::MIN, f64::max),
                points: convex_hull(points),
            });
        }
    }
    // With scenery at several heights, the lowest is what the rest stands on.
    let arena = out.iter().filter(|s| s.role == Role::Arena);
    let lowest = arena.clone().map(|s| s.depth).fold(f64::MAX, f64::min);
    let highest = arena.map(|s| s.depth).fold(f64::MIN, f64::max);
    if highest > lowest + 1e-9 {
        for shape in out.iter_mut().filter(|s| s.role == Role::Arena) {
            shape.underneath = shape.depth <= lowest + 1e-9;
        }
    }
    out.sort_by(|a, b| {
        (a.role != Role::Arena)
            .cmp(&(b.role != Role::Arena))
            .then(a.depth.total_cmp(&b.depth))
    });
    out
}

/// Twice the signed area of a polygon.
fn area(points: &[(f64, f64)]) -> f64 {
    (0..points.len())
        .map(|i| {
            let (a, b) = (points[i], points[(i + 1) % points.len()]);
            a.0 * b.1 - b.0 * a.1
        })
        .sum()
}

/// The convex hull, counter-clockwise (Andrew's monotone chain).
fn convex_hull(mut points: Vec<(f64, f64)>) -> Vec<(f64, f64)> {
    points.sort_by(|a, b| a.0.total_cmp(&b.0).then(a.1.total_cmp(&b.1)));
    points.dedup();
    if points.len() < 3 {
        return points;
    }
    let turn = |o: (f64, f64), a: (f64, f64), b: (f64, f64)| {
        (a.0 - o.0) * (b.1 - o.1) - (a.1 - o.1) * (b.0 - o.0)
    };
    let mut hull: Vec<(f64, f64)> = Vec::with_capacity(2 * points.len());
    for pass in 0..2 {
        let start = hull.len();
        let ordered: Box<dyn Iterator<Item = &(f64, f64)>> = if pass == 0 {
            Box::new(points.iter())
        } else {
            Box::new(points.iter().rev())
        };
        for &p in ordered {
            while hull.len() >= start + 2
                && turn(hull[hull.len() - 2], hull[hull.len() - 1], p) <= 0.0
            {
                hull.pop();
            }
            hull.push(p);
        }
        hull.pop(); // the last point starts the other chain
    }
    hull
}

/// The box `[[x_min, y_min], [x_max, y_max]]` around the silhouettes and `points`.
pub fn extent<'a>(
    shapes: impl IntoIterator<Item = &'a Silhouette>,
    points: impl IntoIterator<Item = (f64, f64)>,
) -> Option<[[f64; 2]; 2]> {
    let mut b = [[f64::MAX; 2], [f64::MIN; 2]];
    let mut any = false;
    let all = shapes
        .into_iter()
        .flat_map(|s| s.points.iter().copied())
        .chain(points);
    for (x, y) in all {
        if !(x.is_finite() && y.is_finite()) {
            continue;
        }
        any = true;
        b[0] = [b[0][0].min(x), b[0][1].min(y)];
        b[1] = [b[1][0].max(x), b[1][1].max(y)];
    }
    any.then_some(b)
}

/// The union of two boxes.
pub fn union(a: [[f64; 2]; 2], b: [[f64; 2]; 2]) -> [[f64; 2]; 2] {
    [
        [a[0][0].min(b[0][0]), a[0][1].min(b[0][1])],
        [a[1][0].max(b[1][0]), a[1][1].max(b[1][1])],
    ]
}

/// `focus` (plane units) in trace units.
pub fn focus_in_trace_units(scene: &Scene) -> Option<[[f64; 2]; 2]> {
    scene.focus.map(|[lo, hi]| {
        let f = |p: [f64; 2]| {
            [
                p[0] * scene.trace_scale + scene.trace_offset[0],
                p[1] * scene.trace_scale + scene.trace_offset[1],
            ]
        };
        let (a, b) = (f(lo), f(hi));
        [
            [a[0].min(b[0]), a[1].min(b[1])],
            [a[0].max(b[0]), a[1].max(b[1])],
        ]
    })
}

/// Axis ranges showing `bounds` (grown by `margin` of its size) with one scale on both
/// axes in a plotting area of `pixels`.
pub fn equal_ranges(
    bounds: [[f64; 2]; 2],
    margin: f64,
    pixels: (u32, u32),
) -> (std::ops::Range<f64>, std::ops::Range<f64>) {
    let (w, h) = (f64::from(pixels.0.max(1)), f64::from(pixels.1.max(1)));
    let (dx, dy) = (
        (bounds[1][0] - bounds[0][0]).max(1e-6),
        (bounds[1][1] - bounds[0][1]).max(1e-6),
    );
    let per_pixel = (dx / w).max(dy / h) * (1.0 + 2.0 * margin);
    let (cx, cy) = (
        (bounds[0][0] + bounds[1][0]) / 2.0,
        (bounds[0][1] + bounds[1][1]) / 2.0,
    );
    let (hx, hy) = (per_pixel * w / 2.0, per_pixel * h / 2.0);
    ((cx - hx)..(cx + hx), (cy - hy)..(cy + hy))
}

fn rgb(c: [f64; 4], towards_white: f64) -> RGBColor {
    let mix = |v: f64| ((v + (1.0 - v) * towards_white) * 255.0).round() as u8;
    RGBColor(mix(c[0]), mix(c[1]), mix(c[2]))
}

fn plot_error(e: impl std::fmt::Display) -> ReportError {
    ReportError::Plot(e.to_string())
}

/// Draws `shapes` on `chart`; `opacity` below 1 draws them faded (a ghost of another
/// state).
pub fn draw<DB: DrawingBackend>(
    chart: &mut Chart<'_, DB>,
    shapes: &[Silhouette],
    opacity: f64,
) -> Result<(), ReportError> {
    for shape in shapes {
        let colour = role_colour(shape.role);
        // Scenery is a light tint so paths and bodies read on top of it.
        let tint = match (shape.role, shape.underneath) {
            (Role::Arena, true) => 0.85,
            (Role::Arena, false) => 0.55,
            _ => 0.25,
        };
        let fill = rgb(colour, tint).mix(opacity);
        let element = Polygon::new(shape.points.clone(), fill.filled());
        chart.draw_series([element]).map_err(plot_error)?;
        if !shape.facet && shape.points.len() > 1 {
            let mut closed = shape.points.clone();
            closed.push(shape.points[0]);
            let line = rgb(colour, 0.0).mix(opacity).stroke_width(1);
            chart
                .draw_series([PathElement::new(closed, line)])
                .map_err(plot_error)?;
        }
    }
    Ok(())
}

/// The states a filmstrip of `frames` panels shows: the first, the last, and evenly
/// between.
pub fn filmstrip_states(states: usize, frames: usize) -> Vec<usize> {
    if states == 0 || frames == 0 {
        return Vec::new();
    }
    let frames = frames.min(states);
    if frames == 1 {
        return vec![states - 1];
    }
    (0..frames)
        .map(|i| (i * (states - 1) + (frames - 1) / 2) / (frames - 1))
        .collect()
}

/// Draws `frames` states of the rollout side by side into the PNG at `path`, under
/// `title`: each panel the arena and the bodies at that state, with its simulated time.
/// Panels share one scale; for an env with an arena ([`Scene::focus`]) they show it whole,
/// otherwise each follows the bodies (the walker walks out of a fixed frame).
pub fn filmstrip_figure(
    path: &Path,
    title: &str,
    trace: &SceneTrace,
    frames: usize,
) -> Result<(), ReportError> {
    register_font()?;
    if !(1..=MAX_FRAMES).contains(&frames) {
        return Err(ReportError::Plot(format!(
            "a filmstrip has 1 to {MAX_FRAMES} frames, not {frames}"
        )));
    }
    let states = filmstrip_states(trace.frames.len(), frames);
    if states.is_empty() {
        return Err(ReportError::Plot("the rollout recorded no state".into()));
    }
    let scene = &trace.scene;
    let moving: Vec<Vec<Silhouette>> = states
        .iter()
        .map(|&s| silhouettes(scene, &trace.frames[s], Bodies::Moving))
        .collect();
    let extents: Vec<[[f64; 2]; 2]> = moving
        .iter()
        .map(|shapes| extent(shapes, []).unwrap_or([[0.0; 2], [1.0; 2]]))
        .collect();
    let focus = focus_in_trace_units(scene);
    // One scale for all panels: the arena and every state shown, or (no arena) a window
    // the size of the largest state, following the bodies.
    let span = extents.iter().fold([0.0f64; 2], |acc, e| {
        [acc[0].max(e[1][0] - e[0][0]), acc[1].max(e[1][1] - e[0][1])]
    });
    let all = extents.iter().copied().reduce(union);
    let panel_bounds: Vec<[[f64; 2]; 2]> = extents
        .iter()
        .map(|extent| match (focus, all) {
            (Some(focus), Some(all)) => union(focus, all),
            _ => {
                let c = [
                    (extent[0][0] + extent[1][0]) / 2.0,
                    (extent[0][1] + extent[1][1]) / 2.0,
                ];
                // Seen from the side, some ground under the feet.
                let below = if scene.view == View::Side {
                    0.3 * span[1]
                } else {
                    0.0
                };
                [
                    [c[0] - span[0] / 2.0, c[1] - span[1] / 2.0 - below],
                    [c[0] + span[0] / 2.0, c[1] + span[1] / 2.0],
                ]
            }
        })
        .collect();
    // Panels as wide as the content's shape asks (within limits), all the same size.
    const MARGIN: u32 = 8;
    const Y_LABELS: u32 = 44;
    const X_LABELS: u32 = 24;
    const CAPTION: u32 = 28;
    let header = 44u32;
    let plot_height = PANEL_SIZE.1 - 2 * MARGIN - CAPTION - X_LABELS;
    let [[x0, y0], [x1, y1]] = panel_bounds[0];
    let aspect = ((x1 - x0) / (y1 - y0).max(1e-9)).clamp(0.5, 2.0);
    let plot_width = (f64::from(plot_height) * aspect).round() as u32;
    let pw = plot_width + 2 * MARGIN + Y_LABELS;
    let plot_area = (plot_width, plot_height);
    let size = (pw * states.len() as u32, PANEL_SIZE.1 + header);
    let root = BitMapBackend::new(path, size).into_drawing_area();
    root.fill(&WHITE).map_err(plot_error)?;
    let (top, body) = root.split_vertically(header);
    top.titled(title, ("sans-serif", 18)).map_err(plot_error)?;
    let panels = body.split_evenly((1, states.len()));
    let shown = panels.iter().zip(&states).zip(panel_bounds).zip(&moving);
    for (((panel, &state), bounds), bodies) in shown {
        let (x, y) = equal_ranges(bounds, 0.08, plot_area);
        let caption = format!("t = {:.2} s (step {state})", trace.time_of(state));
        let mut chart = ChartBuilder::on(panel)
            .caption(caption, ("sans-serif", 14))
            .margin(MARGIN)
            .x_label_area_size(X_LABELS)
            .y_label_area_size(Y_LABELS)
            .build_cartesian_2d(x, y)
            .map_err(plot_error)?;
        chart
            .configure_mesh()
            .disable_mesh()
            .x_labels(4)
            .y_labels(4)
            .label_style(("sans-serif", 11))
            .draw()
            .map_err(plot_error)?;
        let poses = &trace.frames[state];
        draw(&mut chart, &silhouettes(scene, poses, Bodies::Fixed), 1.0)?;
        draw(&mut chart, bodies, 1.0)?;
    }
    root.present().map_err(plot_error)?;
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_hull_of_a_square_and_its_centre_is_the_square() {
        let hull = convex_hull(vec![
            (0.0, 0.0),
            (1.0, 0.0),
            (0.5, 0.5),
            (1.0, 1.0),
            (0.0, 1.0),
        ]);
        assert_eq!(hull, vec![(0.0, 0.0), (1.0, 0.0), (1.0, 1.0), (0.0, 1.0)]);
        assert!(area(&hull) > 0.0, "counter-clockwise");
    }

    #[test]
    fn a_filmstrip_starts_and_ends_with_the_rollout() {
        assert_eq!(filmstrip_states(101, 5), vec![0, 25, 50, 75, 100]);
        assert_eq!(filmstrip_states(3, 6), vec![0, 1, 2]);
        assert_eq!(filmstrip_states(10, 1), vec![9]);
        assert!(filmstrip_states(0, 4).is_empty());
    }

    #[test]
    fn equal_ranges_keep_one_scale() {
        let (x, y) = equal_ranges([[0.0, 0.0], [10.0, 1.0]], 0.0, (200, 100));
        assert!(((x.end - x.start) / 200.0 - (y.end - y.start) / 100.0).abs() < 1e-12);
        assert!(x.start <= 0.0 && x.end >= 10.0 && y.start <= 0.0 && y.end >= 1.0);
    }
}

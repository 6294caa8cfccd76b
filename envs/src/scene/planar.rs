//! Reading a rapier2d world as a 3D [`Scene`]: each 2D collider becomes a solid of some
//! thickness across the plane ([`View`] says which plane).

use rapier2d::prelude::*;

use super::{Body, Part, Pose, Role, Scene, View};

/// How one rigid body of a 2D world is shown.
#[derive(Debug, Clone)]
pub(crate) struct Shown {
    /// The body.
    pub handle: RigidBodyHandle,
    /// Its name in the scene.
    pub name: &'static str,
    /// What it is.
    pub role: Role,
    /// Thickness across the plane.
    pub depth: f32,
    /// Where across the plane its middle is (0 = on the plane).
    pub offset: f32,
}

impl Shown {
    pub(crate) fn new(handle: RigidBodyHandle, name: &'static str, role: Role) -> Self {
        Self {
            handle,
            name,
            role,
            depth: 1.0,
            offset: 0.0,
        }
    }

    pub(crate) fn depth(self, depth: f32, offset: f32) -> Self {
        Self {
            depth,
            offset,
            ..self
        }
    }
}

/// The 3D pose of a 2D pose in `view`.
fn lift_pose(view: View, pose: &rapier2d::prelude::Pose) -> Pose {
    let t = pose.translation;
    Pose {
        position: view.lift(f64::from(t.x), f64::from(t.y), 0.0),
        orientation: view.turn(f64::from(pose.rotation.angle())),
    }
}

/// The scene of `bodies` in `world`, as they are now.
pub(crate) fn scene(
    world: &PhysicsWorld,
    view: View,
    step_seconds: f32,
    bodies: &[Shown],
    focus: Option<[[f64; 2]; 2]>,
) -> Scene {
    let bodies = bodies
        .iter()
        .map(|shown| {
            let body = &world.bodies[shown.handle];
            let parts = body
                .colliders()
                .iter()
                .filter_map(|handle| {
                    let collider = &world.colliders[*handle];
                    let local = collider
                        .position_wrt_parent()
                        .copied()
                        .unwrap_or_else(rapier2d::prelude::Pose::identity);
                    part(view, collider.shape(), &local, shown)
                })
                .collect();
            Body {
                name: shown.name.to_owned(),
                role: shown.role,
                fixed: body.is_fixed(),
                parts,
            }
        })
        .collect();
    Scene {
        view,
        step_seconds: super::decimal_seconds(step_seconds),
        bodies,
        focus,
        trace_scale: 1.0,
        trace_offset: [0.0; 2],
    }
}

/// Appends the current 3D pose of every body of `bodies`, in order.
pub(crate) fn poses(world: &PhysicsWorld, view: View, bodies: &[Shown], out: &mut Vec<Pose>) {
    out.extend(
        bodies
            .iter()
            .map(|shown| lift_pose(view, world.bodies[shown.handle].position())),
    );
}

/// The solid of one collider (`local`: its pose on its body). Shapes the envs do not use
/// give `None` and are not shown.
fn part(
    view: View,
    shape: &dyn Shape,
    local: &rapier2d::prelude::Pose,
    shown: &Shown,
) -> Option<Part> {
    let (depth, offset) = (f64::from(shown.depth), f64::from(shown.offset));
    let mut pose = lift_pose(view, local);
    let across = view.lift(0.0, 0.0, offset);
    for (p, a) in pose.position.iter_mut().zip(across) {
        *p += a;
    }
    // A 2D point of the collider at `across` off the plane, in the body's frame.
    let point = |p: Vector, across: f64| -> [f64; 3] {
        let q = local.transform_point(p);
        view.lift(f64::from(q.x), f64::from(q.y), across)
    };
    match shape.as_typed_shape() {
        TypedShape::Cuboid(cuboid) => {
            let h = cuboid.half_extents;
            Some(Part::Cuboid {
                pose,
                half_extents: view.lift(f64::from(h.x), f64::from(h.y), depth / 2.0),
            })
        }
        // A circle seen from above is a puck on the table; seen from the side, a ball.
        TypedShape::Ball(ball) => Some(match view {
            View::Top => Part::Cylinder {
                pose,
                radius: f64::from(ball.radius),
                half_height: depth / 2.0,
            },
            View::Side => Part::Sphere {
                centre: pose.position,
                radius: f64::from(ball.radius),
            },
        }),
        TypedShape::ConvexPolygon(polygon) => {
            let outline: Vec<Vector> = polygon.points().to_vec();
            Some(Part::Mesh {
                triangles: prism(&outline, offset, depth, view, &point),
                convex: true,
            })
        }
        TypedShape::HeightField(field) => {
            let segments: Vec<(Vector, Vector)> = field.segments().map(|s| (s.a, s.b)).collect();
            Some(Part::Mesh {
                triangles: ground(&segments, offset, depth, &point),
                convex: false,
            })
        }
        _ => None,
    }
}

type Lift<'a> = &'a dyn Fn(Vector, f64) -> [f64; 3];

/// A convex polygon (counter-clockwise in the plane) extruded across it: both faces and
/// the sides, wound counter-clockwise seen from outside.
fn prism(
    outline: &[Vector],
    offset: f64,
    depth: f64,
    view: View,
    point: Lift,
) -> Vec<[[f64; 3]; 3]> {
    let (near, far) = (offset - depth / 2.0, offset + depth / 2.0);
    // Which of the two faces a counter-clockwise plane polygon faces out of: lifting is a
    // rotation for Top (z is the plane's normal) but a reflection for Side (y is minus
    // the normal of the x-z plane's (x, z) orientation).
    let (front, back) = match view {
        View::Top => (far, near),
        View::Side => (near, far),
    };
    let mut triangles = Vec::new();
    for i in 1..outline.len().saturating_sub(1) {
        let (a, b, c) = (outline[0], outline[i], outline[i + 1]);
        triangles.push([point(a, front), point(b, front), point(c, front)]);
        triangles.push([point(a, back), point(c, back), point(b, back)]);
    }
    for i in 0..outline.len() {
        let (a, b) = (outline[i], outline[(i + 1) % outline.len()]);
        triangles.push([point(a, back), point(b, back), point(b, front)]);
        triangles.push([point(a, back), point(b, front), point(a, front)]);
    }
    triangles
}

/// The ground under a height profile: its top surface across the depth and its near face
/// down to a level below its lowest point, so it reads as solid ground from the side.
fn ground(
    segments: &[(Vector, Vector)],
    offset: f64,
    depth: f64,
    point: Lift,
) -> Vec<[[f64; 3]; 3]> {
    let lowest = segments
        .iter()
        .map(|(a, b)| a.y.min(b.y))
        .fold(f32::INFINITY, f32::min);
    let floor = (lowest - 1.0).min(0.0);
    let (near, far) = (offset - depth / 2.0, offset + depth / 2.0);
    let mut triangles = Vec::with_capacity(4 * segments.len());
    for &(a, b) in segments {
        triangles.push([point(a, near), point(b, near), point(b, far)]);
        triangles.push([point(a, near), point(b, far), point(a, far)]);
        let (a0, b0) = (Vector::new(a.x, floor), Vector::new(b.x, floor));
        triangles.push([point(a0, near), point(b0, near), point(b, near)]);
        triangles.push([point(a0, near), point(b, near), point(a, near)]);
    }
    triangles
}

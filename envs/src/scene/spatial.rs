//! Reading a rapier3d world as a [`Scene`]: collider shapes as they are.

use rapier3d::prelude::*;

use super::{Body, Part, Pose, Role, Scene, View};

/// How one rigid body of a 3D world is shown.
#[derive(Debug, Clone)]
pub(crate) struct Shown {
    /// The body.
    pub handle: RigidBodyHandle,
    /// Its name in the scene.
    pub name: &'static str,
    /// What it is.
    pub role: Role,
}

fn to_pose(pose: &rapier3d::prelude::Pose) -> Pose {
    let (t, r) = (pose.translation, pose.rotation);
    Pose {
        position: point(t),
        orientation: [r.x, r.y, r.z, r.w].map(f64::from),
    }
}

fn point(p: Vector) -> [f64; 3] {
    [p.x, p.y, p.z].map(f64::from)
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
                        .unwrap_or_else(rapier3d::prelude::Pose::identity);
                    part(collider.shape(), &local)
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

/// Appends the current pose of every body of `bodies`, in order.
pub(crate) fn poses(world: &PhysicsWorld, bodies: &[Shown], out: &mut Vec<Pose>) {
    out.extend(
        bodies
            .iter()
            .map(|shown| to_pose(world.bodies[shown.handle].position())),
    );
}

/// The primitive of one collider (`local`: its pose on its body). Shapes the env does not
/// use give `None` and are not shown.
fn part(shape: &dyn Shape, local: &rapier3d::prelude::Pose) -> Option<Part> {
    match shape.as_typed_shape() {
        TypedShape::Cuboid(cuboid) => Some(Part::Cuboid {
            pose: to_pose(local),
            half_extents: point(cuboid.half_extents),
        }),
        TypedShape::Ball(ball) => Some(Part::Sphere {
            centre: point(local.translation),
            radius: f64::from(ball.radius),
        }),
        TypedShape::Capsule(capsule) => Some(Part::Capsule {
            a: point(local.transform_point(capsule.segment.a)),
            b: point(local.transform_point(capsule.segment.b)),
            radius: f64::from(capsule.radius),
        }),
        _ => None,
    }
}

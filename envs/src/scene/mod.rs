//! The bodies of an episode as a viewer needs them: each body's shape once, and every
//! body's pose at every state ([`crate::rollout_scene`]).
//!
//! The simulations do not change for it: the description is read off the rapier world
//! (collider shapes, body poses) by `planar` for the 2D envs and `spatial` for the 3D
//! one, after reset and after every step, and never written back.
//!
//! Everything is 3D, z up, in the env's own length unit, so one viewer serves every env:
//! a 2D env seen from above (2D-Striker's table) keeps its x, y and gets a thickness along
//! z; one seen from the side (the bipedal envs) puts its y on z and gets a depth along y
//! ([`View`]). Bodies keep their physical poses; only the thickness (and, for the walker's
//! legs, which overlap in the plane, a small offset across it) is made up for display.

pub(crate) mod planar;
pub(crate) mod spatial;

/// A rigid pose: a position and a unit quaternion `[x, y, z, w]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Pose {
    /// Position, env length units.
    pub position: [f64; 3],
    /// Orientation as a unit quaternion `[x, y, z, w]`.
    pub orientation: [f64; 4],
}

impl Pose {
    /// No translation, no rotation.
    pub const IDENTITY: Pose = Pose {
        position: [0.0; 3],
        orientation: [0.0, 0.0, 0.0, 1.0],
    };

    /// `p` rotated by this pose's orientation (no translation).
    pub fn rotate(&self, p: [f64; 3]) -> [f64; 3] {
        let [x, y, z, w] = self.orientation;
        // v' = v + 2w (q × v) + 2 q × (q × v), with q the vector part.
        let q = [x, y, z];
        let t = cross(q, p).map(|c| 2.0 * c);
        let u = cross(q, t);
        [
            p[0] + w * t[0] + u[0],
            p[1] + w * t[1] + u[1],
            p[2] + w * t[2] + u[2],
        ]
    }

    /// `p` (in this pose's frame) in the parent frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let r = self.rotate(p);
        [
            r[0] + self.position[0],
            r[1] + self.position[1],
            r[2] + self.position[2],
        ]
    }

    /// This pose followed by `local` (a pose given in this pose's frame).
    pub fn then(&self, local: &Pose) -> Pose {
        let [ax, ay, az, aw] = self.orientation;
        let [bx, by, bz, bw] = local.orientation;
        Pose {
            position: self.apply(local.position),
            orientation: [
                aw * bx + ax * bw + ay * bz - az * by,
                aw * by - ax * bz + ay * bw + az * bx,
                aw * bz + ax * by - ay * bx + az * bw,
                aw * bw - ax * bx - ay * by - az * bz,
            ],
        }
    }
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// How a 2D env's plane sits in the 3D scene (and which plane a picture of a 3D env shows).
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum View {
    /// Seen from above: the plane is x-y, z up (2D-Striker's table, Panda-Striker's tray).
    Top,
    /// Seen from the side: the plane is x-z, the 2D y is z (the bipedal envs).
    Side,
}

impl View {
    /// The 3D point of the plane point `(u, v)` at `across` off the plane.
    pub fn lift(self, u: f64, v: f64, across: f64) -> [f64; 3] {
        match self {
            View::Top => [u, v, across],
            View::Side => [u, across, v],
        }
    }

    /// How far off the plane a 3D point is (the coordinate [`View::lift`] takes as `across`).
    pub fn across(self, p: [f64; 3]) -> f64 {
        match self {
            View::Top => p[2],
            View::Side => p[1],
        }
    }

    /// The plane coordinates `(u, v)` of a 3D point, and its height towards the viewer
    /// (larger is nearer: drawn later).
    pub fn project(self, p: [f64; 3]) -> ([f64; 2], f64) {
        match self {
            View::Top => ([p[0], p[1]], p[2]),
            // The side viewer stands at -y looking along +y.
            View::Side => ([p[0], p[2]], -p[1]),
        }
    }

    /// The 3D orientation of a turn by `angle` (radians, counter-clockwise) in the plane.
    pub fn turn(self, angle: f64) -> [f64; 4] {
        let (s, c) = (angle / 2.0).sin_cos();
        match self {
            View::Top => [0.0, 0.0, s, c],
            // Turning the plane's u towards its v turns x towards z: about -y.
            View::Side => [0.0, -s, 0.0, c],
        }
    }
}

/// What a body is, for colours and legends.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash)]
pub enum Role {
    /// Walls, ground, table: fixed scenery.
    Arena,
    /// The controlled robot's parts.
    Robot,
    /// What the robot acts on (puck, ball).
    Object,
}

/// One primitive of a body, in the body's frame.
#[derive(Debug, Clone, PartialEq)]
pub enum Part {
    /// A box centred at `pose`.
    Cuboid {
        /// Centre and orientation.
        pose: Pose,
        /// Half sizes along the pose's axes.
        half_extents: [f64; 3],
    },
    /// A sphere.
    Sphere {
        /// Centre.
        centre: [f64; 3],
        /// Radius.
        radius: f64,
    },
    /// A cylinder whose axis is the z axis of `pose`.
    Cylinder {
        /// Centre and orientation.
        pose: Pose,
        /// Radius.
        radius: f64,
        /// Half of the length along the axis.
        half_height: f64,
    },
    /// A capsule: the points within `radius` of the segment `a`–`b`.
    Capsule {
        /// One end of the axis.
        a: [f64; 3],
        /// The other end.
        b: [f64; 3],
        /// Radius.
        radius: f64,
    },
    /// Triangles (the walker's hull, the terrain), counter-clockwise seen from outside.
    Mesh {
        /// The triangles' corners.
        triangles: Vec<[[f64; 3]; 3]>,
        /// Whether they bound a convex solid (the walker's hull; not the terrain), so a
        /// picture may draw the outline of their projection.
        convex: bool,
    },
}

impl Part {
    /// Points on the part's outline as seen in `view` (in the body frame, then placed by
    /// `pose`), for pictures: the corners of boxes and meshes, rings around round parts.
    pub fn outline_points(&self, pose: &Pose, view: View) -> Vec<[f64; 3]> {
        const RING: usize = 24;
        let ring = |centre: [f64; 3], radius: f64| -> Vec<[f64; 3]> {
            let c = pose.apply(centre);
            let ([u, v], _) = view.project(c);
            (0..RING)
                .map(|k| {
                    let a = std::f64::consts::TAU * k as f64 / RING as f64;
                    view.lift(u + radius * a.cos(), v + radius * a.sin(), view.across(c))
                })
                .collect()
        };
        match self {
            Part::Cuboid {
                pose: local,
                half_extents: h,
            } => {
                let frame = pose.then(local);
                let mut corners = Vec::with_capacity(8);
                for sx in [-1.0, 1.0] {
                    for sy in [-1.0, 1.0] {
                        for sz in [-1.0, 1.0] {
                            corners.push(frame.apply([sx * h[0], sy * h[1], sz * h[2]]));
                        }
                    }
                }
                corners
            }
            Part::Sphere { centre, radius } => ring(*centre, *radius),
            Part::Cylinder {
                pose: local,
                radius,
                half_height,
            } => {
                let frame = pose.then(local);
                let mut points = Vec::with_capacity(2 * RING);
                for z in [-half_height, *half_height] {
                    for k in 0..RING {
                        let a = std::f64::consts::TAU * k as f64 / RING as f64;
                        points.push(frame.apply([radius * a.cos(), radius * a.sin(), z]));
                    }
                }
                points
            }
            Part::Capsule { a, b, radius } => {
                let mut points = ring(*a, *radius);
                points.extend(ring(*b, *radius));
                points
            }
            Part::Mesh { triangles, .. } => {
                triangles.iter().flatten().map(|p| pose.apply(*p)).collect()
            }
        }
    }
}

/// One rigid body of the episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Body {
    /// A name unique in the scene (`puck`, `upper leg 0`, `link 3`).
    pub name: String,
    /// What it is.
    pub role: Role,
    /// Whether it never moves (fixed when the episode starts): viewers draw it once.
    pub fixed: bool,
    /// Its shape, in its own frame.
    pub parts: Vec<Part>,
}

/// The bodies of an episode.
#[derive(Debug, Clone, PartialEq)]
pub struct Scene {
    /// How the env is best seen in a picture (and, for 2D envs, how it was lifted to 3D).
    pub view: View,
    /// Simulated seconds per step.
    pub step_seconds: f64,
    /// The bodies; poses come in this order.
    pub bodies: Vec<Body>,
    /// The region of the view plane, `[[u_min, v_min], [u_max, v_max]]`, a picture should
    /// show at least (the arena's walls), when the env has one.
    pub focus: Option<[[f64; 2]; 2]>,
    /// How [`crate::Task::trace_points`] relate to the view plane: a trace point is the
    /// plane point times `trace_scale` plus `trace_offset` (2D-Striker traces in its
    /// normalised frame; the others in world units, scale 1 and offset 0).
    pub trace_scale: f64,
    /// See [`Scene::trace_scale`].
    pub trace_offset: [f64; 2],
}

/// The decimal an env's f32 step length stands for (0.04, not 0.039999999105930328), so
/// that state times are whole nanoseconds per step rather than drifting by one each step.
pub(crate) fn decimal_seconds(step: f32) -> f64 {
    step.to_string().parse().unwrap_or(f64::from(step))
}

/// A whole rollout as a scene: the bodies and their poses after reset and after every step.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneTrace {
    /// The bodies.
    pub scene: Scene,
    /// One entry per state (reset, then every step), each one pose per body of
    /// [`Scene::bodies`], in the world frame.
    pub frames: Vec<Vec<Pose>>,
}

impl SceneTrace {
    /// Simulated seconds at state `index` (0 = after reset).
    pub fn time_of(&self, index: usize) -> f64 {
        index as f64 * self.scene.step_seconds
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: [f64; 3], b: [f64; 3]) -> bool {
        a.iter().zip(&b).all(|(x, y)| (x - y).abs() < 1e-12)
    }

    #[test]
    fn a_side_turn_takes_x_towards_z() {
        let pose = Pose {
            position: [1.0, 2.0, 3.0],
            orientation: View::Side.turn(std::f64::consts::FRAC_PI_2),
        };
        assert!(close(pose.rotate([1.0, 0.0, 0.0]), [0.0, 0.0, 1.0]));
        assert!(close(pose.apply([1.0, 0.0, 0.0]), [1.0, 2.0, 4.0]));
        let top = Pose {
            position: [0.0; 3],
            orientation: View::Top.turn(std::f64::consts::FRAC_PI_2),
        };
        assert!(close(top.rotate([1.0, 0.0, 0.0]), [0.0, 1.0, 0.0]));
    }

    #[test]
    fn composed_poses_apply_in_order() {
        let a = Pose {
            position: [1.0, 0.0, 0.0],
            orientation: View::Top.turn(0.3),
        };
        let b = Pose {
            position: [0.0, 2.0, 0.5],
            orientation: View::Side.turn(-1.1),
        };
        let p = [0.3, -0.7, 1.9];
        assert!(close(a.then(&b).apply(p), a.apply(b.apply(p))));
    }
}

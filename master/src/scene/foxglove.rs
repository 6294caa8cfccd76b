//! A rollout as a Foxglove 3D scene: an MCAP file of `foxglove.SceneUpdate` and
//! `foxglove.FrameTransform` messages (protobuf, with the schemas the `foxglove` crate
//! ships, FileDescriptorSets of Foxglove's own `.proto` files), log times = simulated time.
//!
//! Channels:
//! - [`topics::ARENA`]: one `SceneUpdate` at time 0 with the fixed bodies (walls, terrain,
//!   table, the arm's base) in the `world` frame. It is on a topic of its own so a viewer
//!   that seeks (and shows each topic's latest message) always has it.
//! - [`topics::BODIES`]: one `SceneUpdate` per state with every moving body as an entity in
//!   its own frame (`frame_locked`), its parts as cubes, spheres, cylinders and triangles.
//! - [`topics::TRANSFORMS`]: per state, one `FrameTransform` per moving body, `world` →
//!   the body's frame: what makes the bodies move.
//!
//! The recording's metadata record (`poms.rollout`) says what was rolled out (env, cell,
//! steps, descriptor).

use std::collections::BTreeMap;
use std::fs::File;
use std::io::BufWriter;
use std::path::Path;

use foxglove::Encode;
use foxglove::schemas::{
    Color, CubePrimitive, CylinderPrimitive, FrameTransform, KeyValuePair, Point3, Pose,
    Quaternion, SceneEntity, SceneUpdate, SpherePrimitive, Timestamp, TriangleListPrimitive,
    Vector3,
};
use mcap::records::Metadata;
use mcap::{Compression, WriteOptions, Writer};
use poms_envs::scene::{self, Body, Part, SceneTrace};

use super::{SceneError, role_colour};
use crate::log::SequencedChannel as Channel;

/// Channel topics of a scene file.
pub mod topics {
    /// The fixed bodies, once.
    pub const ARENA: &str = "/arena";
    /// The moving bodies, every state.
    pub const BODIES: &str = "/bodies";
    /// The moving bodies' poses, every state.
    pub const TRANSFORMS: &str = "/tf";
}

/// The root frame of the scene.
pub const WORLD_FRAME: &str = "world";

/// Name of the metadata record describing the rollout.
pub const METADATA_NAME: &str = "poms.rollout";

/// What was written.
#[derive(Debug, Clone, PartialEq)]
pub struct SceneSummary {
    /// States written (reset and every step).
    pub states: usize,
    /// Messages written, over all channels.
    pub messages: u64,
    /// Simulated seconds from the first state to the last.
    pub seconds: f64,
}

/// The frame (and entity id) of a body: its name in snake case.
pub fn frame_of(body: &Body) -> String {
    body.name.replace(' ', "_")
}

/// Simulated time `seconds` as MCAP log nanoseconds.
fn nanos(seconds: f64) -> u64 {
    (seconds * 1e9).round().max(0.0) as u64
}

fn timestamp(ns: u64) -> Timestamp {
    let sec = u32::try_from(ns / 1_000_000_000).unwrap_or(u32::MAX);
    Timestamp::new(sec, (ns % 1_000_000_000) as u32)
}

fn pose(p: &scene::Pose) -> Pose {
    let [x, y, z] = p.position;
    let [qx, qy, qz, qw] = p.orientation;
    Pose {
        position: Some(Vector3 { x, y, z }),
        orientation: Some(Quaternion {
            x: qx,
            y: qy,
            z: qz,
            w: qw,
        }),
    }
}

fn colour([r, g, b, a]: [f64; 4]) -> Color {
    Color { r, g, b, a }
}

/// The rotation taking +z onto the direction of `d` (not normalised; zero gives none).
fn z_onto(d: [f64; 3]) -> [f64; 4] {
    let length = (d[0] * d[0] + d[1] * d[1] + d[2] * d[2]).sqrt();
    if length < 1e-12 {
        return [0.0, 0.0, 0.0, 1.0];
    }
    let d = d.map(|c| c / length);
    // Half-way quaternion: axis z × d, angle between them; opposite vectors turn about x.
    let q = [-d[1], d[0], 0.0, 1.0 + d[2]];
    let norm = q.iter().map(|c| c * c).sum::<f64>().sqrt();
    if norm < 1e-9 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    q.map(|c| c / norm)
}

/// The entity of `body`, its parts placed by `placement` in `frame_id`.
fn entity(
    body: &Body,
    frame_id: &str,
    placement: &scene::Pose,
    time_ns: u64,
    frame_locked: bool,
) -> SceneEntity {
    let color = Some(colour(role_colour(body.role)));
    let mut entity = SceneEntity {
        timestamp: Some(timestamp(time_ns)),
        frame_id: frame_id.to_owned(),
        id: frame_of(body),
        frame_locked,
        metadata: vec![
            KeyValuePair {
                key: "name".into(),
                value: body.name.clone(),
            },
            KeyValuePair {
                key: "role".into(),
                value: format!("{:?}", body.role).to_lowercase(),
            },
        ],
        ..SceneEntity::default()
    };
    let sphere = |centre: [f64; 3], radius: f64| SpherePrimitive {
        pose: Some(pose(&placement.then(&scene::Pose {
            position: centre,
            ..scene::Pose::IDENTITY
        }))),
        size: Some(Vector3 {
            x: 2.0 * radius,
            y: 2.0 * radius,
            z: 2.0 * radius,
        }),
        color,
    };
    let cylinder = |local: &scene::Pose, radius: f64, height: f64| CylinderPrimitive {
        pose: Some(pose(&placement.then(local))),
        size: Some(Vector3 {
            x: 2.0 * radius,
            y: 2.0 * radius,
            z: height,
        }),
        bottom_scale: 1.0,
        top_scale: 1.0,
        color,
    };
    for part in &body.parts {
        match part {
            Part::Cuboid {
                pose: local,
                half_extents: [x, y, z],
            } => entity.cubes.push(CubePrimitive {
                pose: Some(pose(&placement.then(local))),
                size: Some(Vector3 {
                    x: 2.0 * x,
                    y: 2.0 * y,
                    z: 2.0 * z,
                }),
                color,
            }),
            Part::Sphere { centre, radius } => entity.spheres.push(sphere(*centre, *radius)),
            Part::Cylinder {
                pose: local,
                radius,
                half_height,
            } => entity
                .cylinders
                .push(cylinder(local, *radius, 2.0 * half_height)),
            // Foxglove has no capsule: a cylinder between two spheres.
            Part::Capsule { a, b, radius } => {
                let axis = [b[0] - a[0], b[1] - a[1], b[2] - a[2]];
                let middle = scene::Pose {
                    position: [0, 1, 2].map(|i| (a[i] + b[i]) / 2.0),
                    orientation: z_onto(axis),
                };
                let length = axis.iter().map(|c| c * c).sum::<f64>().sqrt();
                entity.cylinders.push(cylinder(&middle, *radius, length));
                entity.spheres.push(sphere(*a, *radius));
                entity.spheres.push(sphere(*b, *radius));
            }
            Part::Mesh { triangles, .. } => entity.triangles.push(TriangleListPrimitive {
                pose: Some(pose(placement)),
                points: triangles
                    .iter()
                    .flatten()
                    .map(|&[x, y, z]| Point3 { x, y, z })
                    .collect(),
                color,
                colors: Vec::new(),
                indices: Vec::new(),
            }),
        }
    }
    entity
}

struct SceneWriter {
    writer: Writer<BufWriter<File>>,
    messages: u64,
}

impl SceneWriter {
    fn channel<T: Encode>(&mut self, topic: &str) -> Result<Channel, SceneError> {
        let schema = T::get_schema().ok_or_else(|| {
            SceneError::Empty(format!("the foxglove crate has no schema for {topic}"))
        })?;
        let schema_id = self
            .writer
            .add_schema(&schema.name, &schema.encoding, &schema.data)?;
        let id = self.writer.add_channel(
            schema_id,
            topic,
            &T::get_message_encoding(),
            &BTreeMap::new(),
        )?;
        Ok(Channel::new(id))
    }

    fn write(
        &mut self,
        channel: &mut Channel,
        time_ns: u64,
        message: &impl prost::Message,
    ) -> Result<(), SceneError> {
        let header = channel.next_header(time_ns);
        self.messages += 1;
        self.writer
            .write_to_known_channel(&header, &message.encode_to_vec())?;
        Ok(())
    }
}

/// Writes `trace` as a Foxglove scene to `path` (created or truncated), with `metadata`
/// (what was rolled out) as the file's `poms.rollout` metadata record.
pub fn write_scene(
    path: &Path,
    trace: &SceneTrace,
    metadata: &BTreeMap<String, String>,
) -> Result<SceneSummary, SceneError> {
    let bodies = &trace.scene.bodies;
    if trace.frames.is_empty() || bodies.is_empty() {
        return Err(SceneError::Empty("the rollout recorded no state".into()));
    }
    let finite = trace.frames.iter().flatten().all(|p| {
        p.position
            .iter()
            .chain(&p.orientation)
            .all(|v| v.is_finite())
    });
    if !finite {
        return Err(SceneError::Empty(
            "the rollout diverged: poses are not finite".into(),
        ));
    }
    let io = |source| SceneError::Io {
        path: path.to_owned(),
        source,
    };
    let file = File::create(path).map_err(io)?;
    let writer = WriteOptions::new()
        .compression(Some(Compression::Zstd))
        .profile("")
        .library(concat!("poms-master ", env!("CARGO_PKG_VERSION")))
        .create(BufWriter::new(file))?;
    let mut out = SceneWriter {
        writer,
        messages: 0,
    };
    let mut arena = out.channel::<SceneUpdate>(topics::ARENA)?;
    let mut moving = out.channel::<SceneUpdate>(topics::BODIES)?;
    let mut transforms = out.channel::<FrameTransform>(topics::TRANSFORMS)?;
    out.writer.write_metadata(&Metadata {
        name: METADATA_NAME.to_owned(),
        metadata: metadata.clone(),
    })?;

    let frames: Vec<String> = bodies.iter().map(frame_of).collect();
    let first = &trace.frames[0];
    let fixed = SceneUpdate {
        deletions: Vec::new(),
        entities: bodies
            .iter()
            .zip(first)
            .filter(|(body, _)| body.fixed)
            .map(|(body, at)| entity(body, WORLD_FRAME, at, 0, false))
            .collect(),
    };
    out.write(&mut arena, 0, &fixed)?;

    for (index, poses) in trace.frames.iter().enumerate() {
        let time = nanos(trace.time_of(index));
        let mut update = SceneUpdate::default();
        for ((body, at), frame) in bodies.iter().zip(poses).zip(&frames) {
            if body.fixed {
                continue;
            }
            let [x, y, z] = at.position;
            let [qx, qy, qz, qw] = at.orientation;
            let transform = FrameTransform {
                timestamp: Some(timestamp(time)),
                parent_frame_id: WORLD_FRAME.to_owned(),
                child_frame_id: frame.clone(),
                translation: Some(Vector3 { x, y, z }),
                rotation: Some(Quaternion {
                    x: qx,
                    y: qy,
                    z: qz,
                    w: qw,
                }),
            };
            out.write(&mut transforms, time, &transform)?;
            update
                .entities
                .push(entity(body, frame, &scene::Pose::IDENTITY, time, true));
        }
        out.write(&mut moving, time, &update)?;
    }
    out.writer.finish()?;
    Ok(SceneSummary {
        states: trace.frames.len(),
        messages: out.messages,
        seconds: trace.time_of(trace.frames.len() - 1),
    })
}

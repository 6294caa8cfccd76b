//! The ground both bipedal tasks stand on: gym's smooth "grass" random walk (non-hardcore)
//! or a flat floor, as one fixed rapier heightfield.

use rand::RngExt;
use rand_chacha::ChaCha8Rng;
use rapier2d::prelude::*;

use super::{
    SCALE, TERRAIN_END, TERRAIN_HEIGHT, TERRAIN_LENGTH, TERRAIN_STEP, walker_body::groups,
};

/// Vertices at the start of the terrain where gym adds no noise.
const TERRAIN_STARTPAD: usize = 20;
/// Gym's `TERRAIN_GRASS`: a flat vertex is inserted every `[GRASS/2, GRASS)` vertices.
const TERRAIN_GRASS: u32 = 10;
/// Persistence of the height random walk's velocity, per vertex.
const VELOCITY_DECAY: f64 = 0.8;
/// Pull of the random walk back towards [`TERRAIN_HEIGHT`], world units per vertex.
const HEIGHT_PULL: f64 = 0.01;

/// Terrain heights at `x = i * TERRAIN_STEP`, `i in 0..TERRAIN_LENGTH`.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct Terrain {
    heights: Vec<f32>,
}

impl Terrain {
    /// Gym's non-hardcore terrain generator, drawing from `rng`: a damped random walk of
    /// the height's slope, noise-free over the first [`TERRAIN_STARTPAD`] vertices, with a
    /// flat vertex after every run of 5–9 vertices. Computed in f64 like numpy.
    pub(crate) fn grass(rng: &mut ChaCha8Rng) -> Self {
        let height = f64::from(TERRAIN_HEIGHT);
        let mut velocity = 0.0f64;
        let mut y = height;
        let mut counter = TERRAIN_STARTPAD as u32;
        let mut oneshot = false;
        let mut heights = Vec::with_capacity(TERRAIN_LENGTH);
        for i in 0..TERRAIN_LENGTH {
            if !oneshot {
                let pull = if height > y {
                    HEIGHT_PULL
                } else if height < y {
                    -HEIGHT_PULL
                } else {
                    0.0
                };
                velocity = VELOCITY_DECAY * velocity + pull;
                if i > TERRAIN_STARTPAD {
                    velocity += rng.random_range(-1.0f64..1.0) / f64::from(SCALE);
                }
                y += velocity;
            }
            oneshot = false;
            heights.push(y as f32);
            counter -= 1;
            if counter == 0 {
                counter = rng.random_range(TERRAIN_GRASS / 2..TERRAIN_GRASS);
                oneshot = true;
            }
        }
        Self { heights }
    }

    /// A level floor at [`TERRAIN_HEIGHT`].
    pub(crate) fn flat() -> Self {
        Self {
            heights: vec![TERRAIN_HEIGHT; TERRAIN_LENGTH],
        }
    }

    /// The heights, one per vertex.
    #[cfg(test)]
    pub(crate) fn heights(&self) -> &[f32] {
        &self.heights
    }

    /// Ground height under `x` (linear between vertices, clamped at the ends).
    pub(crate) fn height_at(&self, x: f32) -> f32 {
        let last = self.heights.len() - 1;
        let s = (x / TERRAIN_STEP).clamp(0.0, last as f32);
        let i = (s.floor() as usize).min(last - 1);
        let t = s - i as f32;
        self.heights[i] * (1.0 - t) + self.heights[i + 1] * t
    }

    /// Adds the ground to `world` as one fixed rapier heightfield (one segment per pair of
    /// neighbouring vertices, like gym's edge fixtures) and returns its collider. A
    /// heightfield's ray casts walk only the cells under the ray, which keeps the lidar
    /// cheap.
    pub(crate) fn insert(&self, world: &mut PhysicsWorld, friction: f32) -> ColliderHandle {
        // A heightfield spans x in [-scale.x / 2, scale.x / 2] around its body.
        let ground = world.insert_body(
            RigidBodyBuilder::fixed().translation(Vector::new(TERRAIN_END / 2.0, 0.0)),
        );
        world.insert_collider(
            ColliderBuilder::heightfield(self.heights.clone(), Vector::new(TERRAIN_END, 1.0))
                .friction(friction)
                .friction_combine_rule(CoefficientCombineRule::GeometricMean)
                .restitution_combine_rule(CoefficientCombineRule::Max)
                .collision_groups(groups::ground()),
            Some(ground),
        )
    }
}

#[cfg(test)]
mod tests {
    use rand::SeedableRng;

    use super::*;

    #[test]
    fn grass_is_seeded_smooth_and_near_the_mean_height() {
        let a = Terrain::grass(&mut ChaCha8Rng::seed_from_u64(1));
        let b = Terrain::grass(&mut ChaCha8Rng::seed_from_u64(1));
        let c = Terrain::grass(&mut ChaCha8Rng::seed_from_u64(2));
        assert_eq!(a, b);
        assert_ne!(a, c);
        assert_eq!(a.heights().len(), TERRAIN_LENGTH);
        // The start pad is level.
        assert!(
            a.heights()[..=TERRAIN_STARTPAD]
                .iter()
                .all(|h| (h - TERRAIN_HEIGHT).abs() < 1e-6)
        );
        for pair in a.heights().windows(2) {
            assert!((pair[1] - pair[0]).abs() < 0.3, "smooth: {pair:?}");
        }
        assert!(
            a.heights()
                .iter()
                .any(|h| (h - TERRAIN_HEIGHT).abs() > 0.01),
            "not flat"
        );
        assert!(a.heights().iter().all(|h| (h - TERRAIN_HEIGHT).abs() < 3.0));
    }

    #[test]
    fn height_interpolates_between_vertices() {
        let t = Terrain::grass(&mut ChaCha8Rng::seed_from_u64(3));
        let h = t.heights();
        assert_eq!(t.height_at(50.0 * TERRAIN_STEP), h[50]);
        let mid = t.height_at(50.5 * TERRAIN_STEP);
        assert!((mid - 0.5 * (h[50] + h[51])).abs() < 1e-5);
        assert_eq!(t.height_at(-5.0), h[0]);
        assert_eq!(t.height_at(1e6), h[TERRAIN_LENGTH - 1]);
    }
}

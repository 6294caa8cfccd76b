//! Gym's 10-ray lidar: rays from the hull centre fanning forward from straight down, each
//! reporting the fraction of its range at which it first meets the terrain (1 = no hit).

use rapier2d::prelude::*;

use super::SCALE;

/// Number of rays.
pub(crate) const LIDAR_RAYS: usize = 10;
/// Length of each ray, world units.
const LIDAR_RANGE: f32 = 160.0 / SCALE;
/// Ray `i` points `LIDAR_SPREAD * i / LIDAR_RAYS` rad forward of straight down.
const LIDAR_SPREAD: f32 = 1.5;

/// Smallest forward tilt of a ray, rad. parry's heightfield ray cast gives up on a
/// perfectly vertical ray that starts exactly above a vertex (as the walker does at the
/// start), so gym's straight-down ray leans forward by this much; its hit fraction
/// changes by about 1e-8.
const MIN_TILT: f32 = 1.0e-4;

/// Precomputed ray vectors (direction × range), in the world frame as gym has them (they
/// do not turn with the hull).
#[derive(Debug, Clone)]
pub(crate) struct Lidar {
    rays: [Vector; LIDAR_RAYS],
}

impl Default for Lidar {
    fn default() -> Self {
        Self {
            rays: std::array::from_fn(|i| {
                let angle = (LIDAR_SPREAD * i as f32 / LIDAR_RAYS as f32).max(MIN_TILT);
                Vector::new(angle.sin() * LIDAR_RANGE, -angle.cos() * LIDAR_RANGE)
            }),
        }
    }
}

impl Lidar {
    /// Writes the hit fraction of every ray from `origin` against `terrain` into `out`.
    pub(crate) fn scan(&self, terrain: &Collider, origin: Vector, out: &mut [f32]) {
        for (fraction, ray) in out.iter_mut().zip(&self.rays) {
            *fraction = terrain
                .shape()
                .cast_ray(terrain.position(), &Ray::new(origin, *ray), 1.0, true)
                .unwrap_or(1.0);
        }
    }
}

//! The Franka Emika Panda's kinematic chain, written from Franka's published
//! modified-DH (Craig) parameters, plus forward kinematics and the one inverse-kinematics
//! solve that placed the arm's start pose.
//!
//! Frame `i` (1..=7) sits on joint `i`'s axis with its z along that axis. Going from frame
//! `i-1` to frame `i` is `RotX(α_i) · TransX(a_i) · RotZ(q_i) · TransZ(d_i)`; the flange is
//! `TransZ(0.107)` after frame 7. Frame 0 is the base (world, z up).
//!
//! Everything here is plain f64 arithmetic, deliberately independent of rapier, so the
//! tests can check the simulated multibody against it.
//!
//! The start configuration [`START_Q`] was found by [`solve_start_ik`] once (damped least
//! squares from [`IK_SEED`]) and pinned: the flange origin at (0, 0.5, 0.01), the hand
//! pointing straight down (flange z = world -z, the usual top-down Panda posture) and the
//! flange x axis, which is the paddle's normal, along world +y towards the ball. (A
//! paddle facing along the flange z would need the hand horizontal, which the Panda only
//! reaches with joint 5 at its limit.) A unit test re-runs the solve and checks the
//! pinned values.

/// Number of joints.
pub const JOINTS: usize = 7;

/// Franka's `a_i` (metres), joints 1..=7.
pub const DH_A: [f64; JOINTS] = [0.0, 0.0, 0.0, 0.0825, -0.0825, 0.0, 0.088];
/// Franka's `d_i` (metres), joints 1..=7.
pub const DH_D: [f64; JOINTS] = [0.333, 0.0, 0.316, 0.0, 0.384, 0.0, 0.0];
/// Franka's `α_i` (radians), joints 1..=7.
pub const DH_ALPHA: [f64; JOINTS] = [
    0.0,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    -std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
    std::f64::consts::FRAC_PI_2,
];
/// Flange offset along frame 7's z (metres).
pub const FLANGE_D: f64 = 0.107;

/// Lower joint limits (radians).
pub const Q_MIN: [f64; JOINTS] = [
    -2.8973, -1.7628, -2.8973, -3.0718, -2.8973, -0.0175, -2.8973,
];
/// Upper joint limits (radians).
pub const Q_MAX: [f64; JOINTS] = [2.8973, 1.7628, 2.8973, -0.0698, 2.8973, 3.7525, 2.8973];
/// Joint velocity limits (rad/s).
pub const VELOCITY_LIMIT: [f64; JOINTS] = [2.175, 2.175, 2.175, 2.175, 2.61, 2.61, 2.61];

/// Where the start pose puts the flange (end effector) origin, world metres.
pub const START_EE: [f64; 3] = [0.0, 0.5, 0.01];
/// The start pose's flange z axis (the hand points straight down), world.
pub const START_APPROACH: [f64; 3] = [0.0, 0.0, -1.0];
/// The start pose's flange x axis (the paddle's normal, towards the ball), world.
pub const START_NORMAL: [f64; 3] = [0.0, 1.0, 0.0];
/// The seed of the start-pose IK solve: arm turned towards +y, elbow up, wrist down.
pub const IK_SEED: [f64; JOINTS] = [
    std::f64::consts::FRAC_PI_2,
    0.3,
    0.0,
    -2.2,
    0.0,
    2.5,
    std::f64::consts::FRAC_PI_4,
];
/// The pinned start configuration: the output of `solve_start_ik(&START_TARGET, IK_SEED)`.
/// Flange at (0, 0.5, 0.01) pointing down, paddle normal along +y; the wrist centre is
/// at about (0.024, 0.415, 0.117) and the elbow at about (0.03, 0.29, 0.49).
pub const START_Q: [f64; JOINTS] = [
    1.4470745639685325,
    0.8220415069858376,
    0.06222464838409934,
    -2.1990772188320977,
    -0.360012265804445,
    3.0119241660743477,
    0.2759070745733086,
];

/// A rigid transform: rotation matrix (row-major) and translation.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Frame {
    /// Rotation; column `j` is the frame's `j`th axis in the parent frame.
    pub rot: [[f64; 3]; 3],
    /// Origin in the parent frame.
    pub pos: [f64; 3],
}

impl Frame {
    /// The identity transform.
    pub const IDENTITY: Frame = Frame {
        rot: [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        pos: [0.0; 3],
    };

    /// Rotation about x by `angle`.
    pub fn rot_x(angle: f64) -> Frame {
        let (s, c) = angle.sin_cos();
        Frame {
            rot: [[1.0, 0.0, 0.0], [0.0, c, -s], [0.0, s, c]],
            pos: [0.0; 3],
        }
    }

    /// Rotation about z by `angle`.
    pub fn rot_z(angle: f64) -> Frame {
        let (s, c) = angle.sin_cos();
        Frame {
            rot: [[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]],
            pos: [0.0; 3],
        }
    }

    /// Pure translation.
    pub fn translation(x: f64, y: f64, z: f64) -> Frame {
        Frame {
            pos: [x, y, z],
            ..Frame::IDENTITY
        }
    }

    /// `self · other`.
    pub fn then(&self, other: &Frame) -> Frame {
        let mut rot = [[0.0; 3]; 3];
        for (r, row) in rot.iter_mut().enumerate() {
            for (c, v) in row.iter_mut().enumerate() {
                *v = (0..3).map(|k| self.rot[r][k] * other.rot[k][c]).sum();
            }
        }
        Frame {
            rot,
            pos: self.apply(other.pos),
        }
    }

    /// Maps a point of this frame into the parent frame.
    pub fn apply(&self, p: [f64; 3]) -> [f64; 3] {
        let mut out = self.pos;
        for (r, o) in out.iter_mut().enumerate() {
            *o += (0..3).map(|k| self.rot[r][k] * p[k]).sum::<f64>();
        }
        out
    }

    /// The frame's `axis`th unit axis (0 x, 1 y, 2 z) in the parent frame.
    pub fn axis(&self, axis: usize) -> [f64; 3] {
        [self.rot[0][axis], self.rot[1][axis], self.rot[2][axis]]
    }

    /// The rotation as a unit quaternion `(x, y, z, w)`.
    pub fn quaternion(&self) -> [f64; 4] {
        let m = &self.rot;
        let trace = m[0][0] + m[1][1] + m[2][2];
        let q = if trace > 0.0 {
            let s = (trace + 1.0).sqrt() * 2.0;
            [
                (m[2][1] - m[1][2]) / s,
                (m[0][2] - m[2][0]) / s,
                (m[1][0] - m[0][1]) / s,
                0.25 * s,
            ]
        } else if m[0][0] > m[1][1] && m[0][0] > m[2][2] {
            let s = (1.0 + m[0][0] - m[1][1] - m[2][2]).sqrt() * 2.0;
            [
                0.25 * s,
                (m[0][1] + m[1][0]) / s,
                (m[0][2] + m[2][0]) / s,
                (m[2][1] - m[1][2]) / s,
            ]
        } else if m[1][1] > m[2][2] {
            let s = (1.0 + m[1][1] - m[0][0] - m[2][2]).sqrt() * 2.0;
            [
                (m[0][1] + m[1][0]) / s,
                0.25 * s,
                (m[1][2] + m[2][1]) / s,
                (m[0][2] - m[2][0]) / s,
            ]
        } else {
            let s = (1.0 + m[2][2] - m[0][0] - m[1][1]).sqrt() * 2.0;
            [
                (m[0][2] + m[2][0]) / s,
                (m[1][2] + m[2][1]) / s,
                0.25 * s,
                (m[1][0] - m[0][1]) / s,
            ]
        };
        let norm = q.iter().map(|v| v * v).sum::<f64>().sqrt();
        q.map(|v| v / norm)
    }
}

/// The constant part of joint `i`'s transform (0-based): `RotX(α) · TransX(a) · TransZ(d)`.
/// The full transform is this followed by `RotZ(q_i)` (RotZ and TransZ commute).
pub fn joint_offset(i: usize) -> Frame {
    Frame::rot_x(DH_ALPHA[i])
        .then(&Frame::translation(DH_A[i], 0.0, 0.0))
        .then(&Frame::translation(0.0, 0.0, DH_D[i]))
}

/// World poses of frames 1..=7 (indices 0..7) and of the flange (index 7).
pub fn link_frames(q: &[f64; JOINTS]) -> [Frame; JOINTS + 1] {
    let mut frames = [Frame::IDENTITY; JOINTS + 1];
    let mut current = Frame::IDENTITY;
    for i in 0..JOINTS {
        current = current.then(&joint_offset(i)).then(&Frame::rot_z(q[i]));
        frames[i] = current;
    }
    frames[JOINTS] = current.then(&Frame::translation(0.0, 0.0, FLANGE_D));
    frames
}

/// World pose of the flange (the end effector).
pub fn flange(q: &[f64; JOINTS]) -> Frame {
    link_frames(q)[JOINTS]
}

/// The target of the start-pose solve: flange origin, flange z and flange x (world).
#[derive(Debug, Clone, Copy)]
pub struct PoseTarget {
    /// Flange origin.
    pub position: [f64; 3],
    /// Flange z axis.
    pub approach: [f64; 3],
    /// Flange x axis.
    pub normal: [f64; 3],
}

/// The start pose's target.
pub const START_TARGET: PoseTarget = PoseTarget {
    position: START_EE,
    approach: START_APPROACH,
    normal: START_NORMAL,
};

/// Task error of `q`: position error, then the differences of the flange's z and x axes
/// from their targets (axis differences, unlike cross products, do not vanish when an
/// axis is anti-parallel).
fn task_error(q: &[f64; JOINTS], target: &PoseTarget) -> [f64; 9] {
    let f = flange(q);
    let z = f.axis(2);
    let x = f.axis(0);
    let mut e = [0.0; 9];
    for i in 0..3 {
        e[i] = target.position[i] - f.pos[i];
        e[3 + i] = target.approach[i] - z[i];
        e[6 + i] = target.normal[i] - x[i];
    }
    e
}

/// Solves `A x = b` for a small symmetric positive-definite `A` (Gaussian elimination
/// with partial pivoting); `None` if singular.
fn solve_linear<const N: usize>(mut a: [[f64; N]; N], mut b: [f64; N]) -> Option<[f64; N]> {
    for col in 0..N {
        let pivot = (col..N).max_by(|&i, &j| a[i][col].abs().total_cmp(&a[j][col].abs()))?;
        if a[pivot][col].abs() < 1e-15 {
            return None;
        }
        a.swap(col, pivot);
        b.swap(col, pivot);
        for row in col + 1..N {
            let f = a[row][col] / a[col][col];
            let pivot_row = a[col];
            for (k, v) in a[row].iter_mut().enumerate().skip(col) {
                *v -= f * pivot_row[k];
            }
            b[row] -= f * b[col];
        }
    }
    let mut x = [0.0; N];
    for row in (0..N).rev() {
        let s: f64 = (row + 1..N).map(|k| a[row][k] * x[k]).sum();
        x[row] = (b[row] - s) / a[row][row];
    }
    Some(x)
}

/// Damped-least-squares IK for the flange position `target` and approach axis
/// `approach`, starting at `seed`; the two redundant degrees of freedom are pulled
/// towards `seed` in the Jacobian's null space, and joints are kept inside their limits.
/// Returns the configuration once the position error is below 1e-9 m and the axis error
/// below 1e-9, or `None` after 2000 iterations.
pub fn solve_start_ik(target: &PoseTarget, seed: [f64; JOINTS]) -> Option<[f64; JOINTS]> {
    const DAMPING: f64 = 1e-4;
    const NULL_GAIN: f64 = 0.05;
    const H: f64 = 1e-7;
    let mut q = seed;
    for iteration in 0..2000 {
        let e = task_error(&q, target);
        let pos_err = e[..3].iter().map(|v| v * v).sum::<f64>().sqrt();
        let ax_err = e[3..].iter().map(|v| v * v).sum::<f64>().sqrt();
        if pos_err < 1e-9 && ax_err < 1e-9 {
            return Some(q);
        }
        // The null-space pull shapes the posture early on, then stops so that the
        // damped step can converge exactly.
        let null_gain = if iteration < 1000 { NULL_GAIN } else { 0.0 };
        // Numerical Jacobian of the error (de/dq); the step solves J dq = -e.
        let mut jac = [[0.0; JOINTS]; 9];
        for j in 0..JOINTS {
            let mut qh = q;
            qh[j] += H;
            let eh = task_error(&qh, target);
            for r in 0..9 {
                jac[r][j] = (eh[r] - e[r]) / H;
            }
        }
        // dq = -Jᵀ (J Jᵀ + λI)⁻¹ e  +  (I - J⁺J) k (seed - q)
        let mut jjt = [[0.0; 9]; 9];
        for r in 0..9 {
            for c in 0..9 {
                jjt[r][c] = (0..JOINTS).map(|k| jac[r][k] * jac[c][k]).sum::<f64>();
            }
            jjt[r][r] += DAMPING;
        }
        let y = solve_linear(jjt, e)?;
        let mut dq = [0.0; JOINTS];
        for (k, d) in dq.iter_mut().enumerate() {
            *d = -(0..9).map(|r| jac[r][k] * y[r]).sum::<f64>();
        }
        let pull: [f64; JOINTS] = std::array::from_fn(|k| null_gain * (seed[k] - q[k]));
        let jp: [f64; 9] = std::array::from_fn(|r| (0..JOINTS).map(|k| jac[r][k] * pull[k]).sum());
        let yp = solve_linear(jjt, jp)?;
        for (k, d) in dq.iter_mut().enumerate() {
            *d += pull[k] - (0..9).map(|r| jac[r][k] * yp[r]).sum::<f64>();
        }
        for k in 0..JOINTS {
            q[k] = (q[k] + dq[k].clamp(-0.2, 0.2)).clamp(Q_MIN[k], Q_MAX[k]);
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
        [
            a[1] * b[2] - a[2] * b[1],
            a[2] * b[0] - a[0] * b[2],
            a[0] * b[1] - a[1] * b[0],
        ]
    }

    fn distance(a: [f64; 3], b: [f64; 3]) -> f64 {
        (0..3).map(|i| (a[i] - b[i]).powi(2)).sum::<f64>().sqrt()
    }

    #[test]
    fn zero_configuration_matches_franka_geometry() {
        // At q = 0 the Panda stands upright with the elbow offsets along x and the
        // flange pointing down: flange at (0.088, 0, 0.333 + 0.316 + 0.384 - 0.107).
        let f = flange(&[0.0; JOINTS]);
        assert!(distance(f.pos, [0.088, 0.0, 0.926]) < 1e-12, "{:?}", f.pos);
        assert!(distance(f.axis(2), [0.0, 0.0, -1.0]) < 1e-12);
        let frames = link_frames(&[0.0; JOINTS]);
        assert!(distance(frames[3].pos, [0.0825, 0.0, 0.649]) < 1e-12);
    }

    #[test]
    fn joint_one_turns_the_arm_about_world_z() {
        let mut q = [0.0; JOINTS];
        q[0] = std::f64::consts::FRAC_PI_2;
        let f = flange(&q);
        assert!(distance(f.pos, [0.0, 0.088, 0.926]) < 1e-12, "{:?}", f.pos);
    }

    #[test]
    fn quaternion_round_trips_a_rotation() {
        let f = Frame::rot_x(0.3).then(&Frame::rot_z(-1.1));
        let [x, y, z, w] = f.quaternion();
        // Rotate the x axis with the quaternion and compare with the matrix column.
        let v = [1.0, 0.0, 0.0];
        let t = cross([x, y, z], v).map(|c| 2.0 * c);
        let tw = cross([x, y, z], t);
        let rotated = [0, 1, 2].map(|i| v[i] + w * t[i] + tw[i]);
        assert!(distance(rotated, f.axis(0)) < 1e-12);
    }

    #[test]
    fn pinned_start_pose_is_the_ik_solution() {
        let solved = solve_start_ik(&START_TARGET, IK_SEED).expect("IK converges");
        for k in 0..JOINTS {
            assert!(
                (solved[k] - START_Q[k]).abs() < 1e-6,
                "joint {k}: {solved:?}"
            );
            assert!(START_Q[k] > Q_MIN[k] + 0.1 && START_Q[k] < Q_MAX[k] - 0.1);
        }
        let f = flange(&START_Q);
        assert!(distance(f.pos, START_EE) < 1e-6, "{:?}", f.pos);
        assert!(distance(f.axis(2), START_APPROACH) < 1e-4);
        assert!(distance(f.axis(0), START_NORMAL) < 1e-4);
        // Every joint frame of the start pose is above the table (z = 0).
        for frame in &link_frames(&START_Q)[..JOINTS] {
            assert!(frame.pos[2] > 0.05, "{:?}", frame.pos);
        }
    }
}

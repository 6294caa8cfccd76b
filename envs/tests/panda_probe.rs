use poms_envs::panda::kinematics::{self, JOINTS, START_Q};
use poms_envs::panda::PandaStriker;
use poms_envs::{EnvKind, Task, rollout};

#[test]
fn probe() {
    let mut env = PandaStriker::new();
    let w = env.world();
    for (i, h) in env.arm().links.iter().enumerate() {
        let p = w.bodies[*h].translation();
        let f = kinematics::link_frames(&START_Q)[i];
        println!("link {i}: sim {:?} fk {:?}", p, f.pos);
    }
    println!("flange {:?}", env.arm().flange_pose(w).translation);
    let mut obs = vec![0.0; 24];
    env.observe(&mut obs);
    println!("obs {obs:?}");
    // tracking joint by joint
    for k in 0..JOINTS {
        let mut env = PandaStriker::new();
        let q0 = env.arm().positions(env.world());
        let mut v = [0.0f32; JOINTS];
        v[k] = if k == 3 { -0.5 } else { 0.5 };
        for _ in 0..60 { env.step_joint_velocities(&v); }
        let q1 = env.arm().positions(env.world());
        let qd = env.arm().velocities(env.world());
        println!("joint {k}: dq {} expected {} qd {:?}", q1[k]-q0[k], v[k]*60.0*0.0165, qd[k]);
        // FK check
        let q64: [f64; JOINTS] = std::array::from_fn(|i| q1[i] as f64);
        let f = kinematics::link_frames(&q64);
        let w = env.world();
        let err = env.arm().links.iter().enumerate().map(|(i,h)| { let p = w.bodies[*h].translation(); ((p.x as f64-f[i].pos[0]).powi(2)+(p.y as f64-f[i].pos[1]).powi(2)+(p.z as f64-f[i].pos[2]).powi(2)).sqrt()}).fold(0.0, f64::max);
        println!("   fk err {err}");
    }
    let spec = EnvKind::PandaStriker.spec();
    println!("params {}", spec.param_count());
    let t = std::time::Instant::now();
    let mut steps = 0;
    for s in 0..20u64 {
        let mut state = s;
        let params: Vec<f32> = (0..spec.param_count()).map(|_| { state = state.wrapping_mul(6364136223846793005).wrapping_add(1442695040888963407); ((state >> 40) as f32 / (1u64 << 24) as f32) * 2.0 - 1.0 }).collect();
        let e = rollout(&spec, &params, 0);
        steps += e.steps;
        println!("{:?}", e);
    }
    println!("{} steps/s", steps as f64 / t.elapsed().as_secs_f64());
}

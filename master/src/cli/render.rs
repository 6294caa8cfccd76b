//! `poms-master render`: one rollout of an archived elite (or of a parameter file) drawn
//! as the paths of the env's bodies over its arena, or as a filmstrip of its states, and
//! optionally written as a Foxglove 3D scene, so anyone can see the walker walk and the
//! ball fly.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};

use anyhow::{Context, bail};
use clap::Args;
use poms_envs::{EnvKind, Evaluation, Status, rollout_scene, rollout_traced};
use poms_master::config::ExperimentSpec;
use poms_master::output::{ArchiveFiles, read_archive};
use poms_master::report::trajectory::trajectory_figure;
use poms_master::scene::foxglove::write_scene;
use poms_master::scene::picture::{MAX_FRAMES, filmstrip_figure};

/// Flags of `render`.
#[derive(Debug, Args)]
pub struct RenderArgs {
    /// A results folder (spec.toml + archive export) to take the elite from.
    #[arg(long, required_unless_present = "params")]
    run: Option<PathBuf>,
    /// The cell whose elite to render (row-major index, the `cell` column of archive.csv).
    #[arg(long, requires = "run")]
    cell: Option<usize>,
    /// Instead of --run/--cell: a file of little-endian f32 parameters (one policy).
    #[arg(long, conflicts_with = "run", requires = "env")]
    params: Option<PathBuf>,
    /// Environment of --params.
    #[arg(long)]
    env: Option<EnvKind>,
    /// Task seed of --params (terrain, pushes).
    #[arg(long, default_value_t = 0)]
    task_seed: u64,
    /// Output PNG [default: RUN/render-cell-CELL.png (RUN/filmstrip-cell-CELL.png with
    /// --frames), or render.png].
    #[arg(long)]
    out: Option<PathBuf>,
    /// Draw this many states of the rollout side by side (a filmstrip: first, last and
    /// evenly between) instead of the paths.
    #[arg(long, value_parser = clap::value_parser!(u16).range(1..=MAX_FRAMES as i64))]
    frames: Option<u16>,
    /// Also write the rollout as a Foxglove 3D scene (MCAP: foxglove.SceneUpdate and
    /// foxglove.FrameTransform, log time = simulated time) to this file.
    #[arg(long, value_name = "OUT.mcap")]
    scene: Option<PathBuf>,
}

/// What to make of one rollout.
#[derive(Debug, Clone, Default)]
pub struct Outputs {
    /// The picture (PNG) and, for a filmstrip, its number of states.
    pub picture: Option<(PathBuf, Option<usize>)>,
    /// The Foxglove scene file.
    pub scene: Option<PathBuf>,
}

/// Names of the points each env's trace records, in order.
fn labels(env: EnvKind) -> &'static [&'static str] {
    match env {
        EnvKind::Striker2d => &["striker", "puck"],
        EnvKind::BipedalWalker => &[
            "hull",
            "upper leg 1",
            "lower leg 1",
            "upper leg 2",
            "lower leg 2",
        ],
        EnvKind::BipedalKicker => &[
            "hull",
            "upper leg 1",
            "lower leg 1",
            "upper leg 2",
            "lower leg 2",
            "ball",
        ],
        EnvKind::PandaStriker => &["paddle (x, y)", "ball"],
    }
}

/// The policy to roll out and where it comes from.
struct Policy {
    env: EnvKind,
    task_seed: u64,
    params: Vec<f32>,
    /// The archive cell it was taken from (re-running must land there).
    cell: Option<usize>,
    /// What it is, for the scene's metadata (`run DIR cell C` or `params FILE`).
    source: String,
}

/// Reads the elite of `cell` from the results folder `run`.
fn elite(run: &Path, cell: usize) -> anyhow::Result<Policy> {
    let spec_path = run.join("spec.toml");
    let text = std::fs::read_to_string(&spec_path)
        .with_context(|| format!("reading {}", spec_path.display()))?;
    let spec: ExperimentSpec =
        toml::from_str(&text).with_context(|| format!("parsing {}", spec_path.display()))?;
    let elites = read_archive(&ArchiveFiles::in_dir(run), spec.env.spec().param_count())?;
    let Some((_, elite)) = elites.into_iter().find(|(c, _)| *c == cell) else {
        bail!("cell {cell} is empty in {}", run.display());
    };
    Ok(Policy {
        env: spec.env,
        task_seed: spec.task_seed,
        params: elite.params,
        cell: Some(cell),
        source: format!("{} cell {cell}", run.display()),
    })
}

/// Renders the elite of `cell` in the results folder `run` to `outputs` (as `render`
/// does; `replay --render/--scene`).
pub fn render_elite(run: &Path, cell: usize, outputs: &Outputs) -> anyhow::Result<()> {
    render_policy(&elite(run, cell)?, outputs)
}

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    let frames = args.frames.map(usize::from);
    let (policy, default_out) = match (&args.run, &args.params) {
        (Some(run), _) => {
            let Some(cell) = args.cell else {
                bail!("--cell is required with --run (see the `cell` column of archive.csv)");
            };
            let name = match frames {
                Some(_) => format!("filmstrip-cell-{cell}.png"),
                None => format!("render-cell-{cell}.png"),
            };
            (elite(run, cell)?, run.join(name))
        }
        (None, Some(path)) => {
            let Some(env) = args.env else {
                bail!("--env is required with --params");
            };
            let bytes =
                std::fs::read(path).with_context(|| format!("reading {}", path.display()))?;
            let expected = env.spec().param_count();
            let params = poms_proto::unpack_f32(&bytes, expected)
                .with_context(|| format!("{} is not one {env} policy", path.display()))?;
            let policy = Policy {
                env,
                task_seed: args.task_seed,
                params,
                cell: None,
                source: format!("params {}", path.display()),
            };
            (policy, PathBuf::from("render.png"))
        }
        (None, None) => bail!("give --run DIR --cell C, or --env E --params FILE"),
    };
    let outputs = Outputs {
        picture: Some((args.out.unwrap_or(default_out), frames)),
        scene: args.scene,
    };
    render_policy(&policy, &outputs)
}

/// "axis value, ..." of a descriptor.
fn bins(env: EnvKind, evaluation: &Evaluation) -> String {
    env.spec()
        .grid
        .iter()
        .zip(&evaluation.descriptor)
        .map(|(axis, v)| format!("{} {v:.3}", axis.name))
        .collect::<Vec<_>>()
        .join(", ")
}

fn render_policy(policy: &Policy, outputs: &Outputs) -> anyhow::Result<()> {
    let env = policy.env;
    let spec = env.spec();
    let (evaluation, trace) = rollout_traced(&spec, &policy.params, policy.task_seed);
    if evaluation.status != Status::Ok {
        bail!(
            "the rollout ended {:?} after {} steps",
            evaluation.status,
            evaluation.steps
        );
    }
    let (again, scene) = rollout_scene(&spec, &policy.params, policy.task_seed);
    let Some(scene) = scene.filter(|_| again == evaluation) else {
        bail!("reading the scene changed the rollout ({again:?} vs {evaluation:?}): a bug");
    };
    if let Some(cell) = policy.cell {
        let grid = poms_master::archive::GridArchive::new(spec.grid);
        let landed = grid.cell_of(&evaluation.descriptor);
        if landed != Some(cell) {
            bail!(
                "the elite of cell {cell} landed in {landed:?} when re-run: the build's physics differ from the run's"
            );
        }
    }
    let bins = bins(env, &evaluation);
    let title = format!("{env}: {} steps · {bins}", evaluation.steps);
    if let Some((out, frames)) = &outputs.picture {
        match frames {
            Some(frames) => filmstrip_figure(out, &title, &scene, *frames)?,
            None => trajectory_figure(out, &title, &trace, labels(env), Some(&scene))?,
        }
        println!(
            "wrote {} ({} steps; {bins})",
            out.display(),
            evaluation.steps
        );
    }
    if let Some(out) = &outputs.scene {
        let mut metadata = BTreeMap::from([
            ("env".to_owned(), env.name().to_owned()),
            ("policy".to_owned(), policy.source.clone()),
            ("task_seed".to_owned(), policy.task_seed.to_string()),
            ("steps".to_owned(), evaluation.steps.to_string()),
            ("descriptor".to_owned(), bins.clone()),
        ]);
        if let Some(cell) = policy.cell {
            metadata.insert("cell".to_owned(), cell.to_string());
        }
        let summary = write_scene(out, &scene, &metadata)?;
        println!(
            "wrote {} (Foxglove scene: {} states over {:.2} s, {} messages)",
            out.display(),
            summary.states,
            summary.seconds,
            summary.messages
        );
    }
    Ok(())
}

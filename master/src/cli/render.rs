//! `poms-master render`: one rollout of an archived elite (or of a parameter file) drawn as
//! the paths of the env's bodies, so anyone can see the walker walk and the ball fly.

use std::path::PathBuf;

use anyhow::{Context, bail};
use clap::Args;
use poms_envs::{EnvKind, Status, rollout_traced};
use poms_master::config::ExperimentSpec;
use poms_master::output::{ArchiveFiles, read_archive};
use poms_master::report::trajectory::trajectory_figure;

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
    /// Output PNG [default: RUN/render-cell-CELL.png, or render.png].
    #[arg(long)]
    out: Option<PathBuf>,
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

/// Renders the elite of `cell` in the results folder `run` (to `run/render-cell-CELL.png`).
pub fn render_elite(run: &std::path::Path, cell: usize) -> anyhow::Result<()> {
    render(RenderArgs {
        run: Some(run.to_owned()),
        cell: Some(cell),
        params: None,
        env: None,
        task_seed: 0,
        out: None,
    })
}

pub fn render(args: RenderArgs) -> anyhow::Result<()> {
    let (env, task_seed, params, expected_cell, out) = match (&args.run, &args.params) {
        (Some(run), _) => {
            let spec_path = run.join("spec.toml");
            let text = std::fs::read_to_string(&spec_path)
                .with_context(|| format!("reading {}", spec_path.display()))?;
            let spec: ExperimentSpec = toml::from_str(&text)
                .with_context(|| format!("parsing {}", spec_path.display()))?;
            let Some(cell) = args.cell else {
                bail!("--cell is required with --run (see the `cell` column of archive.csv)");
            };
            let elites = read_archive(&ArchiveFiles::in_dir(run), spec.env.spec().param_count())?;
            let Some((_, elite)) = elites.into_iter().find(|(c, _)| *c == cell) else {
                bail!("cell {cell} is empty in {}", run.display());
            };
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| run.join(format!("render-cell-{cell}.png")));
            (spec.env, spec.task_seed, elite.params, Some(cell), out)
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
            let out = args
                .out
                .clone()
                .unwrap_or_else(|| PathBuf::from("render.png"));
            (env, args.task_seed, params, None, out)
        }
        (None, None) => bail!("give --run DIR --cell C, or --env E --params FILE"),
    };
    let spec = env.spec();
    let (evaluation, trace) = rollout_traced(&spec, &params, task_seed);
    if evaluation.status != Status::Ok {
        bail!(
            "the rollout ended {:?} after {} steps",
            evaluation.status,
            evaluation.steps
        );
    }
    let bins: Vec<String> = spec
        .grid
        .iter()
        .zip(&evaluation.descriptor)
        .map(|(axis, v)| format!("{} {v:.3}", axis.name))
        .collect();
    let title = format!("{env}: {} steps · {}", evaluation.steps, bins.join(", "));
    trajectory_figure(&out, &title, &trace, labels(env))?;
    if let Some(cell) = expected_cell {
        let grid = poms_master::archive::GridArchive::new(spec.grid);
        let landed = grid.cell_of(&evaluation.descriptor);
        if landed != Some(cell) {
            bail!(
                "the elite of cell {cell} landed in {landed:?} when re-run: the build's physics differ from the run's"
            );
        }
    }
    println!(
        "wrote {} ({} steps; {})",
        out.display(),
        evaluation.steps,
        bins.join(", ")
    );
    Ok(())
}

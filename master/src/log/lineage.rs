//! Where a run's parameter-space children come from, loop by loop (`poms-master lineage`).
//!
//! A latent method's mixing ratio (`coverage.csv`'s `parameter_space_share`) says how many
//! children were made in parameter space, not why. The log says more: every evaluation
//! names its parent's cell and how it was made, so replaying the archive's insertions
//! tells, for each child, how its parent's elite had been made (sampled at the start, by a
//! latent child or by a parameter-space child) and whether in the same loop (under the
//! model the child was made with) or in an earlier one. Tallied per loop, that separates a
//! ratio that climbs because the refit leaves earlier parameter-space elites off the
//! decoder's image from one that climbs within a loop, parameter-space parents begetting
//! parameter-space children that take cells.
//!
//! Children of an iteration are made from the archive as it was before that iteration's
//! insertions, so insertions are applied at each `/iterations` message, which follows its
//! iteration's evaluations.
//!
//! Whether a refit takes a lineage back onto the decoder's image is the other half: for an
//! autoencoder run, each refit's logged weights re-score the archive it was trained on (the
//! elites' logged parameters as they stood at the loop's start) with the operators' own
//! scoring, against the mean error, the paper's ε_recn.
//!
//! Last, for any run, how large the children the archive took in are against their
//! parents (‖θ‖₂, from the logged parameters of both): an archive that drifts to large
//! policies, as PoMS-no-jacobian's does, shows whether its decoded children outgrow their
//! parents, which the next refit then learns.

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

use poms_proto::{unpack_f32, v1};

use super::{LogError, LogMessage, stream_log_file};
use crate::config::{Algo, ExperimentSpec, Mixing, MixingErrors};
use crate::manifold::autoencoder::Autoencoder;
use crate::operators::learned::{mean, score_rows, squared_distance};
use crate::report::stats::{l2_norm, quantile};

/// How a parent's elite was made, and whether in the child's loop.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum ParentKind {
    /// Sampled from scratch (the initial population, a random-search candidate).
    Initial,
    /// A latent-space child of an earlier loop (another model).
    LatentEarlier,
    /// A parameter-space child of an earlier loop.
    ParameterEarlier,
    /// A latent-space child of the same loop (the same model).
    LatentThisLoop,
    /// A parameter-space child of the same loop.
    ParameterThisLoop,
}

impl ParentKind {
    /// Every kind, in the table's column order.
    pub const ALL: [ParentKind; 5] = [
        ParentKind::Initial,
        ParentKind::LatentEarlier,
        ParentKind::ParameterEarlier,
        ParentKind::LatentThisLoop,
        ParentKind::ParameterThisLoop,
    ];

    fn of(elite: Elite, child_loop: u64) -> Self {
        let earlier = elite.loop_index < child_loop;
        match (elite.origin, earlier) {
            (v1::Origin::ParameterSpace, true) => ParentKind::ParameterEarlier,
            (v1::Origin::ParameterSpace, false) => ParentKind::ParameterThisLoop,
            (v1::Origin::LatentSpace, true) => ParentKind::LatentEarlier,
            (v1::Origin::LatentSpace, false) => ParentKind::LatentThisLoop,
            (v1::Origin::Fresh | v1::Origin::Unspecified, _) => ParentKind::Initial,
        }
    }

    fn index(self) -> usize {
        self as usize
    }

    /// The column heading.
    pub fn heading(self) -> &'static str {
        match self {
            ParentKind::Initial => "initial",
            ParentKind::LatentEarlier => "latent, earlier loop",
            ParentKind::ParameterEarlier => "parameter, earlier loop",
            ParentKind::LatentThisLoop => "latent, this loop",
            ParentKind::ParameterThisLoop => "parameter, this loop",
        }
    }
}

/// Children counted two ways: all of them, and those made in parameter space.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq)]
pub struct Split {
    /// Children.
    pub children: u64,
    /// Of which made in parameter space.
    pub in_parameter_space: u64,
}

impl Split {
    fn add(&mut self, in_parameter_space: bool) {
        self.children += 1;
        self.in_parameter_space += u64::from(in_parameter_space);
    }

    /// The children of all of `splits`.
    fn sum(splits: &[Split]) -> Split {
        splits.iter().fold(Split::default(), |sum, s| Split {
            children: sum.children + s.children,
            in_parameter_space: sum.in_parameter_space + s.in_parameter_space,
        })
    }

    /// The share made in parameter space (`None` without children).
    pub fn share(&self) -> Option<f64> {
        (self.children > 0).then(|| self.in_parameter_space as f64 / self.children as f64)
    }
}

/// One loop's tallies (mutated children only: fresh candidates have no parent).
#[derive(Debug, Clone, Default, PartialEq)]
pub struct LoopLineage {
    /// The loop (0 is the initial population, which has no mutated children).
    pub loop_index: u64,
    /// By the kind of the parent's elite ([`ParentKind::ALL`] order).
    pub by_parent: [Split; 5],
    /// One per iteration of the loop, in order.
    pub by_iteration: Vec<Split>,
    /// Children that filled an empty cell, latent ones then parameter-space ones.
    pub new_cells: [u64; 2],
    /// Children, latent ones then parameter-space ones.
    pub children: [u64; 2],
    /// The archive of the refit that opened the loop, re-scored under its model (an
    /// autoencoder run whose log holds the weights and the policies).
    pub at_refit: Option<RefitErrors>,
    /// Mutated children the archive took in whose parent's parameters the log holds,
    /// latent ones then parameter-space ones.
    pub inserted_sizes: [Vec<ChildSize>; 2],
}

/// How large an inserted child is, against the parent it was made from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChildSize {
    /// ‖child‖₂.
    pub norm: f64,
    /// ‖child‖₂ / ‖parent‖₂: above 1, children outgrow their parents.
    pub ratio: f64,
    /// ‖child − parent‖₂: the length of the step the operator took.
    pub step: f64,
}

impl ChildSize {
    fn of(child: &[f32], parent: &[f32]) -> Self {
        let norm = l2_norm(child);
        ChildSize {
            norm,
            ratio: norm / l2_norm(parent),
            step: squared_distance(child, parent).sqrt(),
        }
    }
}

/// A refit's training archive under the refit's model.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct RefitErrors {
    /// The archive's mean squared reconstruction error: ε_recn of the paper's rule.
    pub threshold: f64,
    /// By how the elite was made: sampled at the start, a latent child, a parameter-space
    /// child.
    pub by_maker: [ErrorSplit; 3],
    /// Mutated children of the loop's first iteration (made from exactly this archive);
    /// 0 when the run does not pick branches by these errors (DDE, latent-only mixing,
    /// the authors' `at-insertion` errors).
    pub first_children: u64,
    /// Of which made on the branch their parent's re-scored error gives (latent below ε,
    /// parameter space at or above): all of them under the paper's rule, and fewer under
    /// the authors' (`at-insertion`), whose errors are not these.
    pub as_predicted: u64,
}

/// Elites' squared reconstruction errors against a threshold.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct ErrorSplit {
    /// Elites.
    pub elites: u64,
    /// Of which above the threshold (their children are made in parameter space).
    pub above: u64,
    /// Sum of their squared errors.
    pub error_sum: f64,
}

impl ErrorSplit {
    /// Mean squared error (`None` without elites).
    pub fn mean(&self) -> Option<f64> {
        (self.elites > 0).then(|| self.error_sum / self.elites as f64)
    }
}

impl LoopLineage {
    /// All the loop's mutated children.
    pub fn total(&self) -> Split {
        Split::sum(&self.by_iteration)
    }

    /// The parameter-space share over each quarter of the loop's iterations (fewer than
    /// four when the loop has fewer iterations).
    pub fn quarters(&self) -> Vec<Option<f64>> {
        let n = self.by_iteration.len();
        let parts = n.min(4);
        (0..parts)
            .map(|part| {
                let range = part * n / parts..(part + 1) * n / parts;
                Split::sum(&self.by_iteration[range]).share()
            })
            .collect()
    }

    /// New cells per child made in latent space and per child made in parameter space.
    pub fn new_cell_rates(&self) -> [Option<f64>; 2] {
        [0, 1].map(|i| {
            (self.children[i] > 0).then(|| self.new_cells[i] as f64 / self.children[i] as f64)
        })
    }
}

/// What [`lineage`] found in a log.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Lineage {
    /// The run's algorithm and environment, from `/spec`.
    pub algo: String,
    /// See `algo`.
    pub env: String,
    /// Loops with mutated children, ascending.
    pub loops: Vec<LoopLineage>,
    /// Children whose parent cell held no elite by the log's insertions (a log that does
    /// not start at evaluation 0, say); counted nowhere else.
    pub unplaced_parents: u64,
    /// Refits in the log that were not re-scored (PCA; a log without the weights or the
    /// elites' parameters).
    pub refits_not_rescored: u64,
    /// Why reading stopped early, if it did (everything before was tallied).
    pub damage: Option<String>,
}

/// An archive elite as the tally needs it.
#[derive(Debug, Clone, Copy)]
struct Elite {
    origin: v1::Origin,
    loop_index: u64,
}

/// The autoencoder's sizes: parameters, hidden width, code width; and whether the run
/// picks branches by these errors (the paper's rule: region mixing, errors re-scored).
#[derive(Debug, Clone, Copy)]
struct Shape {
    params: usize,
    hidden: usize,
    latent: usize,
    branches_by_rescored_errors: bool,
}

/// Replays insertions and tallies children (see the module docs).
#[derive(Debug, Default)]
struct Tally {
    elites: HashMap<u64, Elite>,
    /// Inserted elites: (cell, elite, evaluation id), applied at the iteration's end.
    pending: Vec<(u64, Elite, u64)>,
    loops: BTreeMap<u64, LoopLineage>,
    iteration_open: bool,
    unplaced_parents: u64,
    /// Set for a run with an autoencoder: then refits are re-scored.
    shape: Option<Shape>,
    /// The policies' width, from `/spec`: then the elites' parameters are kept.
    param_count: Option<usize>,
    /// This iteration's logged policies by evaluation id.
    policies: HashMap<u64, Vec<f32>>,
    /// This iteration's mutated children by evaluation id: their loop, parent cell and
    /// side (0 latent, 1 parameter space), for sizing them against their parents.
    children: HashMap<u64, (u64, u64, usize)>,
    /// The elites' parameters by cell (when logged).
    params: HashMap<u64, Vec<f32>>,
    /// The loop of the latest evaluation.
    current_loop: u64,
    /// The latest re-scored refit's loop and, per cell, whether its elite is at or above ε:
    /// the branch each child of that loop's first iteration should take.
    prediction: Option<(u64, HashMap<u64, bool>)>,
    /// Whether the current iteration is its loop's first.
    in_first_iteration: bool,
    refits_not_rescored: u64,
}

impl Tally {
    fn spec(&mut self, record: &v1::ExperimentSpecRecord) {
        self.param_count = Some(record.param_count as usize);
        let Ok(spec) = ExperimentSpec::from_toml(&record.spec_toml) else {
            return;
        };
        if spec.algo.uses_manifold() {
            let settings = spec.manifold_settings();
            self.shape = Some(Shape {
                params: record.param_count as usize,
                hidden: settings.hidden_size,
                latent: settings.latent_size,
                branches_by_rescored_errors: spec.algo != Algo::Dde
                    && settings.mixing == Mixing::Region
                    && settings.mixing_errors == MixingErrors::Rescored,
            });
        }
    }

    fn policy(&mut self, record: v1::PolicyRecord) {
        let Some(param_count) = self.param_count else {
            return;
        };
        if record.inserted
            && let Ok(params) = unpack_f32(&record.params, param_count)
        {
            if let Some(&(loop_index, parent, side)) = self.children.get(&record.evaluation_id)
                && let Some(parent_params) = self.params.get(&parent)
            {
                let size = ChildSize::of(&params, parent_params);
                loop_entry(&mut self.loops, loop_index).inserted_sizes[side].push(size);
            }
            self.policies.insert(record.evaluation_id, params);
        }
    }

    fn evaluation(&mut self, record: &v1::EvaluationRecord) {
        let origin = record.origin();
        let loop_index = record.r#loop;
        if loop_index > self.current_loop {
            self.current_loop = loop_index;
            self.in_first_iteration = true;
        }
        if let Some(parent) = record.parent_cell {
            let in_parameter_space = origin == v1::Origin::ParameterSpace;
            let tally = loop_entry(&mut self.loops, loop_index);
            if !self.iteration_open {
                tally.by_iteration.push(Split::default());
                self.iteration_open = true;
            }
            if let Some(split) = tally.by_iteration.last_mut() {
                split.add(in_parameter_space);
            }
            if self.in_first_iteration
                && let Some((predicted_loop, above)) = &self.prediction
                && *predicted_loop == loop_index
                && let Some(refit) = tally.at_refit.as_mut()
            {
                refit.first_children += 1;
                refit.as_predicted += u64::from(above.get(&parent) == Some(&in_parameter_space));
            }
            let side = usize::from(in_parameter_space);
            tally.children[side] += 1;
            if self.param_count.is_some() {
                self.children
                    .insert(record.evaluation_id, (loop_index, parent, side));
            }
            if record.outcome() == v1::InsertionOutcome::NewCell {
                tally.new_cells[side] += 1;
            }
            match self.elites.get(&parent) {
                Some(elite) => tally.by_parent[ParentKind::of(*elite, loop_index).index()]
                    .add(in_parameter_space),
                None => self.unplaced_parents += 1,
            }
        }
        let inserted = matches!(
            record.outcome(),
            v1::InsertionOutcome::NewCell | v1::InsertionOutcome::Replaced
        );
        if let (true, Some(cell)) = (inserted, record.cell) {
            let elite = Elite { origin, loop_index };
            self.pending.push((cell, elite, record.evaluation_id));
        }
    }

    fn iteration_end(&mut self) {
        for (cell, elite, id) in self.pending.drain(..) {
            self.elites.insert(cell, elite);
            match self.policies.remove(&id) {
                Some(params) => self.params.insert(cell, params),
                None => self.params.remove(&cell),
            };
        }
        self.policies.clear();
        self.children.clear();
        self.iteration_open = false;
        self.in_first_iteration = false;
    }

    /// Re-scores, under the weights of the refit that opens loop `record.loop`, the archive
    /// it trained on: the archive as it stands, since the log writes a refit after the last
    /// iteration of the loop before and before any evaluation of its own loop (a log in any
    /// other order is not re-scored).
    fn refit(&mut self, record: &v1::ManifoldRefit) {
        if !self.rescore(record) {
            self.refits_not_rescored += 1;
        }
    }

    /// [`Tally::refit`]; false when the refit cannot be re-scored.
    fn rescore(&mut self, record: &v1::ManifoldRefit) -> bool {
        let loop_index = record.r#loop;
        let Some(shape) = self.shape else {
            return false;
        };
        if loop_index <= self.current_loop || !self.pending.is_empty() || self.elites.is_empty() {
            return false;
        }
        let weight_count = record.weights.len() / 4;
        let Some(ae) = unpack_f32(&record.weights, weight_count)
            .ok()
            .and_then(|w| {
                Autoencoder::from_flat_weights(&w, shape.params, shape.hidden, shape.latent)
            })
        else {
            return false;
        };
        // Cell order, the operators' order, so that ε is summed as they sum it.
        let mut cells: Vec<u64> = self.elites.keys().copied().collect();
        cells.sort_unstable();
        let Some(rows) = cells
            .iter()
            .map(|cell| self.params.get(cell).map(Vec::as_slice))
            .collect::<Option<Vec<&[f32]>>>()
        else {
            return false;
        };
        let errors: Vec<f64> = score_rows(&ae, &rows)
            .into_iter()
            .map(|code| code.squared_error)
            .collect();
        let threshold = mean(errors.iter().copied());
        let mut by_maker = [ErrorSplit::default(); 3];
        let mut above = HashMap::with_capacity(cells.len());
        for (cell, error) in cells.iter().zip(&errors) {
            // Every elite is of an earlier loop than the one the refit opens: the first
            // three kinds, which index `by_maker`.
            let split = &mut by_maker[ParentKind::of(self.elites[cell], loop_index).index()];
            split.elites += 1;
            split.above += u64::from(*error >= threshold);
            split.error_sum += error;
            above.insert(*cell, *error >= threshold);
        }
        self.prediction = shape
            .branches_by_rescored_errors
            .then_some((loop_index, above));
        loop_entry(&mut self.loops, loop_index).at_refit = Some(RefitErrors {
            threshold,
            by_maker,
            first_children: 0,
            as_predicted: 0,
        });
        true
    }
}

/// `loop_index`'s tallies, made empty the first time.
fn loop_entry(loops: &mut BTreeMap<u64, LoopLineage>, loop_index: u64) -> &mut LoopLineage {
    loops.entry(loop_index).or_insert_with(|| LoopLineage {
        loop_index,
        ..LoopLineage::default()
    })
}

/// Tallies the log at `path`, streamed: it holds one entry per filled cell (with the elite's
/// parameters, for an autoencoder run) and one iteration's policies.
pub fn lineage(path: &Path) -> Result<Lineage, LogError> {
    let mut tally = Tally::default();
    let mut spec = None;
    let end = stream_log_file::<LogError>(path, |message| {
        match message {
            LogMessage::Spec(record) => {
                if spec.is_none() {
                    tally.spec(&record);
                    spec = Some(record);
                }
            }
            LogMessage::Evaluation(record) => tally.evaluation(&record),
            LogMessage::Policy(record) => tally.policy(record),
            LogMessage::Iteration(_) => tally.iteration_end(),
            LogMessage::Refit(record) => tally.refit(&record),
        }
        Ok(())
    })?;
    let Some(spec) = spec else {
        return Err(LogError::NotPomsLog(match end.damage {
            Some(damage) => format!("no experiment spec could be read ({damage})"),
            None => "it has no /spec message".to_owned(),
        }));
    };
    Ok(Lineage {
        algo: spec.algo,
        env: spec.env,
        loops: tally.loops.into_values().collect(),
        unplaced_parents: tally.unplaced_parents,
        refits_not_rescored: tally.refits_not_rescored,
        damage: end.damage,
    })
}

fn share(value: Option<f64>) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{v:.3}"))
}

/// A table cell: `–` when it counts nothing, else `text`.
fn cell(count: u64, text: impl FnOnce() -> String) -> String {
    if count == 0 { "–".to_owned() } else { text() }
}

/// `1234567` as `1,234,567`.
fn grouped(n: u64) -> String {
    let digits = n.to_string();
    let mut out = String::new();
    for (i, digit) in digits.chars().enumerate() {
        if i > 0 && (digits.len() - i).is_multiple_of(3) {
            out.push(',');
        }
        out.push(digit);
    }
    out
}

/// The markdown report: a sentence on how to read it, then one row per loop.
impl fmt::Display for Lineage {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        writeln!(
            f,
            "# Lineage of parameter-space children: {} on {}\n",
            self.algo, self.env
        )?;
        if self.loops.is_empty() {
            writeln!(f, "The log holds no mutated children: nothing to tabulate.")?;
            return self.write_damage(f);
        }
        writeln!(
            f,
            "Per loop: its mutated children and the share made in parameter space (over the \
             whole loop, then over each quarter of its iterations); then, by how the \
             parent's elite was made, how many children such parents had and the share of \
             them made in parameter space (\"this loop\": under the model the child was made \
             with); then new cells per child, latent / parameter space.\n"
        )?;
        write!(
            f,
            "| loop | mutated children | in parameter space | by quarter |"
        )?;
        for kind in ParentKind::ALL {
            write!(f, " parent {} |", kind.heading())?;
        }
        writeln!(f, " new cells per child |")?;
        writeln!(
            f,
            "|---:|---:|---:|---|{}---|",
            "---:|".repeat(ParentKind::ALL.len())
        )?;
        for lineage in &self.loops {
            let total = lineage.total();
            let quarters: Vec<String> = lineage.quarters().into_iter().map(share).collect();
            write!(
                f,
                "| {} | {} | {} | {} |",
                lineage.loop_index,
                grouped(total.children),
                share(total.share()),
                quarters.join(" → ")
            )?;
            for split in &lineage.by_parent {
                let text = cell(split.children, || {
                    format!("{} · {}", grouped(split.children), share(split.share()))
                });
                write!(f, " {text} |")?;
            }
            let [latent, parameter] = lineage.new_cell_rates();
            let rate = |r: Option<f64>| r.map_or_else(|| "–".to_owned(), |r| format!("{r:.4}"));
            writeln!(f, " {} / {} |", rate(latent), rate(parameter))?;
        }
        if self.unplaced_parents > 0 {
            writeln!(
                f,
                "\n{} children name a parent cell that held no elite by the log's own \
                 insertions (does the log start at evaluation 0?); they count in the totals \
                 but under no parent kind.",
                grouped(self.unplaced_parents)
            )?;
        }
        self.write_refits(f)?;
        self.write_sizes(f)?;
        self.write_damage(f)
    }
}

impl Lineage {
    fn write_refits(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        let refits: Vec<(u64, &RefitErrors)> = self
            .loops
            .iter()
            .filter_map(|l| Some((l.loop_index, l.at_refit.as_ref()?)))
            .collect();
        if self.refits_not_rescored > 0 {
            writeln!(
                f,
                "\n{} refits were not re-scored (PCA, or a log without the refit's weights or \
                 the elites' parameters).",
                grouped(self.refits_not_rescored)
            )?;
        }
        if refits.is_empty() {
            return Ok(());
        }
        writeln!(
            f,
            "\nAt each refit, the archive it trained on under its model: ε, the archive's mean \
             squared reconstruction error (the paper's ε_recn); then, by how each elite was \
             made, how many elites, their mean squared error and the share of them at or above \
             ε (whose children go to parameter space under the paper's rule); last, how \
             many of the loop's first iteration's children took the branch these errors \
             give (all of them, as the run picks branches by these errors; – for a run that \
             does not: DDE, latent-only mixing, `at-insertion` errors).\n"
        )?;
        writeln!(
            f,
            "| loop | policies | ε | initial | latent children | parameter-space children | \
             first iteration as predicted |"
        )?;
        writeln!(f, "|---:|---:|---:|---:|---:|---:|---:|")?;
        for (loop_index, refit) in refits {
            let policies: u64 = refit.by_maker.iter().map(|s| s.elites).sum();
            write!(
                f,
                "| {loop_index} | {} | {:.2} |",
                grouped(policies),
                refit.threshold
            )?;
            for split in &refit.by_maker {
                // `mean` is `None` exactly when the split has no elites: the empty cell.
                let text = split.mean().map_or_else(
                    || "–".to_owned(),
                    |mean| {
                        format!(
                            "{} · {mean:.2} · {}",
                            grouped(split.elites),
                            share(Some(split.above as f64 / split.elites as f64))
                        )
                    },
                );
                write!(f, " {text} |")?;
            }
            let checked = cell(refit.first_children, || {
                format!(
                    "{} of {}",
                    grouped(refit.as_predicted),
                    grouped(refit.first_children)
                )
            });
            writeln!(f, " {checked} |")?;
        }
        Ok(())
    }

    fn write_sizes(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        if self
            .loops
            .iter()
            .all(|l| l.inserted_sizes.iter().all(Vec::is_empty))
        {
            return Ok(());
        }
        writeln!(
            f,
            "\nThe children the archive took in, latent ones and parameter-space ones: how \
             many, their median ‖θ‖₂, the median over them of ‖θ‖₂ / ‖parent's θ‖₂ (above \
             1: they outgrow the elites they were made from) and their median step \
             ‖θ − parent's θ‖₂ (how far the operator moved them).\n"
        )?;
        writeln!(
            f,
            "| loop | latent: inserted · median ‖θ‖₂ · median ratio to parent · median step | \
             parameter space: inserted · median ‖θ‖₂ · median ratio to parent · median step |"
        )?;
        writeln!(f, "|---:|---:|---:|")?;
        for lineage in &self.loops {
            write!(f, "| {} |", lineage.loop_index)?;
            for sizes in &lineage.inserted_sizes {
                let median = |values: Vec<f64>| quantile(&values, 0.5);
                let norms = median(sizes.iter().map(|s| s.norm).collect());
                let ratios = median(sizes.iter().map(|s| s.ratio).collect());
                let steps = median(sizes.iter().map(|s| s.step).collect());
                let text = match (norms, ratios, steps) {
                    (Some(norm), Some(ratio), Some(step)) => format!(
                        "{} · {norm:.1} · {ratio:.3} · {step:.3}",
                        grouped(sizes.len() as u64)
                    ),
                    _ => "–".to_owned(),
                };
                write!(f, " {text} |")?;
            }
            writeln!(f)?;
        }
        Ok(())
    }

    fn write_damage(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        match &self.damage {
            Some(damage) => writeln!(
                f,
                "\nThe log stops early ({damage}): the tally covers what comes before."
            ),
            None => Ok(()),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(
        loop_index: u64,
        parent: Option<u64>,
        origin: v1::Origin,
        cell: u64,
        outcome: v1::InsertionOutcome,
    ) -> v1::EvaluationRecord {
        v1::EvaluationRecord {
            r#loop: loop_index,
            parent_cell: parent,
            origin: origin as i32,
            cell: Some(cell),
            outcome: outcome as i32,
            ..Default::default()
        }
    }

    use v1::InsertionOutcome::{Kept, NewCell, Replaced};
    use v1::Origin::{Fresh, LatentSpace, ParameterSpace};

    #[test]
    fn parents_are_classed_by_the_archive_before_their_childs_iteration() {
        let mut tally = Tally::default();
        // Loop 0: two fresh elites in cells 0 and 1.
        tally.evaluation(&record(0, None, Fresh, 0, NewCell));
        tally.evaluation(&record(0, None, Fresh, 1, NewCell));
        tally.iteration_end();
        // Loop 1, iteration 1: a parameter-space child of cell 0 takes cell 2; in the same
        // iteration a child of cell 2 would still see it empty (no elite yet).
        tally.evaluation(&record(1, Some(0), ParameterSpace, 2, NewCell));
        tally.evaluation(&record(1, Some(2), LatentSpace, 3, Kept));
        tally.iteration_end();
        // Iteration 2: cell 2's elite is a parameter-space child of this loop.
        tally.evaluation(&record(1, Some(2), ParameterSpace, 1, Replaced));
        tally.evaluation(&record(1, Some(1), LatentSpace, 1, Kept));
        tally.iteration_end();
        // Loop 2: both are now of an earlier loop.
        tally.evaluation(&record(2, Some(2), ParameterSpace, 4, NewCell));
        tally.evaluation(&record(2, Some(0), LatentSpace, 0, Replaced));
        tally.iteration_end();
        tally.evaluation(&record(2, Some(0), LatentSpace, 5, Kept));
        tally.iteration_end();

        assert_eq!(tally.unplaced_parents, 1);
        let loop1 = &tally.loops[&1];
        let split = |p: u64, c: u64| Split {
            children: c,
            in_parameter_space: p,
        };
        // Cell 1 was replaced in iteration 2, after its elite (fresh) had been picked.
        assert_eq!(loop1.by_parent[ParentKind::Initial.index()], split(1, 2));
        assert_eq!(
            loop1.by_parent[ParentKind::ParameterThisLoop.index()],
            split(1, 1)
        );
        assert_eq!(loop1.by_iteration, vec![split(1, 2), split(1, 2)]);
        assert_eq!(loop1.children, [2, 2]);
        assert_eq!(loop1.new_cells, [0, 1]);
        let loop2 = &tally.loops[&2];
        assert_eq!(
            loop2.by_parent[ParentKind::ParameterEarlier.index()],
            split(1, 1)
        );
        assert_eq!(loop2.by_parent[ParentKind::Initial.index()], split(0, 1));
        assert_eq!(
            loop2.by_parent[ParentKind::LatentEarlier.index()],
            Split::default()
        );
        assert_eq!(
            loop2.by_parent[ParentKind::LatentThisLoop.index()],
            split(0, 1)
        );
        assert_eq!(loop2.quarters(), vec![Some(0.5), Some(0.0)]);
    }

    #[test]
    fn a_real_runs_tally_agrees_with_what_the_run_did() {
        use crate::config::{Algo, ExperimentSpec};
        use crate::driver::Experiment;
        use crate::evaluator::LocalPool;

        let temp = tempfile::tempdir().expect("temp dir");
        let dir = temp.path().join("run");
        crate::results::prepare_dir(&dir, false).expect("prepared");
        let mut experiment =
            Experiment::new(ExperimentSpec::tiny(Algo::Poms, 500, 4, 2)).expect("valid");
        crate::results::run_into(&mut experiment, &mut LocalPool::new(1), &dir, &mut ())
            .expect("runs");
        let log = dir.join(super::super::LOG_FILE);
        let lineage = lineage(&log).expect("tallied");
        assert_eq!(
            (lineage.algo.as_str(), lineage.env.as_str()),
            ("poms", "striker2d")
        );
        assert_eq!(lineage.unplaced_parents, 0);
        assert_eq!(lineage.refits_not_rescored, 0);
        assert!(lineage.damage.is_none());

        // Every iteration's share is the one the driver logged, in order.
        let contents = super::super::read_log_file(&log).expect("read");
        let logged: Vec<f64> = contents
            .iterations
            .iter()
            .filter_map(|m| m.parameter_space_share)
            .collect();
        let tallied: Vec<f64> = lineage
            .loops
            .iter()
            .flat_map(|l| l.by_iteration.iter().filter_map(Split::share))
            .collect();
        assert_eq!(tallied, logged);
        assert_eq!(lineage.loops.first().map(|l| l.loop_index), Some(1));
        for l in &lineage.loops {
            let by_parent: u64 = l.by_parent.iter().map(|s| s.children).sum();
            assert_eq!(by_parent, l.total().children, "loop {}", l.loop_index);
            assert_eq!(l.children.iter().sum::<u64>(), l.total().children);
        }
        // 400 mutated children in batches of 50, loops of 2 iterations.
        let children: u64 = lineage.loops.iter().map(|l| l.total().children).sum();
        assert_eq!((children, lineage.loops.len()), (400, 4));
        assert!(lineage.to_string().contains("| 4 | 100 |"));
        // Every loop's refit re-scored: its archive is what the loop started from, and the
        // first iteration's children took the branches the paper's rule gives them.
        for l in &lineage.loops {
            let refit = l.at_refit.as_ref().expect("re-scored");
            assert_eq!(refit.first_children, 50, "loop {}", l.loop_index);
            assert_eq!(
                refit.as_predicted, refit.first_children,
                "loop {}",
                l.loop_index
            );
            let elites: u64 = refit.by_maker.iter().map(|s| s.elites).sum();
            assert!(elites > 0);
        }
        assert!(lineage.to_string().contains("| 50 of 50 |"));
        // Every mutated child the archive took in is sized against its parent, on its side.
        for side in [v1::Origin::LatentSpace, v1::Origin::ParameterSpace] {
            let inserted = contents
                .evaluations
                .iter()
                .filter(|e| {
                    e.parent_cell.is_some()
                        && e.origin() == side
                        && matches!(e.outcome(), NewCell | Replaced)
                })
                .count();
            let index = usize::from(side == v1::Origin::ParameterSpace);
            let sized: usize = lineage
                .loops
                .iter()
                .map(|l| l.inserted_sizes[index].len())
                .sum();
            assert_eq!(sized, inserted, "{side:?}");
        }
        assert!(lineage.to_string().contains("median ratio to parent"));
    }

    #[test]
    fn inserted_children_are_sized_against_the_parent_they_were_made_from() {
        let mut tally = Tally {
            param_count: Some(2),
            ..Tally::default()
        };
        let policy = |id: u64, cell: u64, params: [f32; 2]| v1::PolicyRecord {
            evaluation_id: id,
            cell: Some(cell),
            inserted: true,
            params: {
                let mut bytes = Vec::new();
                poms_proto::pack_f32(&params, &mut bytes);
                bytes
            },
        };
        let with_id = |id: u64, record: v1::EvaluationRecord| v1::EvaluationRecord {
            evaluation_id: id,
            ..record
        };
        // Loop 0: an elite of norm 5 in cell 0.
        tally.evaluation(&with_id(0, record(0, None, Fresh, 0, NewCell)));
        tally.policy(policy(0, 0, [3.0, 4.0]));
        tally.iteration_end();
        // Loop 1: a latent child of it twice its size takes cell 1, a parameter-space child
        // half its size replaces it; one kept child is not sized.
        tally.evaluation(&with_id(1, record(1, Some(0), LatentSpace, 1, NewCell)));
        tally.policy(policy(1, 1, [6.0, 8.0]));
        tally.evaluation(&with_id(2, record(1, Some(0), ParameterSpace, 0, Replaced)));
        tally.policy(policy(2, 0, [1.5, 2.0]));
        tally.evaluation(&with_id(3, record(1, Some(0), LatentSpace, 0, Kept)));
        tally.iteration_end();
        // Iteration 2: a child of cell 0 is sized against the replacement (norm 2.5).
        tally.evaluation(&with_id(4, record(1, Some(0), LatentSpace, 2, NewCell)));
        tally.policy(policy(4, 2, [0.0, 5.0]));
        tally.iteration_end();
        let sizes = &tally.loops[&1].inserted_sizes;
        let size = |s: &ChildSize| (s.norm, s.ratio, s.step);
        let step_from_replacement = (1.5f64 * 1.5 + 3.0 * 3.0).sqrt();
        assert_eq!(
            sizes[0].iter().map(size).collect::<Vec<_>>(),
            vec![(10.0, 2.0, 5.0), (5.0, 2.0, step_from_replacement)]
        );
        assert_eq!(
            sizes[1].iter().map(size).collect::<Vec<_>>(),
            vec![(2.5, 0.5, 2.5)]
        );
        let table = Lineage {
            loops: tally.loops.into_values().collect(),
            ..Lineage::default()
        }
        .to_string();
        // Latent: ratios 2 and 2, norms 10 and 5 (median 7.5), steps 5 and √11.25 (median
        // 4.177).
        assert!(
            table.contains("| 1 | 2 · 7.5 · 2.000 · 4.177 | 1 · 2.5 · 0.500 · 2.500 |"),
            "{table}"
        );
    }

    #[test]
    fn quarters_split_the_iterations_evenly() {
        let lineage = LoopLineage {
            by_iteration: (0..8)
                .map(|i| Split {
                    children: 10,
                    in_parameter_space: i,
                })
                .collect(),
            ..LoopLineage::default()
        };
        let quarters: Vec<f64> = lineage.quarters().into_iter().flatten().collect();
        assert_eq!(quarters, vec![0.05, 0.25, 0.45, 0.65]);
        assert_eq!(lineage.total().in_parameter_space, 28);
    }

    #[test]
    fn counts_are_grouped_by_thousands() {
        assert_eq!(grouped(0), "0");
        assert_eq!(grouped(999), "999");
        assert_eq!(grouped(1000), "1,000");
        assert_eq!(grouped(19_793), "19,793");
        assert_eq!(grouped(1_234_567), "1,234,567");
    }
}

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

use std::collections::{BTreeMap, HashMap};
use std::fmt;
use std::path::Path;

use poms_proto::v1;

use super::{LogError, LogMessage, stream_log_file};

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
}

impl LoopLineage {
    /// All the loop's mutated children.
    pub fn total(&self) -> Split {
        self.by_iteration
            .iter()
            .fold(Split::default(), |sum, s| Split {
                children: sum.children + s.children,
                in_parameter_space: sum.in_parameter_space + s.in_parameter_space,
            })
    }

    /// The parameter-space share over each quarter of the loop's iterations (fewer than
    /// four when the loop has fewer iterations).
    pub fn quarters(&self) -> Vec<Option<f64>> {
        let n = self.by_iteration.len();
        let parts = n.min(4);
        (0..parts)
            .map(|part| {
                let range = part * n / parts..(part + 1) * n / parts;
                let sum = self.by_iteration[range]
                    .iter()
                    .fold(Split::default(), |sum, s| Split {
                        children: sum.children + s.children,
                        in_parameter_space: sum.in_parameter_space + s.in_parameter_space,
                    });
                sum.share()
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
    /// Why reading stopped early, if it did (everything before was tallied).
    pub damage: Option<String>,
}

/// An archive elite as the tally needs it.
#[derive(Debug, Clone, Copy)]
struct Elite {
    origin: v1::Origin,
    loop_index: u64,
}

/// Replays insertions and tallies children (see the module docs).
#[derive(Debug, Default)]
struct Tally {
    elites: HashMap<u64, Elite>,
    pending: Vec<(u64, Elite)>,
    loops: BTreeMap<u64, LoopLineage>,
    iteration_open: bool,
    unplaced_parents: u64,
}

impl Tally {
    fn evaluation(&mut self, record: &v1::EvaluationRecord) {
        let origin = record.origin();
        let loop_index = record.r#loop;
        if let Some(parent) = record.parent_cell {
            let in_parameter_space = origin == v1::Origin::ParameterSpace;
            let tally = self.loops.entry(loop_index).or_insert_with(|| LoopLineage {
                loop_index,
                ..LoopLineage::default()
            });
            if !self.iteration_open {
                tally.by_iteration.push(Split::default());
                self.iteration_open = true;
            }
            if let Some(split) = tally.by_iteration.last_mut() {
                split.add(in_parameter_space);
            }
            let side = usize::from(in_parameter_space);
            tally.children[side] += 1;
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
            self.pending.push((cell, Elite { origin, loop_index }));
        }
    }

    fn iteration_end(&mut self) {
        self.elites.extend(self.pending.drain(..));
        self.iteration_open = false;
    }
}

/// Tallies the log at `path` (streamed: constant memory but for one entry per filled cell).
pub fn lineage(path: &Path) -> Result<Lineage, LogError> {
    let mut tally = Tally::default();
    let mut spec = None;
    let end = stream_log_file::<LogError>(path, |message| {
        match message {
            LogMessage::Spec(record) => {
                spec.get_or_insert(record);
            }
            LogMessage::Evaluation(record) => tally.evaluation(&record),
            LogMessage::Iteration(_) => tally.iteration_end(),
            LogMessage::Policy(_) | LogMessage::Refit(_) => {}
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
        damage: end.damage,
    })
}

fn share(value: Option<f64>) -> String {
    value.map_or_else(|| "–".to_owned(), |v| format!("{v:.3}"))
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
                if split.children == 0 {
                    write!(f, " – |")?;
                } else {
                    write!(
                        f,
                        " {} · {} |",
                        grouped(split.children),
                        share(split.share())
                    )?;
                }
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
        self.write_damage(f)
    }
}

impl Lineage {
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
    fn a_real_runs_tally_agrees_with_its_logged_mixing_ratio() {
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
        assert!(lineage.damage.is_none());

        // Every iteration's share is the one the driver logged, in order.
        let logged: Vec<f64> = super::super::read_log_file(&log)
            .expect("read")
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

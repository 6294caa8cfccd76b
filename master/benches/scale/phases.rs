//! Where one experiment's rollout phases go, on the slots' own clock: what the service
//! adds between a batch's first chunk arriving and its last answer leaving.
//!
//! The slots log each chunk's id, size, arrival, answer and simulated work. One
//! experiment's batches are cut into chunks of consecutive ids, so with every batch of
//! `batch` policies (the paper's schedule: the initial population too) the chunks in id
//! order fall into batches by their running count. Per batch, its phase: its span (first
//! arrival to last answer), the makespan of the same chunks on ideal slots (each taking
//! the next chunk, in id order, the instant it is free, with no message costs), how long
//! the first round took to arrive (the first `slots` chunks: the dispatcher's fan-out),
//! and how long a worker waited for its next chunk after answering one (the round trip
//! through the master; 0 for a chunk sent ahead). Medians over the phases. Only `single`
//! asks for them: in a sweep the experiments' chunks interleave.

/// One chunk, in seconds since the bench's origin.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ChunkTimes {
    /// Its batch id (the dispatcher's, consecutive within a submission).
    pub id: u64,
    /// Policies in it.
    pub count: usize,
    /// The worker connection (a slot, or a worker of several threads).
    pub worker: usize,
    pub arrived: f64,
    pub answered: f64,
    /// Simulated rollout seconds of its policies.
    pub work: f64,
}

/// Medians over the phases, seconds.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Phases {
    pub count: usize,
    /// First chunk's arrival to the last answer.
    pub span: f64,
    /// The same chunks on ideal slots.
    pub ideal: f64,
    /// First arrival to the arrival of the `slots`-th chunk (or the phase's last).
    pub first_round: f64,
    /// A worker's answer to its next chunk's arrival, in the same phase (0 when the
    /// chunk was already there: sent ahead).
    pub refill: f64,
}

impl Phases {
    /// The child's `PHASES` line.
    pub fn to_line(self) -> String {
        format!(
            "PHASES {} {:.9} {:.9} {:.9} {:.9}",
            self.count, self.span, self.ideal, self.first_round, self.refill
        )
    }

    /// Reads [`Self::to_line`] back (without the `PHASES ` prefix).
    pub fn parse(rest: &str) -> Option<Self> {
        let f: Vec<&str> = rest.split_whitespace().collect();
        let num = |i: usize| f.get(i)?.parse::<f64>().ok();
        Some(Self {
            count: f.first()?.parse().ok()?,
            span: num(1)?,
            ideal: num(2)?,
            first_round: num(3)?,
            refill: num(4)?,
        })
    }
}

fn median(mut values: Vec<f64>) -> f64 {
    values.sort_by(f64::total_cmp);
    match values.len() {
        0 => 0.0,
        n if n % 2 == 1 => values[n / 2],
        n => 0.5 * (values[n / 2 - 1] + values[n / 2]),
    }
}

/// The phases of `chunks` on `slots` slots, batches of `batch` policies; `None` without
/// chunks or when their counts do not add up to whole batches.
pub fn phases(chunks: &[ChunkTimes], slots: usize, batch: usize) -> Option<Phases> {
    let mut sorted = chunks.to_vec();
    sorted.sort_by_key(|c| c.id);
    let mut groups: Vec<Vec<ChunkTimes>> = Vec::new();
    let mut in_group = batch;
    for chunk in sorted {
        if in_group >= batch {
            groups.push(Vec::new());
            in_group = 0;
        }
        in_group += chunk.count;
        if let Some(group) = groups.last_mut() {
            group.push(chunk);
        }
    }
    if groups.is_empty() || in_group != batch {
        return None;
    }
    for group in &mut groups {
        group.sort_by(|a, b| a.arrived.total_cmp(&b.arrived));
    }
    let (mut spans, mut ideals, mut firsts, mut refills) = (vec![], vec![], vec![], vec![]);
    for group in &groups {
        let start = group[0].arrived;
        let end = group.iter().map(|c| c.answered).fold(start, f64::max);
        spans.push(end - start);
        let mut in_order = group.clone();
        in_order.sort_by_key(|c| c.id);
        let works: Vec<f64> = in_order.iter().map(|c| c.work).collect();
        ideals.push(super::bound::online_makespan(&works, slots));
        let round = slots.max(1).min(group.len());
        firsts.push(group[round - 1].arrived - start);
        let mut by_worker: std::collections::BTreeMap<usize, Vec<&ChunkTimes>> = Default::default();
        for chunk in group {
            by_worker.entry(chunk.worker).or_default().push(chunk);
        }
        let waits: Vec<f64> = by_worker
            .values()
            .flat_map(|list| {
                list.windows(2)
                    .map(|w| (w[1].arrived - w[0].answered).max(0.0))
            })
            .collect();
        if !waits.is_empty() {
            refills.push(median(waits));
        }
    }
    Some(Phases {
        count: groups.len(),
        span: median(spans),
        ideal: median(ideals),
        first_round: median(firsts),
        refill: median(refills),
    })
}

/// Checks [`phases`] on a case worked by hand (the bench runs it before measuring).
pub fn check_phases() -> Result<(), String> {
    let chunk = |id, count, worker, arrived, answered, work| ChunkTimes {
        id,
        count,
        worker,
        arrived,
        answered,
        work,
    };
    // Two slots, batches of 4 policies. Batch 1: chunks of 2 policies (1 s), 1 (1 s), 1
    // (0.5 s) arrive at 0, 0.25 and, 0.25 after slot 0's first answer, at 1.25. Batch 2
    // opens at 5: one chunk of 4, alone. Chunks are listed out of id order.
    let chunks = [
        chunk(3, 1, 0, 1.25, 1.75, 0.5),
        chunk(1, 2, 0, 0.0, 1.0, 1.0),
        chunk(2, 1, 1, 0.25, 1.25, 1.0),
        chunk(4, 4, 1, 5.0, 5.5, 0.5),
    ];
    let found = phases(&chunks, 2, 4).ok_or("no phases")?;
    let expected = Phases {
        count: 2,
        // Medians of (1.75, 0.5), (1.5, 0.5), (0.25, 0), and batch 1's only wait.
        span: 1.125,
        ideal: 1.0,
        first_round: 0.125,
        refill: 0.25,
    };
    let close = |a: f64, b: f64| (a - b).abs() < 1e-12;
    if found.count != expected.count
        || !close(found.span, expected.span)
        || !close(found.ideal, expected.ideal)
        || !close(found.first_round, expected.first_round)
        || !close(found.refill, expected.refill)
    {
        return Err(format!("phases: {found:?}, worked by hand {expected:?}"));
    }
    if Phases::parse(found.to_line().trim_start_matches("PHASES ")) != Some(found) {
        return Err(format!("phases do not read back: {}", found.to_line()));
    }
    if phases(&chunks, 2, 3).is_some() {
        return Err("phases of counts that are no whole batches were accepted".into());
    }
    Ok(())
}

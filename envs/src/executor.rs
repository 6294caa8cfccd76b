//! Runs a batch of rollouts on a fixed number of threads: the one executor behind the
//! master's in-process pool and the worker, which is why embedded and distributed runs
//! agree bit for bit.

use std::sync::atomic::{AtomicUsize, Ordering};

use crate::{EnvSpec, Evaluation, rollout};

/// Evaluates every policy of `batch` with `rollout(env, policy, task_seed)` on `threads`
/// scoped threads (at least one) and returns the evaluations in batch order.
///
/// Threads pull the next policy index from a shared counter, so a slow rollout does not
/// hold up the others. Results do not depend on `threads`: each rollout is pure.
pub fn evaluate_batch<P: AsRef<[f32]> + Sync>(
    env: &EnvSpec,
    task_seed: u64,
    batch: &[P],
    threads: usize,
) -> Vec<Evaluation> {
    let threads = threads.clamp(1, batch.len().max(1));
    if threads == 1 {
        return batch
            .iter()
            .map(|p| rollout(env, p.as_ref(), task_seed))
            .collect();
    }
    let next = AtomicUsize::new(0);
    let mut indexed: Vec<(usize, Evaluation)> = std::thread::scope(|scope| {
        let handles: Vec<_> = (0..threads)
            .map(|_| {
                scope.spawn(|| {
                    let mut done = Vec::new();
                    loop {
                        let i = next.fetch_add(1, Ordering::Relaxed);
                        let Some(policy) = batch.get(i) else { break };
                        done.push((i, rollout(env, policy.as_ref(), task_seed)));
                    }
                    done
                })
            })
            .collect();
        handles
            .into_iter()
            .flat_map(|h| match h.join() {
                Ok(done) => done,
                // rollout() catches panics itself; a panic here is a bug worth surfacing.
                Err(panic) => std::panic::resume_unwind(panic),
            })
            .collect()
    });
    indexed.sort_unstable_by_key(|(i, _)| *i);
    indexed.into_iter().map(|(_, e)| e).collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::EnvKind;

    #[test]
    fn thread_count_does_not_change_results() {
        let spec = EnvKind::Striker2d.spec();
        let batch: Vec<Vec<f32>> = (0..6)
            .map(|k| {
                (0..spec.param_count())
                    .map(|i| (((i * 7 + k * 13) % 17) as f32 / 8.5) - 1.0)
                    .collect()
            })
            .collect();
        let one = evaluate_batch(&spec, 0, &batch, 1);
        let three = evaluate_batch(&spec, 0, &batch, 3);
        assert_eq!(one.len(), 6);
        assert_eq!(one, three);
    }
}

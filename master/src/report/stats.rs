//! Medians, quartiles and seed-aggregated curves.

use super::runs::{CoverageRow, Run};

/// The `q`-quantile (`0 ≤ q ≤ 1`) of `values` by linear interpolation between order
/// statistics (numpy's default, Hyndman & Fan type 7); `None` for an empty slice.
pub fn quantile(values: &[f64], q: f64) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut sorted = values.to_vec();
    sorted.sort_by(f64::total_cmp);
    let position = q.clamp(0.0, 1.0) * (sorted.len() - 1) as f64;
    let below = position.floor() as usize;
    let above = position.ceil() as usize;
    let fraction = position - below as f64;
    Some(sorted[below] + (sorted[above] - sorted[below]) * fraction)
}

/// ‖θ‖₂ of a policy's parameters, summed in f64.
pub fn l2_norm(params: &[f32]) -> f64 {
    params
        .iter()
        .map(|&v| f64::from(v) * f64::from(v))
        .sum::<f64>()
        .sqrt()
}

/// `values`, one per run that has one, of `of` runs, as a table cell: the median with
/// `decimals` digits and, from two values on, the range in brackets, with how many runs
/// when not all had a value; `—` for none.
pub fn median_range_cell(values: &[f64], of: usize, decimals: usize) -> String {
    let (Some(median), Some(min), Some(max)) = (
        quantile(values, 0.5),
        quantile(values, 0.0),
        quantile(values, 1.0),
    ) else {
        return "—".to_owned();
    };
    let mut text = format!("{median:.decimals$}");
    if values.len() > 1 {
        text.push_str(&format!(" ({min:.decimals$}–{max:.decimals$})"));
    }
    if values.len() < of {
        text.push_str(&format!(", {} of {of} runs", values.len()));
    }
    text
}

/// Median and quartiles of a sample.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Summary {
    /// 25th percentile.
    pub q25: f64,
    /// Median.
    pub median: f64,
    /// 75th percentile.
    pub q75: f64,
}

/// [`Summary`] of `values`, `None` when empty.
pub fn summary(values: &[f64]) -> Option<Summary> {
    Some(Summary {
        q25: quantile(values, 0.25)?,
        median: quantile(values, 0.5)?,
        q75: quantile(values, 0.75)?,
    })
}

/// One point of a seed-aggregated curve.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct BandPoint {
    /// Cumulative evaluations.
    pub x: f64,
    /// Median and quartiles across the runs present at `x`.
    pub y: Summary,
    /// How many runs contributed.
    pub runs: usize,
}

/// Aggregates a per-row value across runs on the union of their evaluation counts.
///
/// Each run's curve is a step function (its value at `x` is that of its last row with
/// `evaluations ≤ x`); a run contributes from its first row to its last, so runs with
/// different budgets or an interrupted run only count where they have data. Rows where
/// `value` is `None` are skipped for that run.
pub fn band(runs: &[&Run], value: impl Fn(&CoverageRow) -> Option<f64>) -> Vec<BandPoint> {
    let series: Vec<Vec<(u64, f64)>> = runs
        .iter()
        .map(|run| {
            run.rows
                .iter()
                .filter_map(|r| value(r).map(|v| (r.evaluations, v)))
                .collect()
        })
        .collect();
    let mut xs: Vec<u64> = series.iter().flatten().map(|&(x, _)| x).collect();
    xs.sort_unstable();
    xs.dedup();
    let mut cursors = vec![0usize; series.len()];
    let mut points = Vec::with_capacity(xs.len());
    for x in xs {
        let mut values = Vec::with_capacity(series.len());
        for (s, cursor) in series.iter().zip(cursors.iter_mut()) {
            let (Some(first), Some(last)) = (s.first(), s.last()) else {
                continue;
            };
            if x < first.0 || x > last.0 {
                continue;
            }
            while *cursor + 1 < s.len() && s[*cursor + 1].0 <= x {
                *cursor += 1;
            }
            values.push(s[*cursor].1);
        }
        if let Some(y) = summary(&values) {
            points.push(BandPoint {
                x: x as f64,
                y,
                runs: values.len(),
            });
        }
    }
    points
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quantiles_interpolate_like_numpy() {
        // numpy.percentile([1, 2, 3, 4, 10], [25, 50, 75]) == [2, 3, 4]
        let s = summary(&[10.0, 1.0, 3.0, 2.0, 4.0]).expect("non-empty");
        assert_eq!((s.q25, s.median, s.q75), (2.0, 3.0, 4.0));
        // numpy.percentile([1, 2, 3, 4], [25, 50, 75]) == [1.75, 2.5, 3.25]
        let s = summary(&[4.0, 3.0, 2.0, 1.0]).expect("non-empty");
        assert_eq!((s.q25, s.median, s.q75), (1.75, 2.5, 3.25));
        assert_eq!(quantile(&[], 0.5), None);
        assert_eq!(quantile(&[7.0], 0.25), Some(7.0));
    }
}

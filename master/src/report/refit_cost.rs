//! What a refit costs against the archive it trains on: per epoch, the autoencoder sees
//! every training row once and every held-out row once, so its seconds per epoch should
//! grow linearly with the rows. [`fit`] puts a Theil–Sen line (the median of the pairwise
//! slopes, then the median intercept) through the refits of a report,
//! [`plots::refit_cost_figure`](super::plots::refit_cost_figure) draws them.
//!
//! Times are wall-clock: they move with the machine and its load, so the line describes
//! the machine the runs ran on, not the algorithm. A refit that shared its cores with a
//! build runs several times slower per epoch; least squares gave such points full weight
//! (on the kept Bipedal-Kicker runs 42.6 µs per policy against ~25 on an idle core), the
//! medians ignore them while they are under about three in ten.

use super::timing::RefitTime;

/// Refits with fewer epochs are left out of the fit: their fixed costs (model set-up, the
/// snapshot) weigh more than their epochs.
pub const MIN_EPOCHS: u64 = 10;

/// One timed refit of one run.
#[derive(Debug, Clone, PartialEq)]
pub struct CostPoint {
    /// The algorithm (colour of the point).
    pub algo: String,
    /// Policies in its training set.
    pub rows: u64,
    /// Seconds per epoch.
    pub seconds_per_epoch: f64,
}

impl CostPoint {
    /// The point of `refit`, when it was timed, its rows logged and it ran at least
    /// [`MIN_EPOCHS`] epochs.
    pub fn of(algo: &str, refit: &RefitTime) -> Option<Self> {
        (refit.is_timed() && refit.rows > 0 && refit.epochs >= MIN_EPOCHS).then(|| Self {
            algo: algo.to_owned(),
            rows: refit.rows,
            seconds_per_epoch: refit.seconds / refit.epochs as f64,
        })
    }
}

/// seconds per epoch ≈ `intercept` + `per_row` × rows.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct CostLine {
    /// Seconds per epoch at no rows.
    pub intercept: f64,
    /// Seconds per epoch per training row.
    pub per_row: f64,
    /// Refits the line was fitted to.
    pub refits: usize,
    /// Fewest and most rows among them.
    pub rows_range: (u64, u64),
}

impl CostLine {
    /// The line's seconds per epoch at `rows`.
    pub fn at(&self, rows: f64) -> f64 {
        self.intercept + self.per_row * rows
    }
}

/// The Theil–Sen line through `points`: the median slope over every pair of points with
/// different row counts, then the median of `seconds − slope × rows`; `None` with fewer
/// than two distinct row counts.
pub fn fit(points: &[CostPoint]) -> Option<CostLine> {
    let (lo, hi) = (
        points.iter().map(|p| p.rows).min()?,
        points.iter().map(|p| p.rows).max()?,
    );
    if lo == hi {
        return None;
    }
    let mut slopes = Vec::with_capacity(points.len() * points.len() / 2);
    for (i, a) in points.iter().enumerate() {
        for b in &points[i + 1..] {
            if a.rows != b.rows {
                let run = b.rows as f64 - a.rows as f64;
                slopes.push((b.seconds_per_epoch - a.seconds_per_epoch) / run);
            }
        }
    }
    let per_row = median(&mut slopes)?;
    let mut intercepts: Vec<f64> = points
        .iter()
        .map(|p| p.seconds_per_epoch - per_row * p.rows as f64)
        .collect();
    Some(CostLine {
        intercept: median(&mut intercepts)?,
        per_row,
        refits: points.len(),
        rows_range: (lo, hi),
    })
}

/// The median of `values` (the mean of the middle two for an even count); `None` if empty.
fn median(values: &mut [f64]) -> Option<f64> {
    values.sort_by(f64::total_cmp);
    let n = values.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(values[n / 2]),
        _ => Some(0.5 * (values[n / 2 - 1] + values[n / 2])),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn point(rows: u64, seconds_per_epoch: f64) -> CostPoint {
        CostPoint {
            algo: "poms".into(),
            rows,
            seconds_per_epoch,
        }
    }

    #[test]
    fn the_line_through_exact_points_is_theirs() {
        // 2 ms + 30 µs per row.
        let points: Vec<CostPoint> = [100u64, 400, 1300]
            .iter()
            .map(|&r| point(r, 0.002 + 30e-6 * r as f64))
            .collect();
        let line = fit(&points).expect("fits");
        assert!((line.intercept - 0.002).abs() < 1e-12, "{line:?}");
        assert!((line.per_row - 30e-6).abs() < 1e-15, "{line:?}");
        assert_eq!((line.refits, line.rows_range), (3, (100, 1300)));
        assert!((line.at(2000.0) - 0.062).abs() < 1e-12);
    }

    #[test]
    fn points_slowed_by_load_do_not_move_the_line() {
        // 1 ms + 20 µs per row, and three of ten refits run 5× slower (a build beside them).
        let points: Vec<CostPoint> = (1u64..=10)
            .map(|k| {
                let rows = 100 * k;
                let idle = 0.001 + 20e-6 * rows as f64;
                point(rows, if k % 3 == 0 { 5.0 * idle } else { idle })
            })
            .collect();
        let line = fit(&points).expect("fits");
        assert!((line.per_row - 20e-6).abs() < 1e-12, "{line:?}");
        assert!((line.intercept - 0.001).abs() < 1e-9, "{line:?}");
    }

    #[test]
    fn the_median_of_an_even_count_is_the_middle_pair_s_mean() {
        // Pairs (0,0)-(10,1): 0.1, (0,0)-(20,4): 0.2, (10,1)-(20,4): 0.3 → 0.2; intercepts
        // 0, -1, 0 → 0.
        let line = fit(&[point(0, 0.0), point(10, 1.0), point(20, 4.0)]).expect("fits");
        assert!((line.per_row - 0.2).abs() < 1e-12, "{line:?}");
        assert!(line.intercept.abs() < 1e-12, "{line:?}");
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut []), None);
    }

    #[test]
    fn one_row_count_has_no_line() {
        assert_eq!(fit(&[]), None);
        assert_eq!(fit(&[point(50, 0.1), point(50, 0.2)]), None);
    }

    #[test]
    fn untimed_short_or_rowless_refits_are_not_points() {
        let refit = |rows, epochs, seconds| RefitTime {
            loop_index: 1,
            rows,
            epochs,
            seconds,
        };
        assert_eq!(
            CostPoint::of("dde", &refit(500, 200, 4.0)),
            Some(CostPoint {
                algo: "dde".into(),
                rows: 500,
                seconds_per_epoch: 0.02
            })
        );
        assert_eq!(CostPoint::of("dde", &refit(500, 200, 0.0)), None);
        assert_eq!(CostPoint::of("dde", &refit(0, 200, 4.0)), None);
        assert_eq!(CostPoint::of("dde", &refit(500, MIN_EPOCHS - 1, 4.0)), None);
    }
}

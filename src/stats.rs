//! The statistics every report prints — one median, one percentile, one mean — so a "median" in
//! `fly --json`, a sweep's table and the paper's tables is the same number.

/// The median of the finite `values`: the middle one, or the mean of the middle two for an even
/// count; `None` without any.
#[must_use]
pub fn median(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let sorted = sorted_finite(values);
    let n = sorted.len();
    match n {
        0 => None,
        _ if n % 2 == 1 => Some(sorted[n / 2]),
        _ => Some(0.5 * (sorted[n / 2 - 1] + sorted[n / 2])),
    }
}

/// The `q`-quantile (0..=1) of the finite `values` by nearest rank (the smallest value with at
/// least a fraction `q` of them at or below it), for tails such as the 99th percentile of step
/// times; `None` without any. For the middle, use [`median`].
#[must_use]
pub fn percentile(values: impl IntoIterator<Item = f64>, q: f64) -> Option<f64> {
    let sorted = sorted_finite(values);
    if sorted.is_empty() {
        return None;
    }
    let rank = (q * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

/// The mean of the finite `values`; `None` without any.
#[must_use]
pub fn mean(values: impl IntoIterator<Item = f64>) -> Option<f64> {
    let (sum, n) = values
        .into_iter()
        .filter(|v| v.is_finite())
        .fold((0.0, 0usize), |(s, n), v| (s + v, n + 1));
    (n > 0).then(|| sum / n as f64)
}

/// The smallest, median and largest of some values.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize)]
pub struct Spread {
    /// Smallest value.
    pub min: f64,
    /// Median ([`median`]).
    pub median: f64,
    /// Largest value.
    pub max: f64,
}

impl Spread {
    /// The spread of the finite `values`; `None` without any.
    pub fn of(values: impl IntoIterator<Item = f64>) -> Option<Self> {
        let sorted = sorted_finite(values);
        Some(Self {
            min: *sorted.first()?,
            median: median(sorted.iter().copied())?,
            max: *sorted.last()?,
        })
    }
}

fn sorted_finite(values: impl IntoIterator<Item = f64>) -> Vec<f64> {
    let mut v: Vec<f64> = values.into_iter().filter(|x| x.is_finite()).collect();
    v.sort_by(f64::total_cmp);
    v
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_median_of_an_even_count_is_the_mean_of_the_middle_two() {
        assert_eq!(median([4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median([3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(
            median([f64::NAN, 5.0]),
            Some(5.0),
            "non-finite values are left out"
        );
        assert_eq!(median(std::iter::empty()), None);
    }

    #[test]
    fn a_percentile_is_the_nearest_rank() {
        let v: Vec<f64> = (1..=100).map(f64::from).collect();
        assert_eq!(percentile(v.iter().copied(), 0.99), Some(99.0));
        assert_eq!(percentile(v.iter().copied(), 1.0), Some(100.0));
        assert_eq!(percentile(v.iter().copied(), 0.0), Some(1.0));
        assert_eq!(percentile([7.0], 0.5), Some(7.0));
        assert_eq!(percentile(std::iter::empty(), 0.5), None);
    }

    #[test]
    fn a_spread_and_a_mean_skip_what_is_not_finite() {
        let s = Spread::of([3.0, f64::INFINITY, 1.0, 2.0, 10.0]).unwrap();
        assert_eq!((s.min, s.median, s.max), (1.0, 2.5, 10.0));
        assert_eq!(mean([1.0, 2.0, f64::NAN, 6.0]), Some(3.0));
        assert_eq!(mean(std::iter::empty()), None);
        assert!(Spread::of([f64::NAN]).is_none());
    }
}

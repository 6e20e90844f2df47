//! Small robust statistics shared by the rooms: the median and the median absolute deviation.

/// Factor from the median absolute deviation to the standard deviation of a normal
/// distribution.
pub const MAD_TO_SIGMA: f64 = 1.4826;

/// Median of `v` (the mean of the two middle values for an even count); reorders `v`, allocates
/// nothing; None when empty. NaNs sort above every number.
pub fn median(v: &mut [f64]) -> Option<f64> {
    let n = v.len();
    if n == 0 {
        return None;
    }
    let (lower, mid, _) = v.select_nth_unstable_by(n / 2, f64::total_cmp);
    let mid = *mid;
    if n % 2 == 1 {
        return Some(mid);
    }
    let below = lower.iter().copied().max_by(f64::total_cmp).unwrap_or(mid);
    Some(0.5 * (below + mid))
}

/// Median of `v` and its robust standard deviation ([`MAD_TO_SIGMA`] times the median absolute
/// deviation from it); `v` is overwritten by the absolute deviations. None when empty.
pub fn median_and_mad_sigma(v: &mut [f64]) -> Option<(f64, f64)> {
    let med = median(v)?;
    for x in v.iter_mut() {
        *x = (*x - med).abs();
    }
    let mad = median(v)?;
    Some((med, MAD_TO_SIGMA * mad))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn median_and_mad_of_known_samples() {
        assert_eq!(median(&mut []), None);
        assert_eq!(median(&mut [3.0]), Some(3.0));
        assert_eq!(median(&mut [5.0, 1.0, 3.0]), Some(3.0));
        assert_eq!(median(&mut [4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&mut [2.0, 2.0, 1.0, 9.0]), Some(2.0));
        // Against a full sort on a scrambled sequence, odd and even lengths.
        for n in [7usize, 8, 101, 200] {
            let mut v: Vec<f64> = (0..n).map(|i| ((i * 37) % n) as f64 * 0.5 - 3.0).collect();
            let mut s = v.clone();
            s.sort_by(f64::total_cmp);
            let want = if n % 2 == 1 {
                s[n / 2]
            } else {
                0.5 * (s[n / 2 - 1] + s[n / 2])
            };
            assert_eq!(median(&mut v), Some(want), "n {n}");
        }
        // 1, 2, 3, 4, 100: median 3, deviations 2, 1, 0, 1, 97, their median 1.
        let mut v = [100.0, 1.0, 4.0, 2.0, 3.0];
        let (m, s) = median_and_mad_sigma(&mut v).expect("not empty");
        assert_eq!(m, 3.0);
        assert!((s - MAD_TO_SIGMA).abs() < 1e-15);
    }
}

//! Nearest-rank percentiles, the one definition every summary in the project uses (the
//! reconstruction statistics behind SegDiff's delta, the fit probe's error summaries, the
//! benchmark's latency rows): the p-quantile of n sorted values is the value of rank
//! ceil(p * n), clamped to 1..=n. Nearest rank returns a measured value, never an
//! interpolation between two, which is what a threshold like delta = p99 should be.

/// The nearest-rank `p`-quantile (`0 <= p <= 1`) of `sorted` (ascending); `None` when empty.
pub fn nearest_rank<T: Copy>(sorted: &[T], p: f64) -> Option<T> {
    if sorted.is_empty() {
        return None;
    }
    let rank = (p * sorted.len() as f64).ceil() as usize;
    Some(sorted[rank.clamp(1, sorted.len()) - 1])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn nearest_rank_returns_a_member_at_rank_ceil_pn() {
        let v: Vec<f64> = (1..=20).map(f64::from).collect();
        assert_eq!(nearest_rank(&v, 0.5), Some(10.0));
        assert_eq!(nearest_rank(&v, 0.95), Some(19.0));
        assert_eq!(nearest_rank(&v, 0.99), Some(20.0));
        assert_eq!(nearest_rank(&v, 0.0), Some(1.0));
        assert_eq!(nearest_rank(&v, 1.0), Some(20.0));
        assert_eq!(nearest_rank(&[3.5f32], 0.5), Some(3.5));
        assert_eq!(nearest_rank::<f64>(&[], 0.5), None);
    }
}

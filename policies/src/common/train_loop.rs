//! What every minibatch training loop of the policies does the same way: draw samples in
//! epoch-shuffled order (each sample once per epoch, the order redrawn from the caller's RNG
//! when an epoch ends), stop on a non-finite loss with an error naming the step, and average
//! the loss terms over reporting windows of 1/50 of the run, reporting each window through
//! the caller's progress callback. The RNG stays the caller's, so a policy keeps its own
//! seeded streams and its weights do not change with this module.

use candle_core::Tensor;
use rand::seq::SliceRandom;
use rand::Rng;

use crate::api::TrainProgress;
use crate::common::error::{EngineError, Result};
use crate::common::optim::Optimizer;

/// Sample indices `0..n` in epoch-shuffled order.
#[derive(Debug, Clone)]
pub struct ShuffledOrder {
    order: Vec<usize>,
    cursor: usize,
}

impl ShuffledOrder {
    /// The order over `n` samples; the first draw shuffles.
    pub fn new(n: usize) -> Self {
        ShuffledOrder {
            order: (0..n).collect(),
            cursor: n,
        }
    }

    /// The next sample index, reshuffling with `rng` when the epoch is used up.
    pub fn next_index(&mut self, rng: &mut impl Rng) -> usize {
        if self.cursor >= self.order.len() {
            self.order.shuffle(rng);
            self.cursor = 0;
        }
        let i = self.order[self.cursor];
        self.cursor += 1;
        i
    }

    /// Copies the rows of the next `batch` samples: for each drawn index `i` and each
    /// `(source, width)` pair, `source[i * width .. (i + 1) * width]` is appended to the
    /// matching output (one output per source, in source order).
    pub fn gather<const N: usize>(
        &mut self,
        rng: &mut impl Rng,
        batch: usize,
        sources: [(&[f32], usize); N],
    ) -> [Vec<f32>; N] {
        let mut out = sources.map(|(_, w)| Vec::with_capacity(batch * w));
        for _ in 0..batch {
            let i = self.next_index(rng);
            for (o, (src, w)) in out.iter_mut().zip(sources) {
                o.extend_from_slice(&src[i * w..(i + 1) * w]);
            }
        }
        out
    }
}

/// An error unless `loss` is finite; `what` names the loss (e.g. `ACT training loss`).
pub fn check_finite_loss(what: &str, step: u64, loss: f32) -> Result<()> {
    if loss.is_finite() {
        return Ok(());
    }
    Err(EngineError::invalid(
        format!("{what} at step {step}"),
        loss,
        "a finite number (lower optim.lr or set optim.max_grad_norm)",
    ))
}

/// Means of `N` loss terms (term 0 is the total loss) over reporting windows.
#[derive(Debug, Clone)]
pub struct LossWindow<const N: usize> {
    total: u64,
    every: u64,
    sum: [f64; N],
    n: u64,
}

impl<const N: usize> LossWindow<N> {
    /// Windows for a run of `total_steps` steps: 50 per run (at least one step each).
    pub fn new(total_steps: u64) -> Self {
        LossWindow {
            total: total_steps,
            every: (total_steps / 50).max(1),
            sum: [0.0; N],
            n: 0,
        }
    }

    /// One optimisation step of step `step` (0-based): `terms[0]` is the loss to minimise
    /// (an error naming `what` and the step unless finite), the others are its parts to
    /// log. Steps `optim` on the loss, then [`push`](Self::push)es every term's value.
    pub fn step(
        &mut self,
        what: &str,
        step: u64,
        optim: &mut Optimizer,
        terms: [&Tensor; N],
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Option<[f32; N]>> {
        let loss = terms[0].to_scalar::<f32>()?;
        check_finite_loss(what, step, loss)?;
        optim.backward_step(terms[0])?;
        let mut values = [loss; N];
        for (v, t) in values.iter_mut().zip(terms).skip(1) {
            *v = t.to_scalar::<f32>()?;
        }
        Ok(self.push(step, values, progress))
    }

    /// Adds the terms of step `step` (0-based). When the step closes a window (or is the
    /// last), reports the window through `progress` and returns its means.
    pub fn push(
        &mut self,
        step: u64,
        terms: [f32; N],
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Option<[f32; N]> {
        for (s, t) in self.sum.iter_mut().zip(terms) {
            *s += f64::from(t);
        }
        self.n += 1;
        if !(step + 1).is_multiple_of(self.every) && step + 1 != self.total {
            return None;
        }
        let m = self.n as f64;
        let means = self.sum.map(|s| (s / m) as f32);
        progress(TrainProgress {
            step: step + 1,
            total: self.total,
            loss: terms[0],
            mean_loss: means[0],
        });
        self.sum = [0.0; N];
        self.n = 0;
        Some(means)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;
    use rand_chacha::ChaCha8Rng;

    #[test]
    fn every_sample_once_per_epoch_and_rows_follow_indices() {
        let mut rng = ChaCha8Rng::seed_from_u64(5);
        let mut order = ShuffledOrder::new(4);
        let mut epoch: Vec<usize> = (0..4).map(|_| order.next_index(&mut rng)).collect();
        epoch.sort_unstable();
        assert_eq!(epoch, vec![0, 1, 2, 3]);
        let a: Vec<f32> = (0..8).map(|v| v as f32).collect();
        let b: Vec<f32> = (0..4).map(|v| 10.0 * v as f32).collect();
        let rows = order.gather(&mut rng, 3, [(&a, 2), (&b, 1)]);
        assert_eq!(rows[0].len(), 6);
        for (pair, &single) in rows[0].chunks(2).zip(&rows[1]) {
            let i = (single / 10.0) as usize;
            assert_eq!(pair, &a[i * 2..i * 2 + 2]);
        }
    }

    #[test]
    fn windows_average_and_report_the_last_step() {
        let mut w = LossWindow::<2>::new(100);
        let mut seen = Vec::new();
        let mut means = Vec::new();
        for step in 0..100 {
            if let Some(m) = w.push(step, [step as f32, 1.0], &mut |p| seen.push(p.step)) {
                means.push(m);
            }
        }
        assert_eq!(seen.len(), 50);
        assert_eq!(seen.last(), Some(&100));
        assert_eq!(means[0], [0.5, 1.0]);
        let mut short = LossWindow::<1>::new(3);
        let reports: Vec<_> = (0..3)
            .filter_map(|s| short.push(s, [1.0], &mut |_| {}))
            .collect();
        assert_eq!(reports.len(), 3);
        assert!(check_finite_loss("loss", 4, f32::NAN)
            .unwrap_err()
            .to_string()
            .contains("step 4"));
        assert!(check_finite_loss("loss", 4, 0.5).is_ok());
    }
}

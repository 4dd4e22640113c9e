//! The sweep's time-left estimate: seconds per unit of work (demo collected, training step,
//! evaluation episode) learned per kind as jobs finish, so a 3000-step training weighs
//! more than a 10-episode evaluation. (Not the paper's eta, DTE's update factor.)

use super::graph::TrainNode;

/// Index of collections in the per-kind arrays (units: demos).
pub const COLLECT: usize = 0;
/// Index of trainings (units: optimisation steps).
pub const TRAIN: usize = 1;
/// Index of evaluations (units: episodes).
pub const EVAL: usize = 2;

/// Seconds and units done so far per kind ([`COLLECT`], [`TRAIN`], [`EVAL`]).
#[derive(Debug, Clone, Copy, Default)]
pub struct TimeLeft {
    done: [(f64, f64); 3],
}

impl TimeLeft {
    /// Records that `units` of work of `kind` took `secs`.
    pub fn record(&mut self, kind: usize, secs: f64, units: f64) {
        self.done[kind].0 += secs;
        self.done[kind].1 += units;
    }

    /// Remaining seconds for `pending` units per kind; None until every kind with pending
    /// work has been timed once.
    pub fn remaining(&self, pending: [f64; 3]) -> Option<f64> {
        let mut total = 0.0;
        for (&p, &(s, u)) in pending.iter().zip(&self.done) {
            if p <= 0.0 {
                continue;
            }
            if u <= 0.0 {
                return None;
            }
            total += p * s / u;
        }
        Some(total)
    }

    /// As [`TimeLeft::remaining`] while a job of `kind` is running and has done `units` of
    /// its work in `secs`: that progress counts as done and as a timing sample.
    pub fn remaining_live(
        &self,
        mut pending: [f64; 3],
        kind: usize,
        units: f64,
        secs: f64,
    ) -> Option<f64> {
        pending[kind] = (pending[kind] - units).max(0.0);
        let mut e = *self;
        if units > 0.0 {
            e.record(kind, secs, units);
        }
        e.remaining(pending)
    }
}

/// Seconds as `1h02m`, `1m15s` or `42s`.
pub fn fmt_secs(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, (s % 3600) / 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

/// Units of work of a training job: its optimisation steps (1 when the config has none).
pub fn train_units(t: &TrainNode) -> f64 {
    t.train_steps().unwrap_or(1) as f64
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn needs_every_pending_kind_timed() {
        let mut e = TimeLeft::default();
        assert_eq!(e.remaining([0.0, 0.0, 0.0]), Some(0.0));
        assert_eq!(e.remaining([1.0, 0.0, 0.0]), None);
        e.record(COLLECT, 2.0, 4.0);
        assert_eq!(e.remaining([8.0, 0.0, 0.0]), Some(4.0));
        assert_eq!(e.remaining([8.0, 10.0, 0.0]), None);
        e.record(TRAIN, 10.0, 100.0);
        assert_eq!(e.remaining([8.0, 10.0, 0.0]), Some(5.0));
        // A first training 10 steps in after 1 s: 90 more steps of it, 100 of another.
        let e = TimeLeft::default();
        assert_eq!(
            e.remaining_live([0.0, 200.0, 0.0], TRAIN, 10.0, 1.0),
            Some(19.0)
        );
        assert_eq!(fmt_secs(3725.0), "1h02m");
        assert_eq!(fmt_secs(75.0), "1m15s");
    }
}

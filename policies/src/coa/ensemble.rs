//! CoA's reverse temporal ensemble (Zhang et al. 2025, "Execution"; `baselines.md` 2.6):
//! how the chains predicted at successive steps of one segment become one action per step.
//!
//! Every chain (normalised, current -> keyframe order) is stored RIGHT-aligned in a buffer
//! of `width` columns, so the keyframes of all predictions share the last column and
//! column `width - 1 - r` holds each chain's action `r` steps before its keyframe. A step
//! starts at the column of the newest chain's first action and averages every stored row
//! that reaches that column, with weights `exp(-gain * i)`, `i = 0` the oldest such row
//! (ACT's convention). The progress guard then compares the candidate with the previously
//! executed action: unless it is at least `min_progress` closer to the newest keyframe (and
//! on the same side of it), the next column toward the keyframe is tried. Executing the
//! keyframe column ends the segment: the buffer and the guard are reset, and the next
//! prediction starts a new segment. Distances are on normalised xyz, like the stop rule.

/// What one ensemble step did.
#[derive(Debug, Clone, PartialEq)]
pub struct RteStep {
    /// The action to execute (normalised, encoded).
    pub action: Vec<f32>,
    /// Columns skipped by the progress guard.
    pub advances: usize,
    /// Rows averaged.
    pub rows: usize,
    /// True when the keyframe column was executed (the buffer was reset).
    pub keyframe: bool,
}

/// The per-slot buffer of the reverse temporal ensemble.
#[derive(Debug, Clone, PartialEq)]
pub struct ReverseEnsemble {
    width: usize,
    dim: usize,
    /// Every stored chain, right-aligned: `(first occupied column, width * dim values)`.
    rows: Vec<(usize, Vec<f32>)>,
    /// `keyframe - executed` (xyz) of the previous step, `None` at a segment's start.
    prev_v: Option<[f32; 3]>,
}

fn xyz_sub(a: &[f32], b: &[f32]) -> [f32; 3] {
    [a[0] - b[0], a[1] - b[1], a[2] - b[2]]
}

fn norm3(v: &[f32; 3]) -> f32 {
    (v[0] * v[0] + v[1] * v[1] + v[2] * v[2]).sqrt()
}

fn dot3(a: &[f32; 3], b: &[f32; 3]) -> f32 {
    a[0] * b[0] + a[1] * b[1] + a[2] * b[2]
}

/// Does executing `candidate` make enough progress toward `keyframe` after an action whose
/// offset to the keyframe was `prev_v`? (The guard's acceptance test.)
pub fn makes_progress(prev_v: &[f32; 3], keyframe: &[f32], candidate: &[f32], min: f32) -> bool {
    let cur = xyz_sub(keyframe, candidate);
    norm3(prev_v) > min + norm3(&cur) && dot3(prev_v, &cur) > 0.0
}

impl ReverseEnsemble {
    /// An empty buffer for chains of up to `width` actions of `dim` values.
    pub fn new(width: usize, dim: usize) -> Self {
        ReverseEnsemble {
            width,
            dim,
            rows: Vec::new(),
            prev_v: None,
        }
    }

    /// Chains stored since the segment started.
    pub fn len(&self) -> usize {
        self.rows.len()
    }

    /// True at a segment's start.
    pub fn is_empty(&self) -> bool {
        self.rows.is_empty()
    }

    fn check(&self, chain: &[f32]) -> Option<usize> {
        let l = chain.len() / self.dim.max(1);
        (l >= 1 && l <= self.width && chain.len() == l * self.dim).then_some(l)
    }

    /// Weighted average of the rows reaching column `col`, oldest first.
    fn average(&self, col: usize, gain: f64) -> (Vec<f32>, usize) {
        let mut acc = vec![0f64; self.dim];
        let (mut wsum, mut rank) = (0f64, 0usize);
        for (start, vals) in &self.rows {
            if *start > col {
                continue;
            }
            let w = (-gain * rank as f64).exp();
            for (a, v) in acc
                .iter_mut()
                .zip(&vals[col * self.dim..(col + 1) * self.dim])
            {
                *a += w * f64::from(*v);
            }
            wsum += w;
            rank += 1;
        }
        (acc.into_iter().map(|a| (a / wsum) as f32).collect(), rank)
    }

    /// Stores `chain` (current -> keyframe, `L * dim` values, `1 <= L <= width`) and returns
    /// the action to execute. `None` for a chain of the wrong size.
    pub fn step(&mut self, chain: &[f32], gain: f64, min_progress: f32) -> Option<RteStep> {
        let l = self.check(chain)?;
        let start = self.width - l;
        let mut vals = vec![0f32; self.width * self.dim];
        vals[start * self.dim..].copy_from_slice(chain);
        self.rows.push((start, vals));
        let keyframe = &chain[(l - 1) * self.dim..];
        let mut col = start;
        let mut advances = 0;
        let (action, rows) = loop {
            let (cand, rows) = self.average(col, gain);
            let accept = match &self.prev_v {
                None => true,
                Some(pv) => makes_progress(pv, keyframe, &cand, min_progress),
            };
            if accept || col + 1 == self.width {
                break (cand, rows);
            }
            col += 1;
            advances += 1;
        };
        let at_keyframe = col + 1 == self.width;
        if at_keyframe {
            self.rows.clear();
            self.prev_v = None;
        } else {
            self.prev_v = Some(xyz_sub(keyframe, &action));
        }
        Some(RteStep {
            action,
            advances,
            rows,
            keyframe: at_keyframe,
        })
    }

    /// Without ensembling: drop leading actions of `chain` while they bring the arm less than
    /// `min_progress` closer to the keyframe than the previous action, execute the first
    /// remaining one. A one-action chain (the keyframe) ends the segment.
    pub fn step_single(&mut self, chain: &[f32], min_progress: f32) -> Option<RteStep> {
        let l = self.check(chain)?;
        let keyframe = &chain[(l - 1) * self.dim..];
        let mut first = 0;
        if let Some(pv) = self.prev_v {
            while first + 1 < l {
                let cur = xyz_sub(keyframe, &chain[first * self.dim..]);
                if norm3(&pv) >= min_progress + norm3(&cur) {
                    break;
                }
                first += 1;
            }
        }
        let action = chain[first * self.dim..(first + 1) * self.dim].to_vec();
        let at_keyframe = first + 1 == l;
        self.prev_v = (!at_keyframe).then(|| xyz_sub(keyframe, &action));
        Some(RteStep {
            action,
            advances: first,
            rows: 1,
            keyframe: at_keyframe,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A chain of `l` actions along x from `x0` to the keyframe at 1.0 (dim 3: xyz only).
    fn chain(x0: f32, l: usize) -> Vec<f32> {
        (0..l)
            .flat_map(|i| {
                let s = if l == 1 {
                    1.0
                } else {
                    i as f32 / (l - 1) as f32
                };
                [x0 + s * (1.0 - x0), 0.0, 0.0]
            })
            .collect()
    }

    #[test]
    fn a_constant_chain_steps_monotonically_to_the_keyframe_and_resets() {
        // The same 6-action chain every step (a policy that does not see its own motion).
        let c = chain(0.0, 6);
        let mut e = ReverseEnsemble::new(8, 3);
        let mut xs = Vec::new();
        let mut reset_at = None;
        for t in 0..10 {
            let s = e.step(&c, 0.01, 0.002).unwrap();
            xs.push(s.action[0]);
            if s.keyframe {
                reset_at = Some(t);
                assert!(e.is_empty());
                break;
            }
            assert_eq!(s.rows, t + 1);
        }
        // Column start, then one column further toward the keyframe each step: 0, 0.2, ... 1.
        assert_eq!(reset_at, Some(5), "{xs:?}");
        for w in xs.windows(2) {
            assert!(w[1] > w[0], "{xs:?}");
        }
        assert!((xs[5] - 1.0).abs() < 1e-6);
        // After the reset a new segment starts at its first column again.
        let s = e.step(&c, 0.01, 0.002).unwrap();
        assert_eq!((s.action[0], s.advances, s.rows), (0.0, 0, 1));
    }

    #[test]
    fn averaging_uses_only_rows_reaching_the_column_oldest_weighted_most() {
        let mut e = ReverseEnsemble::new(4, 3);
        // Oldest: 4 actions at x = 0.0 .. 1.0 ; newest: 2 actions 0.8, 1.0.
        e.step(&chain(0.0, 4), 0.5, 0.0).unwrap();
        let s = e.step(&chain(0.8, 2), 0.5, 0.0).unwrap();
        // Column 2 holds 2/3 (oldest) and 0.8 (newest): weights 1 and e^-0.5.
        let w = (-0.5f64).exp();
        let want = ((2.0 / 3.0) + w * 0.8) / (1.0 + w);
        assert!(
            (f64::from(s.action[0]) - want).abs() < 1e-6,
            "{:?}",
            s.action
        );
        assert_eq!((s.rows, s.advances), (2, 0));
        assert!(e.step(&[0.0; 15], 0.0, 0.0).is_none());
    }

    #[test]
    fn without_ensembling_leading_stalls_are_dropped() {
        let mut e = ReverseEnsemble::new(8, 3);
        let c = [0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.5, 0.0, 0.0, 1.0, 0.0, 0.0];
        let s = e.step_single(&c, 0.002).unwrap();
        assert_eq!((s.action[0], s.advances), (0.0, 0));
        // The same chain again: its first two actions make no progress, the third does.
        let s = e.step_single(&c, 0.002).unwrap();
        assert_eq!((s.action[0], s.advances), (0.5, 2));
        let s = e.step_single(&[1.0, 0.0, 0.0], 0.002).unwrap();
        assert!(s.keyframe);
    }
}

//! Holding each executed action for several control steps: segbench's form of the AWE
//! authors' `multiplier` evaluation setting. Their patched robosuite runs `multiplier` times
//! the simulator periods per policy step, with the controller goal moving linearly from the
//! previous goal to the new one; the policy decides once per policy step and sees only the
//! observation at its decisions. Here a policy step becomes `steps` of the task's control
//! steps: the chosen action is commanded `steps` times (or, with `interpolate`, the command
//! walks from the previous command to it: position linearly, orientation by slerp, the
//! gripper at once), and the policy predicts and advances its executor only at the first of
//! them. The task's horizon stays in control steps, so a held policy makes `horizon / steps`
//! decisions per episode, where AWE's runner keeps the number of decisions and lengthens the
//! simulated time.

use segbench_core::rotation::quat_slerp;
use segbench_core::Action;

/// One slot's current hold: where the command came from, where it goes, how far along it is.
#[derive(Debug, Clone, Default)]
pub struct ActionHold {
    /// The command of the step before the current hold began (None at an episode start).
    from: Option<Action>,
    /// The action being held.
    to: Option<Action>,
    /// Control steps of the current hold already commanded.
    done: usize,
}

impl ActionHold {
    /// Whether the current hold still has control steps to command (then the policy does
    /// not decide this step).
    pub fn pending(&self, steps: usize) -> bool {
        self.to.is_some() && self.done < steps
    }

    /// The command for this control step of the current hold; None when the hold is over
    /// (the policy decides and calls [`ActionHold::start`]).
    pub fn next(&mut self, steps: usize, interpolate: bool) -> Option<Action> {
        if !self.pending(steps) {
            return None;
        }
        self.done += 1;
        Some(self.command(steps, interpolate))
    }

    /// Begins holding `target` and returns the command for its first control step.
    pub fn start(&mut self, target: Action, steps: usize, interpolate: bool) -> Action {
        // The previous hold's target is the command the arm was last sent toward.
        self.from = self.to;
        self.to = Some(target);
        self.done = 1;
        self.command(steps, interpolate)
    }

    /// The command `done` steps into the hold: the target itself, or the interpolation from
    /// the previous target at fraction `done / steps`.
    fn command(&self, steps: usize, interpolate: bool) -> Action {
        let to = self.to.expect("command is only called inside a hold");
        let from = match (interpolate, self.from) {
            (true, Some(from)) if steps > 1 => from,
            _ => return to,
        };
        if self.done >= steps {
            // Exactly the target at the end (slerp may return its negation).
            return to;
        }
        let s = self.done as f32 / steps as f32;
        let (p0, p1) = (from.pos(), to.pos());
        let pos = [0, 1, 2].map(|k| p0[k] + (p1[k] - p0[k]) * s);
        Action::new(pos, quat_slerp(from.quat(), to.quat(), s), to.gripper())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn act(x: f32, g: f32) -> Action {
        Action::new([x, 0.0, 1.0], [0.0, 0.0, 0.0, 1.0], g)
    }

    #[test]
    fn holds_each_target_for_the_given_steps() {
        let mut h = ActionHold::default();
        assert!(!h.pending(3));
        assert_eq!(h.next(3, false), None);
        assert_eq!(h.start(act(1.0, 0.0), 3, false), act(1.0, 0.0));
        assert_eq!(h.next(3, false), Some(act(1.0, 0.0)));
        assert_eq!(h.next(3, false), Some(act(1.0, 0.0)));
        assert!(!h.pending(3));
        assert_eq!(h.next(3, false), None);
        // One step per hold is plain execution.
        assert_eq!(h.start(act(2.0, 1.0), 1, false), act(2.0, 1.0));
        assert!(!h.pending(1));
    }

    #[test]
    fn interpolates_from_the_previous_target_and_switches_the_gripper_at_once() {
        let mut h = ActionHold::default();
        // No previous command at an episode start: the target itself.
        assert_eq!(h.start(act(0.0, 0.0), 4, true), act(0.0, 0.0));
        for _ in 0..3 {
            h.next(4, true);
        }
        let xs: Vec<f32> = std::iter::once(h.start(act(1.0, 1.0), 4, true))
            .chain(std::iter::from_fn(|| h.next(4, true)))
            .map(|a| {
                assert_eq!(a.gripper(), 1.0);
                a.pos()[0]
            })
            .collect();
        assert_eq!(xs, vec![0.25, 0.5, 0.75, 1.0]);
        // Orientation by slerp: halfway between identity and 90 degrees about z is 45.
        let mut h = ActionHold::default();
        h.start(act(0.0, 0.0), 2, true);
        h.next(2, true);
        let half = std::f32::consts::FRAC_1_SQRT_2;
        let turned = Action::new([0.0, 0.0, 1.0], [0.0, 0.0, half, half], 0.0);
        let q = h.start(turned, 2, true).quat();
        let want = (std::f32::consts::PI / 8.0).sin();
        assert!((q[2] - want).abs() < 1e-6, "{q:?}");
    }
}

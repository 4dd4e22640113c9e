//! The keypose hold: how long SegDiff keeps executing a keypose after its segment ended
//! (README deviation 1), and where it reads the gripper from.
//!
//! At a segment's end the keypose action is executed and held until the observed gripper
//! reaches the keypose's command or settles short of it (fingers stopped by a grasped
//! object), for at most `keypose_hold` steps. The native tasks observe the gripper's
//! closure (0 open .. 1 closed) directly. robosuite observes finger positions
//! (`robot0_gripper_qpos`), so a closure is the first finger's position mapped between its
//! open and closed ends: by default the training demonstrations' raw extremes of that
//! finger, stored in the checkpoint sidecar ([`FingerRange`]). The observation normaliser's
//! range is not those extremes: it is floored (README deviation 5) and, for a range under
//! the floor, widened about its middle, which made an open finger read 0.41 on Lift.

use serde::{Deserialize, Serialize};

use segbench_core::{Action, ObsLayout};

use crate::common::error::{EngineError, Result};
use crate::samples::TrainEpisode;

/// The observation field that holds robosuite's finger positions.
pub const FINGER_FIELD: &str = "robot0_gripper_qpos";

/// A gripper that moved less than this (0..1 units) in a step has settled, e.g. fingers
/// stopped by a grasped object short of the commanded closure.
const GRIPPER_SETTLED: f32 = 0.01;

/// A finger whose range is narrower than this (metres) gives no closure reading.
const FINGER_MIN_RANGE: f32 = 1e-4;

/// Closure travel (0..1 units) after which a lagging reading has started to move: a tenth of
/// the fingers' range (2.5 mm on Square), beyond the first steps' creep.
const FINGER_STARTED: f32 = 0.1;

/// The first finger's positions at the gripper's two ends (metres).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FingerRange {
    /// The position the fingers open to (robosuite's grippers open at their largest).
    pub open: f32,
    /// The most closed position (in demonstrations: closed on the smallest grasped part).
    pub closed: f32,
}

impl FingerRange {
    /// The raw extremes of the first finger over every demonstration frame; `None` when the
    /// layout has no finger field or no frames.
    pub fn of_demos(episodes: &[TrainEpisode], layout: &ObsLayout) -> Option<Self> {
        let i = layout.field(FINGER_FIELD).ok()?.start;
        let values = episodes
            .iter()
            .flat_map(|e| &e.obs)
            .filter_map(|o| o.get(i));
        let (lo, hi) = values.fold((f32::INFINITY, f32::NEG_INFINITY), |(lo, hi), &v| {
            (lo.min(v), hi.max(v))
        });
        (lo <= hi).then_some(FingerRange {
            open: hi,
            closed: lo,
        })
    }

    /// From an explicit `[closed, open]` option, checked.
    pub fn from_option(range: [f32; 2]) -> Result<Self> {
        let [closed, open] = range;
        if !(closed.is_finite() && open.is_finite() && open - closed > FINGER_MIN_RANGE) {
            return Err(EngineError::invalid(
                "finger_range",
                format!("[{closed}, {open}]"),
                format!(
                    "[closed, open] finger positions in metres, open - closed > {FINGER_MIN_RANGE}"
                ),
            ));
        }
        Ok(FingerRange { open, closed })
    }
}

/// Which finger range the hold maps robosuite's finger position with (the inference option
/// `finger_reading`); native tasks read their closure field whatever it says.
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum FingerReading {
    /// The training demonstrations' raw extremes (the sidecar's `finger_range`, or the
    /// `finger_range` option). Default.
    #[default]
    Data,
    /// The observation normaliser's floored range (session 16's reading, kept to compare).
    Normaliser,
    /// No reading: a hold lasts one step (the rule before the hold read fingers).
    Off,
}

impl FingerReading {
    /// Whether this is the default (kept out of serialised configs, so content keys of
    /// existing sweeps are unchanged).
    pub fn is_default(&self) -> bool {
        *self == Self::default()
    }
}

/// Where the keypose hold reads the gripper's closure (0 open .. 1 closed) from.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum GripperReading {
    /// A `gripper` field that is the closure itself (the native tasks).
    Closure(usize),
    /// robomimic's `robot0_gripper_qpos` (robosuite): the first finger's position, mapped
    /// to a closure between the ends of `range`.
    Finger { index: usize, range: FingerRange },
}

impl GripperReading {
    /// The reading for a layout. `data`: the demonstrations' finger range (the option's,
    /// else the sidecar's; a finger layout with neither is an error naming the fix);
    /// `normaliser`: the fitted observation normaliser's per-dimension range. `None` when
    /// the layout has neither field, the reading is `off`, or the range is empty.
    pub fn for_layout(
        layout: &ObsLayout,
        reading: FingerReading,
        data_range: Option<FingerRange>,
        obs_min: &[f32],
        obs_max: &[f32],
    ) -> Result<Option<Self>> {
        if let Ok(g) = layout.field("gripper") {
            return Ok(Some(Self::Closure(g.start)));
        }
        let Ok(f) = layout.field(FINGER_FIELD) else {
            return Ok(None);
        };
        let range = match reading {
            FingerReading::Off => return Ok(None),
            FingerReading::Data => data_range.ok_or_else(|| {
                EngineError::invalid(
                    "finger_reading",
                    "data (the checkpoint has no finger_range: it predates it)",
                    "finger_range = [closed, open] in metres (the demos' extremes of the \
                     first robot0_gripper_qpos finger), or finger_reading = \"normaliser\" \
                     or \"off\"",
                )
            })?,
            FingerReading::Normaliser => match (obs_max.get(f.start), obs_min.get(f.start)) {
                (Some(&open), Some(&closed)) => FingerRange { open, closed },
                _ => return Ok(None),
            },
        };
        Ok(
            (range.open - range.closed > FINGER_MIN_RANGE).then_some(Self::Finger {
                index: f.start,
                range,
            }),
        )
    }

    /// The closure in `obs`, 0 open .. 1 closed (clamped for a finger).
    pub fn closure(&self, obs: &[f32]) -> f32 {
        match *self {
            Self::Closure(i) => obs[i],
            Self::Finger { index, range } => {
                ((range.open - obs[index]) / (range.open - range.closed)).clamp(0.0, 1.0)
            }
        }
    }

    /// Whether the reading trails the command by a few steps: robosuite's fingers barely
    /// move in the first steps after a new command (measured on Square: 0.040, 0.039,
    /// 0.039, 0.038, 0.036 m over the five steps after a close), so "has not moved" there
    /// means "not started", not "stopped by an object", until the fingers have travelled
    /// [`FINGER_STARTED`] from where the hold began.
    fn lags(&self) -> bool {
        matches!(self, Self::Finger { .. })
    }
}

/// Whether a gripper command is within `tolerance` of open (0) or closed (1). Demonstrations
/// only open or close; a command between (a keypose the model blurred between two, e.g.
/// 0.65 above Lift's cube) is executed for one step but not held on robosuite: held, it
/// half-closed the fingers before the grasp and the next prediction, from fingers no demo
/// had while approaching, put the grasp 2.5 cm too high (traced, Lift seed 1 episode 11).
fn decisive(command: f32, tolerance: f32) -> bool {
    command <= tolerance || command >= 1.0 - tolerance
}

/// A keypose executed after its segment ended.
#[derive(Debug, Clone, Copy)]
pub struct Hold {
    /// The keypose action being executed.
    pub keypose: Action,
    /// Hold steps left.
    pub left: usize,
    /// Observed gripper closure at the previous hold step (None on the first).
    last_gripper: Option<f32>,
    /// Closure at the first hold step (None before it): a lagging reading must have
    /// travelled from it before it can count as settled.
    start: Option<f32>,
}

impl Hold {
    /// A hold of `keypose` begun at arrival, with `left` more steps allowed.
    pub fn new(keypose: Action, left: usize) -> Self {
        Hold {
            keypose,
            left,
            last_gripper: None,
            start: None,
        }
    }

    /// Has the observed gripper reached the keypose's command within `tolerance`, or
    /// settled short of it (a grasped object stops the fingers)? A reading that lags the
    /// command (robosuite's fingers) settles only once it has moved, and holds only a
    /// decisive command (within `tolerance` of open or closed); with no reading a hold is
    /// done at once.
    pub fn done(&self, reading: Option<GripperReading>, obs: &[f32], tolerance: f32) -> bool {
        let Some(g) = reading else { return true };
        let command = self.keypose.gripper();
        if g.lags() && !decisive(command, tolerance) {
            return true;
        }
        let now = g.closure(obs);
        let reached = (now - command).abs() <= tolerance;
        let started = !g.lags()
            || self
                .start
                .is_some_and(|s| (now - s).abs() >= FINGER_STARTED);
        let settled = self
            .last_gripper
            .is_some_and(|prev| (now - prev).abs() < GRIPPER_SETTLED);
        reached || (settled && started)
    }

    /// The hold one step later, with this step's observation: `None` when it is over (out
    /// of steps, or [`Hold::done`]), else the hold with one step fewer left.
    pub fn advance(
        self,
        reading: Option<GripperReading>,
        obs: &[f32],
        tolerance: f32,
    ) -> Option<Hold> {
        if self.left == 0 || self.done(reading, obs, tolerance) {
            return None;
        }
        let now = reading.map(|g| g.closure(obs));
        Some(Hold {
            left: self.left - 1,
            last_gripper: now,
            start: self.start.or(now),
            ..self
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn robomimic_layout() -> ObsLayout {
        ObsLayout::from_sizes(&[
            ("robot0_eef_pos", 3),
            ("robot0_eef_quat", 4),
            ("robot0_gripper_qpos", 2),
            ("object", 3),
        ])
    }

    /// The Square demos' finger range: 0.04 open .. 0.015 closed on the nut's handle.
    const SQUARE: FingerRange = FingerRange {
        open: 0.04,
        closed: 0.015,
    };

    fn finger(range: FingerRange) -> Option<GripperReading> {
        Some(GripperReading::Finger { index: 7, range })
    }

    #[test]
    fn the_gripper_is_read_from_the_closure_field_or_the_first_finger() {
        let native = ObsLayout::from_sizes(&[("eef_pos", 3), ("gripper", 1), ("object", 3)]);
        let none = [0.0; 7];
        let read = |layout: &ObsLayout, how, data, lo: &[f32], hi: &[f32]| {
            GripperReading::for_layout(layout, how, data, lo, hi)
        };
        for how in [
            FingerReading::Data,
            FingerReading::Normaliser,
            FingerReading::Off,
        ] {
            assert_eq!(
                read(&native, how, None, &none, &none).unwrap(),
                Some(GripperReading::Closure(3))
            );
        }
        let g = read(
            &robomimic_layout(),
            FingerReading::Data,
            Some(SQUARE),
            &[],
            &[],
        )
        .unwrap()
        .unwrap();
        assert_eq!(g, finger(SQUARE).unwrap());
        let mut obs = [0.0; 12];
        obs[7] = 0.04;
        assert_eq!(g.closure(&obs), 0.0);
        obs[7] = 0.0275;
        assert!((g.closure(&obs) - 0.5).abs() < 1e-6);
        obs[7] = 0.001; // past the training range (closed on nothing): clamped
        assert_eq!(g.closure(&obs), 1.0);
        // The normaliser's range, on request: Lift's floored [-0.02, 0.08] reads an open
        // finger (0.039) as 0.41 closed, the bug the data range fixes.
        let (mut lo, mut hi) = ([0.0; 12], [0.0; 12]);
        lo[7] = -0.02;
        hi[7] = 0.08;
        let n = read(
            &robomimic_layout(),
            FingerReading::Normaliser,
            Some(SQUARE),
            &lo,
            &hi,
        )
        .unwrap()
        .unwrap();
        obs[7] = 0.039;
        assert!((n.closure(&obs) - 0.41).abs() < 1e-6);
        // Off, an empty range, or no gripper field at all: no reading.
        assert_eq!(
            read(
                &robomimic_layout(),
                FingerReading::Off,
                Some(SQUARE),
                &lo,
                &hi
            )
            .unwrap(),
            None
        );
        assert_eq!(
            read(
                &robomimic_layout(),
                FingerReading::Normaliser,
                None,
                &hi,
                &hi
            )
            .unwrap(),
            None
        );
        let bare = ObsLayout::from_sizes(&[("robot0_eef_pos", 3), ("object", 3)]);
        assert_eq!(
            read(&bare, FingerReading::Data, None, &none, &none).unwrap(),
            None
        );
        // A finger layout without a data range (an old checkpoint) names the fix.
        let e = read(&robomimic_layout(), FingerReading::Data, None, &lo, &hi)
            .unwrap_err()
            .to_string();
        assert!(
            e.contains("finger_range") && e.contains("normaliser"),
            "{e}"
        );
    }

    #[test]
    fn the_data_range_is_the_demos_raw_extremes_and_options_are_checked() {
        let frame = |f: f32| {
            let mut o = vec![0.0; 12];
            o[7] = f;
            o
        };
        let ep = |fs: &[f32]| TrainEpisode {
            obs: fs.iter().map(|&f| frame(f)).collect(),
            actions: Vec::new(),
        };
        let eps = [ep(&[0.04, 0.03, 0.021]), ep(&[0.0399, 0.02])];
        assert_eq!(
            FingerRange::of_demos(&eps, &robomimic_layout()),
            Some(FingerRange {
                open: 0.04,
                closed: 0.02
            })
        );
        let bare = ObsLayout::from_sizes(&[("robot0_eef_pos", 3), ("object", 3)]);
        assert_eq!(FingerRange::of_demos(&eps, &bare), None);
        assert_eq!(FingerRange::of_demos(&[], &robomimic_layout()), None);
        assert_eq!(FingerRange::from_option([0.015, 0.04]).unwrap(), SQUARE);
        for bad in [[0.04, 0.015], [0.02, 0.02], [f32::NAN, 0.04]] {
            let e = FingerRange::from_option(bad).unwrap_err().to_string();
            assert!(
                e.contains("finger_range") && e.contains("[closed, open]"),
                "{e}"
            );
        }
    }

    /// Replays a hold over finger positions through [`Hold::advance`], as the policy does;
    /// returns the number of steps it lasted (the arrival step included).
    fn hold_steps(reading: Option<GripperReading>, fingers: &[f32], cap: usize) -> usize {
        let keypose = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 1.0);
        let mut hold = Hold::new(keypose, cap - 1);
        let mut steps = 1;
        for &f in fingers {
            let mut obs = [0.0; 12];
            obs[7] = f;
            match hold.advance(reading, &obs, 0.25) {
                Some(h) => hold = h,
                None => break,
            }
            steps += 1;
        }
        steps
    }

    #[test]
    fn a_lagging_finger_holds_the_keypose_until_it_has_closed() {
        let g = finger(SQUARE);
        // Measured on Square after a close command: still for two steps, then closing onto
        // the handle, stopping at 0.016.
        let fingers = [
            0.040, 0.039, 0.039, 0.038, 0.036, 0.033, 0.029, 0.024, 0.020, 0.017, 0.016, 0.016,
        ];
        let held = hold_steps(g, &fingers, 20);
        // Until the fingers reach the command's closure (within 0.25: 0.0212 m), not the
        // second step's "no motion".
        assert_eq!(held, 9, "held {held} steps");
        // The cap still bounds it, and without a reading the hold is one step (the old rule).
        assert_eq!(hold_steps(g, &fingers, 4), 4);
        assert_eq!(hold_steps(None, &fingers, 20), 1);
        // Fingers stopped by an object short of the command settle once they have started.
        let short = [0.040, 0.039, 0.036, 0.032, 0.030, 0.030, 0.030];
        assert_eq!(hold_steps(g, &short, 20), 6);
        // A closure field (native tasks) keeps the rule without the lag allowance: no motion
        // on the second step ends the hold.
        assert_eq!(
            hold_steps(Some(GripperReading::Closure(7)), &[0.0, 0.0, 0.0], 20),
            2
        );
    }

    #[test]
    fn an_indecisive_command_is_not_held_on_fingers_but_is_on_a_closure_field() {
        let blurred = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.65);
        let mut obs = [0.0; 12];
        obs[7] = 0.039;
        let hold = Hold::new(blurred, 9);
        assert!(hold.advance(finger(SQUARE), &obs, 0.25).is_none());
        // 0.75 and above (or 0.25 and below) is a grasp (release) and is held.
        let close = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.75);
        assert!(Hold::new(close, 9)
            .advance(finger(SQUARE), &obs, 0.25)
            .is_some());
        // Native tasks keep their rule bit for bit: a closure of 0 is 0.65 from the command,
        // not yet reached, and the first step has no motion to call settled.
        assert!(hold
            .advance(Some(GripperReading::Closure(7)), &[0.0; 12], 0.25)
            .is_some());
    }

    #[test]
    fn an_open_keypose_with_open_fingers_is_held_one_step_with_the_data_range() {
        // Lift's pre-grasp keypose commands open while the fingers are open (0.039 m). With
        // the demos' range [0.02, 0.04] that reads as reached at once; with the normaliser's
        // floored [-0.02, 0.08] it read 0.41 and was held the full cap.
        let open_keypose = Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.0);
        let lift = FingerRange {
            open: 0.04,
            closed: 0.02,
        };
        let floored = FingerRange {
            open: 0.08,
            closed: -0.02,
        };
        let still = [0.039_f32; 12];
        let steps = |range| {
            let mut hold = Hold::new(open_keypose, 9);
            let mut n = 1;
            for &f in &still {
                let mut obs = [0.0; 12];
                obs[7] = f;
                match hold.advance(finger(range), &obs, 0.25) {
                    Some(h) => hold = h,
                    None => break,
                }
                n += 1;
            }
            n
        };
        assert_eq!(steps(lift), 1);
        assert_eq!(steps(floored), 10);
    }
}

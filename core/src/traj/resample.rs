//! Resampling variable-length action sequences to a fixed length `L`.
//!
//! SegDiff's sub-trajectories `a_{t:k_m}` have variable length; the paper interpolates each
//! to a fixed `L` "using cubic spline interpolation for translation and spherical linear
//! interpolation for rotation". Here: a sequence of `n` actions is parameterised by its step
//! index `u in [0, n - 1]` and evaluated at `L` evenly spaced `u_j = j (n - 1) / (L - 1)`, so
//! both endpoints are hit exactly.
//!
//! - Translation: a natural cubic spline through the `n` positions (second derivative zero
//!   at both ends; the tridiagonal system is solved here, no crate offers it), or piecewise
//!   linear with [`Interpolation::Linear`] (the paper's ablation).
//! - Rotation: slerp between neighbouring original quaternions along the shorter arc.
//! - Gripper: piecewise constant, the value of the original sample at or before `u`
//!   (`g[floor(u)]`), because the gripper command is a discrete open/close decision and an
//!   interpolated 0.5 would be neither; the last output takes the last sample's value.
//!
//! Output samples that fall on an original step (always the first and the last) reproduce
//! that action bit for bit. `u_j` is split into step and fraction with integer arithmetic,
//! so "falls on a step" is exact, not subject to rounding. Arithmetic is f64 internally.

use serde::{Deserialize, Serialize};

use crate::action::{Action, ACTION_DIM};
use crate::error::CoreError;
use crate::rotation::{quat_normalize, quat_slerp};

/// How translation is interpolated (rotation is always slerp, gripper always held).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Interpolation {
    /// Natural cubic spline (the paper's choice). Serialised as `"cubic"`.
    #[default]
    Cubic,
    /// Piecewise linear (ablation). Serialised as `"linear"`.
    Linear,
}

/// Solves the tridiagonal system `sub[i-1] x[i-1] + diag[i] x[i] + sup[i] x[i+1] = rhs[i]`
/// by the Thomas algorithm (no pivoting; fine for diagonally dominant systems such as the
/// spline's).
///
/// `diag` and `rhs` have length `m`, `sub` and `sup` length `m - 1` (or both 0 when `m` is 0).
/// Errors on inconsistent lengths or a zero pivot.
pub fn solve_tridiagonal(
    sub: &[f64],
    diag: &[f64],
    sup: &[f64],
    rhs: &[f64],
) -> Result<Vec<f64>, CoreError> {
    let m = diag.len();
    let off = m.saturating_sub(1);
    if rhs.len() != m || sub.len() != off || sup.len() != off {
        return Err(CoreError::Trajectory(format!(
            "tridiagonal system: diag {m}, rhs {}, sub {}, sup {} (need m, m, m-1, m-1)",
            rhs.len(),
            sub.len(),
            sup.len()
        )));
    }
    if m == 0 {
        return Ok(Vec::new());
    }
    // Forward sweep: c' and d' of the Thomas algorithm.
    let mut cp = vec![0.0; m];
    let mut dp = vec![0.0; m];
    for i in 0..m {
        let (a, cprev, dprev) = if i == 0 {
            (0.0, 0.0, 0.0)
        } else {
            (sub[i - 1], cp[i - 1], dp[i - 1])
        };
        let denom = diag[i] - a * cprev;
        if denom == 0.0 || !denom.is_finite() {
            return Err(CoreError::Trajectory(format!(
                "tridiagonal system: pivot {i} is {denom} (singular or not diagonally dominant)"
            )));
        }
        cp[i] = if i + 1 < m { sup[i] / denom } else { 0.0 };
        dp[i] = (rhs[i] - a * dprev) / denom;
    }
    let mut x = dp;
    for i in (0..m.saturating_sub(1)).rev() {
        x[i] -= cp[i] * x[i + 1];
    }
    Ok(x)
}

/// A natural cubic spline through `(x_i, y_i)`: twice continuously differentiable, cubic on
/// each interval, second derivative zero at both ends.
#[derive(Debug, Clone, PartialEq)]
pub struct NaturalCubicSpline {
    xs: Vec<f64>,
    ys: Vec<f64>,
    /// Second derivatives at the knots (`M_0 = M_{n-1} = 0`).
    m: Vec<f64>,
}

impl NaturalCubicSpline {
    /// Fits the spline. Needs at least two knots, strictly increasing finite `xs` and finite
    /// `ys` of the same length. Two knots give the straight line through them.
    pub fn new(xs: &[f64], ys: &[f64]) -> Result<Self, CoreError> {
        let n = xs.len();
        if n < 2 || ys.len() != n {
            return Err(CoreError::Trajectory(format!(
                "cubic spline needs >= 2 knots with one value each, got {n} knots and {} values",
                ys.len()
            )));
        }
        if let Some(i) = (0..n).find(|&i| !xs[i].is_finite() || !ys[i].is_finite()) {
            return Err(CoreError::Trajectory(format!(
                "cubic spline knot {i} is not finite: ({}, {})",
                xs[i], ys[i]
            )));
        }
        if let Some(i) = (1..n).find(|&i| xs[i] <= xs[i - 1]) {
            return Err(CoreError::Trajectory(format!(
                "cubic spline knots must be strictly increasing: x[{i}] = {} after {}",
                xs[i],
                xs[i - 1]
            )));
        }
        // Interior equations i = 1..n-2:
        // h_{i-1} M_{i-1} + 2 (h_{i-1} + h_i) M_i + h_i M_{i+1}
        //   = 6 ((y_{i+1} - y_i) / h_i - (y_i - y_{i-1}) / h_{i-1}),  M_0 = M_{n-1} = 0.
        let h: Vec<f64> = (0..n - 1).map(|i| xs[i + 1] - xs[i]).collect();
        let k = n - 2;
        let diag: Vec<f64> = (1..=k).map(|i| 2.0 * (h[i - 1] + h[i])).collect();
        let off: Vec<f64> = (2..=k).map(|i| h[i - 1]).collect();
        let rhs: Vec<f64> = (1..=k)
            .map(|i| 6.0 * ((ys[i + 1] - ys[i]) / h[i] - (ys[i] - ys[i - 1]) / h[i - 1]))
            .collect();
        let inner = solve_tridiagonal(&off, &diag, &off, &rhs)?;
        let mut m = Vec::with_capacity(n);
        m.push(0.0);
        m.extend(inner);
        m.push(0.0);
        Ok(NaturalCubicSpline {
            xs: xs.to_vec(),
            ys: ys.to_vec(),
            m,
        })
    }

    /// Spline through `ys` at unit-spaced knots `0, 1, ..., n - 1`.
    pub fn uniform(ys: &[f64]) -> Result<Self, CoreError> {
        let xs: Vec<f64> = (0..ys.len()).map(|i| i as f64).collect();
        Self::new(&xs, ys)
    }

    /// Second derivatives at the knots.
    pub fn second_derivatives(&self) -> &[f64] {
        &self.m
    }

    /// Value at `x`; `x` outside `[x_0, x_{n-1}]` is clamped to the nearest end.
    pub fn eval(&self, x: f64) -> f64 {
        let n = self.xs.len();
        let x = x.clamp(self.xs[0], self.xs[n - 1]);
        // Interval i with xs[i] <= x <= xs[i+1].
        let i = self.xs.partition_point(|&k| k <= x).clamp(1, n - 1) - 1;
        let h = self.xs[i + 1] - self.xs[i];
        self.eval_interval(i, (x - self.xs[i]) / h)
    }

    /// Value on interval `i` at local fraction `b in [0, 1]`
    /// (`b = 0` gives `y_i` exactly, `b = 1` gives `y_{i+1}` exactly).
    fn eval_interval(&self, i: usize, b: f64) -> f64 {
        let a = 1.0 - b;
        let h = self.xs[i + 1] - self.xs[i];
        a * self.ys[i]
            + b * self.ys[i + 1]
            + ((a * a * a - a) * self.m[i] + (b * b * b - b) * self.m[i + 1]) * h * h / 6.0
    }
}

/// Output sample `j` of `len` over `n` inputs, as (interval start, fraction in [0, 1)).
/// A zero fraction means "exactly on input step `i`".
fn param(j: usize, n: usize, len: usize) -> (usize, f64) {
    let num = j * (n - 1);
    let den = len - 1;
    (num / den, (num % den) as f64 / den as f64)
}

/// Resamples `actions` (`n >= 1`) to exactly `len >= 2` actions (see the module docs).
///
/// One input action gives `len` copies; two give a straight line (the natural spline through
/// two points is linear). Errors on an empty input, `len < 2`, non-finite values and zero
/// quaternions.
pub fn resample_actions(
    actions: &[Action],
    len: usize,
    interp: Interpolation,
) -> Result<Vec<Action>, CoreError> {
    if len < 2 {
        return Err(CoreError::Invalid {
            what: "resample length L".into(),
            value: len.to_string(),
            accepted: "an integer >= 2".into(),
        });
    }
    let curve = ActionCurve::new(actions, interp)?;
    let n = actions.len();
    if n == 1 {
        return Ok(vec![actions[0]; len]);
    }
    Ok((0..len)
        .map(|j| {
            let (i, b) = param(j, n, len);
            curve.at(i, b)
        })
        .collect())
}

/// The curve through `actions` (step index `u in [0, n - 1]`, as in the module docs)
/// evaluated at arbitrary positions `us`, each clamped to `[0, n - 1]`. A position that is
/// exactly an integer reproduces that action bit for bit.
///
/// SegDiff's time-aware buffer update uses it to cut a trajectory at a fractional point
/// (one control step into a segment that spans several trajectory points, or a fraction
/// of one). Errors as [`resample_actions`] does on bad actions, and on a non-finite
/// position.
pub fn sample_actions_at(
    actions: &[Action],
    us: &[f64],
    interp: Interpolation,
) -> Result<Vec<Action>, CoreError> {
    let curve = ActionCurve::new(actions, interp)?;
    let last = (actions.len() - 1) as f64;
    us.iter()
        .map(|&u| {
            if !u.is_finite() {
                return Err(CoreError::Invalid {
                    what: "curve position".into(),
                    value: u.to_string(),
                    accepted: format!("a finite number in [0, {last}]"),
                });
            }
            let u = u.clamp(0.0, last);
            // Split into step and fraction; the last step is the end of the last interval.
            let i = (u.floor() as usize).min(actions.len().saturating_sub(2));
            Ok(curve.at(i, u - i as f64))
        })
        .collect()
}

/// The interpolating curve through a checked action sequence: the spline per translation
/// axis (cubic) and the normalised quaternions (slerp), shared by the resamplers.
struct ActionCurve<'a> {
    actions: &'a [Action],
    quats: Vec<[f64; 4]>,
    splines: Option<Vec<NaturalCubicSpline>>,
}

impl<'a> ActionCurve<'a> {
    fn new(actions: &'a [Action], interp: Interpolation) -> Result<Self, CoreError> {
        if actions.is_empty() {
            return Err(CoreError::Trajectory(
                "resampling needs at least one action, got none".into(),
            ));
        }
        for (t, a) in actions.iter().enumerate() {
            if let Some(i) = a.0.iter().position(|v| !v.is_finite()) {
                return Err(CoreError::Trajectory(format!(
                    "resampling: action {t} component {i} is not finite ({})",
                    a.0[i]
                )));
            }
        }
        let quats: Vec<[f64; 4]> = actions
            .iter()
            .enumerate()
            .map(|(t, a)| {
                let q = a.quat();
                quat_normalize([q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]).map_err(|_| {
                    CoreError::Trajectory(format!("resampling: action {t} has a zero quaternion"))
                })
            })
            .collect::<Result<_, _>>()?;
        let splines = match interp {
            Interpolation::Cubic if actions.len() > 1 => {
                let mut s = Vec::with_capacity(3);
                for d in 0..3 {
                    let ys: Vec<f64> = actions.iter().map(|a| a.0[d] as f64).collect();
                    s.push(NaturalCubicSpline::uniform(&ys)?);
                }
                Some(s)
            }
            _ => None,
        };
        Ok(ActionCurve {
            actions,
            quats,
            splines,
        })
    }

    /// The curve on interval `i` at fraction `b in [0, 1]`; `b == 0` is action `i` itself,
    /// `b == 1` action `i + 1`.
    fn at(&self, i: usize, b: f64) -> Action {
        if b == 0.0 || self.actions.len() == 1 {
            return self.actions[i];
        }
        if b >= 1.0 {
            return self.actions[i + 1];
        }
        let (a0, a1) = (&self.actions[i], &self.actions[i + 1]);
        let mut v = [0.0f32; ACTION_DIM];
        for d in 0..3 {
            v[d] = match &self.splines {
                Some(s) => s[d].eval_interval(i, b) as f32,
                None => ((1.0 - b) * a0.0[d] as f64 + b * a1.0[d] as f64) as f32,
            };
        }
        let q = quat_slerp(self.quats[i], self.quats[i + 1], b);
        for d in 0..4 {
            v[3 + d] = q[d] as f32;
        }
        v[7] = a0.gripper();
        Action(v)
    }
}

/// [`resample_actions`] over a flat row-major buffer of `n` rows of [`ACTION_DIM`] values;
/// returns `len` rows, flat.
pub fn resample_flat(
    rows: &[f32],
    len: usize,
    interp: Interpolation,
) -> Result<Vec<f32>, CoreError> {
    if rows.is_empty() || !rows.len().is_multiple_of(ACTION_DIM) {
        return Err(CoreError::Trajectory(format!(
            "flat action buffer has {} values; need a non-zero multiple of {ACTION_DIM}",
            rows.len()
        )));
    }
    let actions: Vec<Action> = rows
        .chunks_exact(ACTION_DIM)
        .map(|r| Action::from_slice(r).map_err(|e| CoreError::Trajectory(e.to_string())))
        .collect::<Result<_, _>>()?;
    Ok(resample_actions(&actions, len, interp)?
        .iter()
        .flat_map(|a| a.0)
        .collect())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::rotation::{quat_angle, quat_geodesic_distance};
    use approx::assert_abs_diff_eq;
    use std::f64::consts::FRAC_PI_2;

    #[test]
    fn spline_through_0_1_0_matches_hand_computation() {
        // Points (0,0), (1,1), (2,0): 4 M_1 = 6 (0 - 2 + 0) => M_1 = -3, and on [0, 1]
        // S(x) = x - (x^3 - x) / 2 = 1.5 x - 0.5 x^3, so S(0.5) = 0.6875, S(0.25) =
        // 0.3671875; symmetric on [1, 2].
        let s = NaturalCubicSpline::uniform(&[0.0, 1.0, 0.0]).unwrap();
        assert_eq!(s.second_derivatives(), &[0.0, -3.0, 0.0]);
        assert_abs_diff_eq!(s.eval(0.5), 0.6875, epsilon = 1e-15);
        assert_abs_diff_eq!(s.eval(1.5), 0.6875, epsilon = 1e-15);
        assert_abs_diff_eq!(s.eval(0.25), 0.3671875, epsilon = 1e-15);
        assert_abs_diff_eq!(s.eval(1.75), 0.3671875, epsilon = 1e-15);
        assert_eq!(s.eval(1.0), 1.0);
        assert_eq!(s.eval(-1.0), 0.0); // clamped
    }

    #[test]
    fn spline_through_four_points_matches_hand_computation() {
        // (0,0),(1,1),(2,0),(3,1): 4 M1 + M2 = -12, M1 + 4 M2 = 12 => M1 = -4, M2 = 4.
        // S(0.5) = 0.5 + (0.125 - 0.5)(-4)/6 = 0.75; S(1.5) = 0.5 + 0 = 0.5; S(2.5) = 0.25.
        let s = NaturalCubicSpline::uniform(&[0.0, 1.0, 0.0, 1.0]).unwrap();
        let m = s.second_derivatives();
        assert_abs_diff_eq!(m[1], -4.0, epsilon = 1e-12);
        assert_abs_diff_eq!(m[2], 4.0, epsilon = 1e-12);
        assert_abs_diff_eq!(s.eval(0.5), 0.75, epsilon = 1e-12);
        assert_abs_diff_eq!(s.eval(1.5), 0.5, epsilon = 1e-12);
        assert_abs_diff_eq!(s.eval(2.5), 0.25, epsilon = 1e-12);
        // Non-uniform knots: (0,0),(1,1),(3,0): h = 1, 2; 6 M1 = 6 (-1/2 - 1) => M1 = -1.5.
        let s = NaturalCubicSpline::new(&[0.0, 1.0, 3.0], &[0.0, 1.0, 0.0]).unwrap();
        assert_abs_diff_eq!(s.second_derivatives()[1], -1.5, epsilon = 1e-12);
        // On [0,1]: S = x + (x^3 - x)(-1.5)/6 => S(0.5) = 0.5 + 0.09375 = 0.59375.
        assert_abs_diff_eq!(s.eval(0.5), 0.59375, epsilon = 1e-12);
    }

    #[test]
    fn spline_bad_input() {
        assert!(NaturalCubicSpline::uniform(&[1.0]).is_err());
        assert!(NaturalCubicSpline::new(&[0.0, 0.0], &[1.0, 2.0]).is_err());
        assert!(NaturalCubicSpline::new(&[0.0, 1.0], &[1.0, f64::NAN]).is_err());
        assert!(solve_tridiagonal(&[1.0], &[0.0, 1.0], &[1.0], &[1.0, 1.0]).is_err());
        // A known 3x3 system: [[2,1,0],[1,2,1],[0,1,2]] x = [4,8,8] => x = [1,2,3].
        let x = solve_tridiagonal(&[1.0, 1.0], &[2.0, 2.0, 2.0], &[1.0, 1.0], &[4.0, 8.0, 8.0])
            .unwrap();
        for (a, b) in x.iter().zip([1.0, 2.0, 3.0]) {
            assert_abs_diff_eq!(*a, b, epsilon = 1e-12);
        }
    }

    fn line(n: usize) -> Vec<Action> {
        (0..n)
            .map(|i| {
                let s = i as f32;
                Action::new([0.1 + 0.02 * s, -0.3 * s, 0.5], [0.0, 0.0, 0.0, 1.0], 0.0)
            })
            .collect()
    }

    #[test]
    fn resample_known_values_and_endpoints() {
        // Positions x: 0, 1, 0 resampled to 5 -> 0, 0.6875, 1, 0.6875, 0 (cubic).
        let acts: Vec<Action> = [0.0f32, 1.0, 0.0]
            .iter()
            .map(|&x| Action::new([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 0.0))
            .collect();
        let r = resample_actions(&acts, 5, Interpolation::Cubic).unwrap();
        let xs: Vec<f32> = r.iter().map(|a| a.0[0]).collect();
        assert_eq!(xs, vec![0.0, 0.6875, 1.0, 0.6875, 0.0]);
        let r = resample_actions(&acts, 5, Interpolation::Linear).unwrap();
        let xs: Vec<f32> = r.iter().map(|a| a.0[0]).collect();
        assert_eq!(xs, vec![0.0, 0.5, 1.0, 0.5, 0.0]);
        // Endpoints reproduced bit for bit for awkward lengths.
        let acts = line(7);
        for len in [2, 3, 16, 23] {
            for interp in [Interpolation::Cubic, Interpolation::Linear] {
                let r = resample_actions(&acts, len, interp).unwrap();
                assert_eq!(r.len(), len);
                assert_eq!(r[0], acts[0]);
                assert_eq!(r[len - 1], acts[6]);
            }
        }
    }

    #[test]
    fn straight_line_is_reproduced_exactly_by_the_spline() {
        let acts = line(9);
        let r = resample_actions(&acts, 33, Interpolation::Cubic).unwrap();
        for (j, a) in r.iter().enumerate() {
            let u = j as f64 * 8.0 / 32.0;
            assert_abs_diff_eq!(a.0[0] as f64, 0.1 + 0.02 * u, epsilon = 1e-6);
            assert_abs_diff_eq!(a.0[1] as f64, -0.3 * u, epsilon = 1e-6);
            assert_eq!(a.0[2], 0.5);
        }
    }

    #[test]
    fn one_and_two_points() {
        let one = line(1);
        assert_eq!(
            resample_actions(&one, 4, Interpolation::Cubic).unwrap(),
            vec![one[0]; 4]
        );
        let two = line(2);
        let r = resample_actions(&two, 5, Interpolation::Cubic).unwrap();
        let l = resample_actions(&two, 5, Interpolation::Linear).unwrap();
        for (a, b) in r.iter().zip(&l) {
            for d in 0..3 {
                assert_abs_diff_eq!(a.0[d], b.0[d], epsilon = 1e-7);
            }
        }
        assert!(resample_actions(&[], 4, Interpolation::Cubic).is_err());
        assert!(resample_actions(&two, 1, Interpolation::Cubic).is_err());
    }

    #[test]
    fn rotation_slerp_and_gripper_hold() {
        // Identity -> 90 deg about z (stored with the opposite sign) -> back, gripper 0, 1, 1.
        let h = (FRAC_PI_2 / 2.0) as f32;
        let acts = vec![
            Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 0.0),
            Action::new([0.0; 3], [0.0, 0.0, -h.sin(), -h.cos()], 1.0),
            Action::new([0.0; 3], [0.0, 0.0, 0.0, 1.0], 1.0),
        ];
        let r = resample_actions(&acts, 5, Interpolation::Cubic).unwrap();
        let q = |a: &Action| {
            let q = a.quat();
            [q[0] as f64, q[1] as f64, q[2] as f64, q[3] as f64]
        };
        // u = 0.5: 45 deg about z (short arc despite the sign flip).
        assert_abs_diff_eq!(quat_angle(q(&r[1])), FRAC_PI_2 / 2.0, epsilon = 1e-6);
        assert!(r[1].0[5] > 0.0);
        assert_abs_diff_eq!(
            quat_geodesic_distance(q(&r[2]), q(&acts[1])),
            0.0,
            epsilon = 1e-7
        );
        assert_abs_diff_eq!(quat_angle(q(&r[3])), FRAC_PI_2 / 2.0, epsilon = 1e-6);
        // Gripper held from the sample at or before u: 0 (u=0), 0 (u=.5), 1, 1, 1.
        let g: Vec<f32> = r.iter().map(|a| a.gripper()).collect();
        assert_eq!(g, vec![0.0, 0.0, 1.0, 1.0, 1.0]);
    }

    #[test]
    fn flat_rows_and_serde() {
        let acts = line(4);
        let flat: Vec<f32> = acts.iter().flat_map(|a| a.0).collect();
        let r = resample_flat(&flat, 6, Interpolation::Cubic).unwrap();
        let expect: Vec<f32> = resample_actions(&acts, 6, Interpolation::Cubic)
            .unwrap()
            .iter()
            .flat_map(|a| a.0)
            .collect();
        assert_eq!(r, expect);
        assert!(resample_flat(&flat[..7], 6, Interpolation::Cubic).is_err());
        assert_eq!(
            serde_json::to_string(&Interpolation::Linear).unwrap(),
            "\"linear\""
        );
        let i: Interpolation = serde_json::from_str("\"cubic\"").unwrap();
        assert_eq!(i, Interpolation::Cubic);
        assert!(serde_json::from_str::<Interpolation>("\"Cubic\"").is_err());
    }

    #[test]
    fn sampling_at_positions_agrees_with_resampling() {
        // The positions resample_actions uses give its output bit for bit (integers exactly,
        // fractions through the same interval evaluation).
        let acts = line(7);
        for interp in [Interpolation::Cubic, Interpolation::Linear] {
            let us: Vec<f64> = (0..13).map(|j| j as f64 * 6.0 / 12.0).collect();
            let at = sample_actions_at(&acts, &us, interp).unwrap();
            assert_eq!(at, resample_actions(&acts, 13, interp).unwrap());
        }
        // A fractional cut of the 0, 1, 0 curve: u = 0.5 is the spline's 0.6875.
        let bump: Vec<Action> = [0.0f32, 1.0, 0.0]
            .iter()
            .map(|&x| Action::new([x, 0.0, 0.0], [0.0, 0.0, 0.0, 1.0], 0.0))
            .collect();
        let at = sample_actions_at(&bump, &[0.5, 2.0, 7.0, -1.0], Interpolation::Cubic).unwrap();
        assert_eq!(at[0].0[0], 0.6875);
        // The end and positions beyond it are the last action; before the start the first.
        assert_eq!(at[1], bump[2]);
        assert_eq!(at[2], bump[2]);
        assert_eq!(at[3], bump[0]);
        assert!(sample_actions_at(&bump, &[f64::NAN], Interpolation::Cubic).is_err());
        assert!(sample_actions_at(&[], &[0.0], Interpolation::Cubic).is_err());
        // One action: every position is that action.
        let one = line(1);
        assert_eq!(
            sample_actions_at(&one, &[0.0, 0.3], Interpolation::Cubic).unwrap(),
            vec![one[0]; 2]
        );
    }
}

//! Sign-consistent quaternion observations: `q` and `-q` are the same rotation, and a
//! simulator that returns "the" quaternion of a rotation canonicalises it by some rule (robosuite's
//! `mat2quat` keeps the scalar part non-negative). Where the scalar part sits near zero, as in
//! robosuite's object-to-hand quaternion of a top-down grasp (a half turn about a horizontal
//! axis), contact jitter flips the whole 4-vector from one control step to the next: measured
//! on our scripted Square demos, 11 sign flips per demo in `object[3..7]` (Can 5.7, Lift none;
//! results/reference/robomimic_report.md section 2h). A network then sees two inputs a
//! distance 2 apart for one physical state.
//!
//! The option maps every declared 4-slice to one hemisphere, `q -> -q` where `q . r < 0`, with a
//! reference `r` fitted on the training frames so that the cut (`q . r = 0`) falls where the
//! training data is sparsest: the best of 360 directions in the plane of the two principal
//! axes of `sum q q^T`. The map is stateless (the same frame always maps the same way, at
//! training and at run time), so it needs no per-episode memory; what it cannot remove is the
//! one cut itself, which a rotation on a circle must cross somewhere. Off by default
//! (the paper's observations are the simulator's); README "Deviations from the paper".

use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::common::error::{EngineError, Result};

/// Frames whose slice is shorter than this are left alone and not fitted on (robosuite's
/// first observation after a reset carries zeros in its relative-pose sensors).
const MIN_NORM: f32 = 0.5;
/// Half-width of the band around the cut counted when choosing the reference (in |q . r|).
const CUT_BAND: f64 = 0.1;
/// Candidate references: this many directions over a half turn of the principal plane.
const CANDIDATES: usize = 360;

/// One quaternion of an observation frame and the hemisphere it is mapped to.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct QuatSign {
    /// The option's text that declared it (`object[3]`, `robot0_eef_quat`).
    pub slice: String,
    /// Index of the quaternion's first value within one observation frame.
    pub start: usize,
    /// Unit reference: frames with `q . reference < 0` are negated.
    pub reference: [f32; 4],
}

impl QuatSign {
    /// Negates the slice of one frame if it lies in the far hemisphere.
    pub fn apply(&self, frame: &mut [f32]) {
        let q = &mut frame[self.start..self.start + 4];
        let dot: f32 = q.iter().zip(&self.reference).map(|(a, b)| a * b).sum();
        if dot < 0.0 {
            q.iter_mut().for_each(|v| *v = -*v);
        }
    }

    /// Checks a deserialised entry against the frame width.
    pub fn validate(&self, dim: usize) -> Result<()> {
        let norm: f32 = self.reference.iter().map(|v| v * v).sum::<f32>().sqrt();
        if self.start + 4 > dim || !(0.99..=1.01).contains(&norm) {
            return Err(EngineError::invalid(
                format!("quaternion sign entry `{}`", self.slice),
                format!("start {} with reference norm {norm}", self.start),
                format!("start + 4 <= {dim} and a unit reference"),
            ));
        }
        Ok(())
    }
}

const ACCEPTED: &str = "`field` (a field of 4 values) or `field[k]` (values k..k+4 of the field)";

/// Parses a declared slice, `field` or `field[k]`, without a layout (the config check).
pub fn parse_slice(spec: &str) -> Result<(&str, Option<usize>)> {
    let bad = || EngineError::invalid("normalizer.quat_hemisphere entry", spec, ACCEPTED);
    let (name, offset) = match spec.split_once('[') {
        None => (spec, None),
        Some((name, rest)) => {
            let k = rest
                .strip_suffix(']')
                .and_then(|k| k.parse::<usize>().ok())
                .ok_or_else(bad)?;
            (name, Some(k))
        }
    };
    if name.is_empty() || name.contains(|c: char| c.is_whitespace() || c == ']') {
        return Err(bad());
    }
    Ok((name, offset))
}

/// Resolves one declared slice, `field` (a 4-value field) or `field[k]` (4 values from index
/// `k` of the field), to its start within a frame of `layout`.
pub fn resolve_slice(spec: &str, layout: &ObsLayout) -> Result<usize> {
    let (name, offset) = parse_slice(spec)?;
    let bad = |why: String| EngineError::invalid("normalizer.quat_hemisphere entry", spec, why);
    let field = layout
        .field(name)
        .map_err(|e| bad(format!("{ACCEPTED}; {e}")))?;
    let k = offset.unwrap_or(0);
    if (offset.is_none() && field.len != 4) || k + 4 > field.len {
        return Err(bad(format!(
            "{ACCEPTED}; `{name}` has {} values",
            field.len
        )));
    }
    Ok(field.start + k)
}

/// Resolves `specs` against `layout` and fits each reference on `frames` (rows of `dim`
/// values). Duplicate or overlapping slices are an error.
pub fn fit_quat_signs(
    specs: &[String],
    layout: &ObsLayout,
    frames: &[f32],
    dim: usize,
) -> Result<Vec<QuatSign>> {
    let mut out: Vec<QuatSign> = Vec::with_capacity(specs.len());
    for spec in specs {
        let start = resolve_slice(spec, layout)?;
        if start + 4 > dim {
            return Err(EngineError::invalid(
                "normalizer.quat_hemisphere entry",
                spec,
                format!("a slice inside the {dim}-value observation frame"),
            ));
        }
        if let Some(prev) = out.iter().find(|p| p.start.abs_diff(start) < 4) {
            return Err(EngineError::invalid(
                "normalizer.quat_hemisphere entry",
                spec,
                format!("a slice not overlapping `{}`", prev.slice),
            ));
        }
        let qs: Vec<[f64; 4]> = frames
            .chunks_exact(dim)
            .map(|f| std::array::from_fn(|i| f64::from(f[start + i])))
            .filter(|q: &[f64; 4]| norm(q) >= f64::from(MIN_NORM))
            .collect();
        if qs.is_empty() {
            return Err(EngineError::invalid(
                "normalizer.quat_hemisphere entry",
                spec,
                "a slice holding unit quaternions in the training frames (all are near zero)",
            ));
        }
        out.push(QuatSign {
            slice: spec.clone(),
            start,
            reference: sparsest_cut(&qs),
        });
    }
    Ok(out)
}

fn norm(q: &[f64; 4]) -> f64 {
    q.iter().map(|v| v * v).sum::<f64>().sqrt()
}

fn dot(a: &[f64; 4], b: &[f64; 4]) -> f64 {
    a.iter().zip(b).map(|(x, y)| x * y).sum()
}

/// The reference whose cut plane has the fewest frames near it, among [`CANDIDATES`]
/// directions of the plane spanned by the two principal axes of the (sign-blind) second
/// moment `sum q q^T`; ties go to the first candidate, so the fit is deterministic.
fn sparsest_cut(qs: &[[f64; 4]]) -> [f32; 4] {
    let mut m = [[0.0f64; 4]; 4];
    for q in qs {
        let u = q.map(|v| v / norm(q));
        for i in 0..4 {
            for j in 0..4 {
                m[i][j] += u[i] * u[j];
            }
        }
    }
    let (vals, vecs) = jacobi_eigen(m);
    let mut order = [0usize, 1, 2, 3];
    order.sort_by(|&a, &b| vals[b].total_cmp(&vals[a]));
    let (e1, e2) = (vecs[order[0]], vecs[order[1]]);
    let mut best = (usize::MAX, e1);
    for c in 0..CANDIDATES {
        let a = std::f64::consts::PI * c as f64 / CANDIDATES as f64;
        let r: [f64; 4] = std::array::from_fn(|i| a.cos() * e1[i] + a.sin() * e2[i]);
        let near = qs
            .iter()
            .filter(|q| (dot(q, &r) / norm(q)).abs() < CUT_BAND)
            .count();
        if near < best.0 {
            best = (near, r);
        }
    }
    // Orient it so the map changes as few training frames as possible (the simulator's own
    // sign wherever it is already consistent; a tie keeps the candidate's sign).
    let mut r = best.1;
    let negative = qs.iter().filter(|q| dot(q, &r) < 0.0).count();
    if 2 * negative > qs.len() {
        r = r.map(|v| -v);
    }
    let n = norm(&r);
    r.map(|v| (v / n) as f32)
}

/// Eigen-decomposition of a symmetric 4x4 matrix by cyclic Jacobi rotations: eigenvalues and
/// the matching unit eigenvectors (`vecs[k]` belongs to `vals[k]`).
fn jacobi_eigen(mut a: [[f64; 4]; 4]) -> ([f64; 4], [[f64; 4]; 4]) {
    let mut v = [[0.0f64; 4]; 4];
    (0..4).for_each(|i| v[i][i] = 1.0);
    for _sweep in 0..64 {
        let off: f64 = (0..4)
            .flat_map(|i| (0..4).filter(move |&j| j != i).map(move |j| (i, j)))
            .map(|(i, j)| a[i][j] * a[i][j])
            .sum();
        if off < 1e-24 {
            break;
        }
        for p in 0..3 {
            for q in p + 1..4 {
                if a[p][q].abs() < 1e-300 {
                    continue;
                }
                let theta = (a[q][q] - a[p][p]) / (2.0 * a[p][q]);
                let t = theta.signum() / (theta.abs() + (theta * theta + 1.0).sqrt());
                let t = if theta == 0.0 { 1.0 } else { t };
                let c = 1.0 / (t * t + 1.0).sqrt();
                let s = t * c;
                // A <- J^T A J: columns p and q, then rows p and q.
                for row in a.iter_mut() {
                    let (akp, akq) = (row[p], row[q]);
                    row[p] = c * akp - s * akq;
                    row[q] = s * akp + c * akq;
                }
                let (rp, rq) = (a[p], a[q]);
                a[p] = std::array::from_fn(|k| c * rp[k] - s * rq[k]);
                a[q] = std::array::from_fn(|k| s * rp[k] + c * rq[k]);
                for row in v.iter_mut() {
                    let (vp, vq) = (row[p], row[q]);
                    row[p] = c * vp - s * vq;
                    row[q] = s * vp + c * vq;
                }
            }
        }
    }
    let vals = std::array::from_fn(|k| a[k][k]);
    let vecs = std::array::from_fn(|k| std::array::from_fn(|i| v[i][k]));
    (vals, vecs)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn layout() -> ObsLayout {
        ObsLayout::from_sizes(&[("eef_pos", 3), ("eef_quat", 4), ("object", 14)])
    }

    /// Frames of a half-turn quaternion about a horizontal axis at angle `phi`, with the
    /// sign flipped on every third frame (the simulator's canonicalisation under jitter).
    fn flipping_frames(phis: &[f64]) -> Vec<f32> {
        let dim = 21;
        let mut out = Vec::new();
        for (i, &phi) in phis.iter().enumerate() {
            let mut f = vec![0.0f32; dim];
            let s = if i % 3 == 0 { -1.0 } else { 1.0 };
            let q = [phi.cos(), phi.sin(), 0.01, 0.002];
            for k in 0..4 {
                f[10 + k] = (s * q[k]) as f32;
            }
            out.extend(f);
        }
        out
    }

    #[test]
    fn slices_resolve_by_field_and_offset_and_bad_ones_name_the_value() {
        let l = layout();
        assert_eq!(resolve_slice("eef_quat", &l).unwrap(), 3);
        assert_eq!(resolve_slice("object[3]", &l).unwrap(), 10);
        assert_eq!(resolve_slice("object[10]", &l).unwrap(), 17);
        for bad in [
            "object",
            "object[11]",
            "object[x]",
            "object[3",
            "nope",
            "eef_pos",
        ] {
            let e = resolve_slice(bad, &l).unwrap_err().to_string();
            assert!(e.contains(bad), "{e}");
        }
        let e = resolve_slice("nope", &l).unwrap_err().to_string();
        assert!(e.contains("object"), "the known fields are listed: {e}");
    }

    #[test]
    fn the_fitted_hemisphere_removes_the_flips_and_cuts_where_data_is_sparse() {
        // Axis angles spread over 0..120 degrees: the sparse part of the circle is 120..180,
        // so the cut must fall there and no training frame may lie near it.
        let phis: Vec<f64> = (0..600).map(|i| (i as f64 * 0.2).to_radians()).collect();
        let frames = flipping_frames(&phis);
        let signs = fit_quat_signs(&["object[3]".into()], &layout(), &frames, 21).unwrap();
        assert_eq!(signs.len(), 1);
        assert_eq!(signs[0].start, 10);
        let mut fixed = frames.clone();
        fixed.chunks_exact_mut(21).for_each(|f| signs[0].apply(f));
        let q = |f: &[f32]| [f[10], f[11], f[12], f[13]];
        let rows: Vec<[f32; 4]> = fixed.chunks_exact(21).map(q).collect();
        for w in rows.windows(2) {
            let d: f32 = w[0].iter().zip(&w[1]).map(|(a, b)| a * b).sum();
            assert!(d > 0.99, "consecutive frames after the fix: {w:?}");
        }
        let r = signs[0].reference;
        let cut_phi =
            (f64::from(r[1]).atan2(f64::from(r[0])).to_degrees() + 90.0).rem_euclid(180.0);
        assert!(
            (120.0..180.0).contains(&cut_phi),
            "cut at {cut_phi} deg, r {r:?}"
        );
        // Applying twice changes nothing; the raw frames were flipped on every third frame.
        let mut again = fixed.clone();
        again.chunks_exact_mut(21).for_each(|f| signs[0].apply(f));
        assert_eq!(again, fixed);
        assert_ne!(fixed, frames);
    }

    #[test]
    fn overlapping_empty_or_out_of_frame_slices_are_refused() {
        let frames = flipping_frames(&[0.1, 0.2, 0.3]);
        let l = layout();
        let two = ["object[3]".to_string(), "object[5]".to_string()];
        let e = fit_quat_signs(&two, &l, &frames, 21)
            .unwrap_err()
            .to_string();
        assert!(e.contains("object[5]") && e.contains("object[3]"), "{e}");
        let e = fit_quat_signs(&["eef_quat".into()], &l, &frames, 21)
            .unwrap_err()
            .to_string();
        assert!(e.contains("near zero"), "{e}");
        let e = fit_quat_signs(&["object[3]".into()], &l, &frames[..63], 12)
            .unwrap_err()
            .to_string();
        assert!(e.contains("12-value"), "{e}");
    }

    #[test]
    fn jacobi_recovers_a_known_spectrum() {
        let m = [
            [2.0, 1.0, 0.0, 0.0],
            [1.0, 2.0, 0.0, 0.0],
            [0.0, 0.0, 5.0, 0.0],
            [0.0, 0.0, 0.0, 0.5],
        ];
        let (vals, vecs) = jacobi_eigen(m);
        let mut sorted = vals;
        sorted.sort_by(f64::total_cmp);
        for (got, want) in sorted.iter().zip([0.5, 1.0, 3.0, 5.0]) {
            assert!((got - want).abs() < 1e-12, "{vals:?}");
        }
        for k in 0..4 {
            let mv: [f64; 4] = std::array::from_fn(|i| (0..4).map(|j| m[i][j] * vecs[k][j]).sum());
            for i in 0..4 {
                assert!((mv[i] - vals[k] * vecs[k][i]).abs() < 1e-12);
            }
        }
    }
}

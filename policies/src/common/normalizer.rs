//! Per-dimension min-max normalizer to `[-1, 1]`, diffusion_policy's "limits" mode.
//!
//! Diffusion models are trained on targets scaled to `[-1, 1]` (DDIM sampling clips its
//! clean-sample estimate to that box), so actions are normalised with
//! `y = x * scale + offset`, where `scale = 2 / (max - min)` and `offset = -1 - scale * min`
//! from the training data. A dimension whose range is below [`RANGE_EPS`] (a constant
//! gripper, a fixed height) gets `scale = 1` and is centred so its value maps to 0, as in
//! diffusion_policy, instead of dividing by ~0. The normalizer is serde-serialisable and
//! travels in the checkpoint sidecar; the same arithmetic is offered on tensors (last
//! dimension = feature) and on host slices (rows of `dim` values), with identical f32 results.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::common::error::{EngineError, Result};
use crate::common::quat_sign::{fit_quat_signs, parse_slice, resolve_slice, QuatSign};

/// Ranges below this are treated as constant dimensions.
pub const RANGE_EPS: f32 = 1e-4;

/// Fitted per-dimension affine map to `[-1, 1]`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct MinMaxNormalizer {
    /// Per-dimension minimum of the fitted data.
    pub input_min: Vec<f32>,
    /// Per-dimension maximum of the fitted data.
    pub input_max: Vec<f32>,
    /// Multiplier of `y = x * scale + offset`.
    pub scale: Vec<f32>,
    /// Offset of `y = x * scale + offset`.
    pub offset: Vec<f32>,
    /// Quaternion slices mapped to one hemisphere before the affine map (observations only,
    /// `normalizer.quat_hemisphere`; empty, and absent from the sidecar, by default).
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub quat_signs: Vec<QuatSign>,
}

impl MinMaxNormalizer {
    /// Builds the map from per-dimension minima and maxima.
    pub fn from_min_max(input_min: Vec<f32>, input_max: Vec<f32>) -> Result<Self> {
        if input_min.len() != input_max.len() || input_min.is_empty() {
            return Err(EngineError::shape(
                "normalizer min/max",
                format!("two equal non-empty lengths, min has {}", input_min.len()),
                input_max.len(),
            ));
        }
        let mut scale = Vec::with_capacity(input_min.len());
        let mut offset = Vec::with_capacity(input_min.len());
        for (i, (&lo, &hi)) in input_min.iter().zip(&input_max).enumerate() {
            if !lo.is_finite() || !hi.is_finite() || hi < lo {
                return Err(EngineError::invalid(
                    format!("normalizer range of dimension {i}"),
                    format!("[{lo}, {hi}]"),
                    "finite min <= max",
                ));
            }
            let range = hi - lo;
            if range < RANGE_EPS {
                scale.push(1.0);
                offset.push(-lo);
            } else {
                let s = 2.0 / range;
                scale.push(s);
                offset.push(-1.0 - s * lo);
            }
        }
        Ok(Self {
            input_min,
            input_max,
            scale,
            offset,
            quat_signs: Vec::new(),
        })
    }

    /// Fits on host data: `data` is rows of `dim` values (`data.len()` a positive multiple of `dim`).
    pub fn fit(data: &[f32], dim: usize) -> Result<Self> {
        if dim == 0 || data.is_empty() || !data.len().is_multiple_of(dim) {
            return Err(EngineError::shape(
                "normalizer training data",
                format!("a positive multiple of dim {dim} values"),
                data.len(),
            ));
        }
        let mut lo = vec![f32::INFINITY; dim];
        let mut hi = vec![f32::NEG_INFINITY; dim];
        for (i, &v) in data.iter().enumerate() {
            if !v.is_finite() {
                return Err(EngineError::invalid(
                    format!("normalizer training value at flat index {i}"),
                    v,
                    "finite numbers",
                ));
            }
            let d = i % dim;
            lo[d] = lo[d].min(v);
            hi[d] = hi[d].max(v);
        }
        Self::from_min_max(lo, hi)
    }

    /// Fits on a tensor of any rank >= 1 whose last dimension is the feature dimension.
    pub fn fit_tensor(data: &Tensor) -> Result<Self> {
        let dim = *data.dims().last().ok_or_else(|| {
            EngineError::shape("normalizer training data", "rank >= 1", data.dims())
        })?;
        let host = data.flatten_all()?.to_vec1::<f32>()?;
        Self::fit(&host, dim)
    }

    /// The identity map of `dim` dimensions (range exactly `[-1, 1]`).
    pub fn identity(dim: usize) -> Result<Self> {
        Self::from_min_max(vec![-1.0; dim], vec![1.0; dim])
    }

    /// Number of dimensions.
    pub fn dim(&self) -> usize {
        self.scale.len()
    }

    /// Checks internal consistency (lengths, finite non-zero scales); call after deserialising.
    pub fn validate(&self) -> Result<()> {
        let d = self.scale.len();
        if d == 0
            || self.offset.len() != d
            || self.input_min.len() != d
            || self.input_max.len() != d
        {
            return Err(EngineError::shape(
                "normalizer vectors (input_min, input_max, scale, offset)",
                "four equal non-empty lengths",
                [
                    self.input_min.len(),
                    self.input_max.len(),
                    self.scale.len(),
                    self.offset.len(),
                ],
            ));
        }
        for (i, (&s, &o)) in self.scale.iter().zip(&self.offset).enumerate() {
            if !s.is_finite() || s == 0.0 || !o.is_finite() {
                return Err(EngineError::invalid(
                    format!("normalizer scale/offset of dimension {i}"),
                    format!("{s}/{o}"),
                    "finite, non-zero scale",
                ));
            }
        }
        self.quat_signs.iter().try_for_each(|q| q.validate(d))
    }

    /// Checks internal consistency and that the map covers exactly `dim` values per row:
    /// a shorter one would otherwise be applied cyclically by the slice methods.
    pub fn validate_dim(&self, what: &str, dim: usize) -> Result<()> {
        self.validate()?;
        if self.dim() != dim {
            return Err(EngineError::shape(
                format!("{what} (values per row)"),
                dim,
                self.dim(),
            ));
        }
        Ok(())
    }

    fn check_len(&self, len: usize) -> Result<()> {
        if !len.is_multiple_of(self.dim()) {
            return Err(EngineError::shape(
                "values to (un)normalize",
                format!("a multiple of {}", self.dim()),
                len,
            ));
        }
        Ok(())
    }

    /// Normalises rows of `dim` values in place (quaternion slices to their hemisphere first).
    pub fn normalize_slice(&self, x: &mut [f32]) -> Result<()> {
        self.check_len(x.len())?;
        let d = self.dim();
        if !self.quat_signs.is_empty() {
            for row in x.chunks_exact_mut(d) {
                self.quat_signs.iter().for_each(|q| q.apply(row));
            }
        }
        for (i, v) in x.iter_mut().enumerate() {
            *v = *v * self.scale[i % d] + self.offset[i % d];
        }
        Ok(())
    }

    /// Inverts [`normalize_slice`](Self::normalize_slice) in place (up to the quaternion
    /// signs, which are not recorded).
    pub fn unnormalize_slice(&self, x: &mut [f32]) -> Result<()> {
        self.check_len(x.len())?;
        let d = self.dim();
        for (i, v) in x.iter_mut().enumerate() {
            *v = (*v - self.offset[i % d]) / self.scale[i % d];
        }
        Ok(())
    }

    fn params(&self, t: &Tensor) -> Result<(Tensor, Tensor)> {
        if !self.quat_signs.is_empty() {
            return Err(EngineError::invalid(
                "tensor (un)normalisation",
                "a normalizer with quaternion sign slices",
                "normalize_slice on host rows (the sign map is per row)",
            ));
        }
        let last = t.dims().last().copied();
        if last != Some(self.dim()) {
            return Err(EngineError::shape(
                "tensor to (un)normalize (last dimension)",
                self.dim(),
                t.dims(),
            ));
        }
        let dev: &Device = t.device();
        Ok((
            Tensor::from_slice(&self.scale, self.dim(), dev)?,
            Tensor::from_slice(&self.offset, self.dim(), dev)?,
        ))
    }

    /// Normalises a tensor whose last dimension is the feature dimension.
    pub fn normalize(&self, t: &Tensor) -> Result<Tensor> {
        let (s, o) = self.params(t)?;
        Ok(t.broadcast_mul(&s)?.broadcast_add(&o)?)
    }

    /// Inverts [`normalize`](Self::normalize).
    pub fn unnormalize(&self, t: &Tensor) -> Result<Tensor> {
        let (s, o) = self.params(t)?;
        Ok(t.broadcast_sub(&o)?.broadcast_div(&s)?)
    }
}

/// How observations and actions are normalised to `[-1, 1]`.
///
/// Min-max normalisation divides by the demonstrated range, so a dimension that barely
/// varies in the demos (the orientation of a top-down expert, an unused gripper) gets a
/// huge scale: at run time a millimetre of deviation becomes an out-of-distribution input
/// of hundreds, and for actions the network's small errors on such a dimension are passed
/// through unscaled by diffusion_policy's "constant dimension" rule. A floor on the range
/// (the range is widened symmetrically around its midpoint) bounds both effects.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct NormConfig {
    /// Minimum range of an observation dimension (its own units). Default 0.1.
    pub obs_range_floor: f32,
    /// Minimum range of an encoded action dimension (metres / rot6d units / gripper).
    /// Default 0.02.
    pub action_range_floor: f32,
    /// Observation quaternions mapped to one fitted hemisphere before normalising
    /// (`common::quat_sign`): entries `field` or `field[k]`, e.g. `["object[3]"]` for
    /// robosuite's object-to-hand quaternion on Can / Square. Empty by default (a deviation
    /// from the paper, off in every profile; absent from the serialised config when empty, so
    /// content keys of runs without it are unchanged).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub quat_hemisphere: Vec<String>,
}

impl Default for NormConfig {
    fn default() -> Self {
        NormConfig {
            obs_range_floor: 0.1,
            action_range_floor: 0.02,
            quat_hemisphere: Vec::new(),
        }
    }
}

impl NormConfig {
    /// No floor: every range is the data's own (diffusion_policy's normaliser; a constant
    /// dimension still gets [`RANGE_EPS`]'s rule). The SegDiff `paper` profile's setting.
    pub fn unfloored() -> Self {
        NormConfig {
            obs_range_floor: 0.0,
            action_range_floor: 0.0,
            quat_hemisphere: Vec::new(),
        }
    }

    /// Checks what can be checked without a layout: the floors and each slice's syntax.
    pub fn check(&self) -> Result<()> {
        for (name, v) in [
            ("normalizer.obs_range_floor", self.obs_range_floor),
            ("normalizer.action_range_floor", self.action_range_floor),
        ] {
            if !v.is_finite() || v < 0.0 {
                return Err(EngineError::invalid(name, v, "a finite number >= 0"));
            }
        }
        self.quat_hemisphere
            .iter()
            .try_for_each(|spec| parse_slice(spec).map(|_| ()))
    }

    /// Checks each quaternion slice against a task's layout (before any compute).
    pub fn check_layout(&self, layout: &ObsLayout) -> Result<()> {
        self.quat_hemisphere
            .iter()
            .try_for_each(|spec| resolve_slice(spec, layout).map(|_| ()))
    }

    /// Fits the observation normalizer on `frames` (rows of `dim` values laid out as
    /// `layout`): the quaternion slices' hemispheres first, then the floored min-max map of
    /// the sign-mapped frames.
    pub fn fit_obs(
        &self,
        frames: &[f32],
        dim: usize,
        layout: &ObsLayout,
    ) -> Result<MinMaxNormalizer> {
        if self.quat_hemisphere.is_empty() {
            return fit_normalizer(frames, dim, self.obs_range_floor);
        }
        let signs = fit_quat_signs(&self.quat_hemisphere, layout, frames, dim)?;
        let mut mapped = frames.to_vec();
        for row in mapped.chunks_exact_mut(dim) {
            signs.iter().for_each(|q| q.apply(row));
        }
        let mut norm = fit_normalizer(&mapped, dim, self.obs_range_floor)?;
        norm.quat_signs = signs;
        Ok(norm)
    }

    /// Fits the action normalizer (no quaternion mapping: actions are decoded, not read).
    pub fn fit_actions(&self, rows: &[f32], dim: usize) -> Result<MinMaxNormalizer> {
        fit_normalizer(rows, dim, self.action_range_floor)
    }
}

/// Fits a min-max normalizer on rows of `dim` values with a floor on each range.
pub fn fit_normalizer(data: &[f32], dim: usize, floor: f32) -> Result<MinMaxNormalizer> {
    let fitted = MinMaxNormalizer::fit(data, dim)?;
    let mut lo = fitted.input_min.clone();
    let mut hi = fitted.input_max.clone();
    for d in 0..dim {
        let range = hi[d] - lo[d];
        if range < floor {
            let mid = 0.5 * (hi[d] + lo[d]);
            lo[d] = mid - 0.5 * floor;
            hi[d] = mid + 0.5 * floor;
        }
    }
    MinMaxNormalizer::from_min_max(lo, hi)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn data() -> Vec<f32> {
        // 3 dims: spread, negative spread, constant.
        vec![0.0, -5.0, 0.7, 2.0, -1.0, 0.7, 1.0, -3.0, 0.7]
    }

    #[test]
    fn maps_range_to_unit_box_and_back() {
        let n = MinMaxNormalizer::fit(&data(), 3).unwrap();
        n.validate().unwrap();
        let mut x = data();
        n.normalize_slice(&mut x).unwrap();
        assert_eq!(&x[0..3], &[-1.0, -1.0, 0.0]);
        assert_eq!(&x[3..6], &[1.0, 1.0, 0.0]);
        assert!((x[6] - 0.0).abs() < 1e-6 && (x[7] - 0.0).abs() < 1e-6);
        n.unnormalize_slice(&mut x).unwrap();
        for (a, b) in x.iter().zip(data()) {
            assert!((a - b).abs() < 1e-6, "{a} {b}");
        }
    }

    #[test]
    fn tensor_and_slice_agree() {
        let n = MinMaxNormalizer::fit(&data(), 3).unwrap();
        let t = Tensor::from_vec(data(), (3, 1, 3), &Device::Cpu).unwrap();
        let nt = n.normalize(&t).unwrap();
        let mut x = data();
        n.normalize_slice(&mut x).unwrap();
        assert_eq!(nt.flatten_all().unwrap().to_vec1::<f32>().unwrap(), x);
        let back = n.unnormalize(&nt).unwrap();
        let mut y = x.clone();
        n.unnormalize_slice(&mut y).unwrap();
        assert_eq!(back.flatten_all().unwrap().to_vec1::<f32>().unwrap(), y);
        let fitted = MinMaxNormalizer::fit_tensor(&t).unwrap();
        assert_eq!(fitted, n);
    }

    #[test]
    fn serde_and_errors() {
        let n = MinMaxNormalizer::fit(&data(), 3).unwrap();
        let s = serde_json::to_string(&n).unwrap();
        let m: MinMaxNormalizer = serde_json::from_str(&s).unwrap();
        assert_eq!(n, m);
        assert!(MinMaxNormalizer::fit(&data(), 4).is_err());
        assert!(MinMaxNormalizer::fit(&[f32::NAN, 1.0], 1).is_err());
        let mut x = vec![0.0; 4];
        assert!(n.normalize_slice(&mut x).is_err());
        let t = Tensor::zeros((2, 4), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(n.normalize(&t).is_err());
        let bad = MinMaxNormalizer {
            scale: vec![0.0],
            offset: vec![0.0],
            input_min: vec![0.0],
            input_max: vec![0.0],
            quat_signs: Vec::new(),
        };
        assert!(bad.validate().is_err());
    }

    /// Frames of `[x, q0, q1, q2, q3]`: a half-turn quaternion negated on every third frame.
    fn flipping_frames() -> Vec<f32> {
        (0..40)
            .flat_map(|i| {
                let phi = 0.02 * i as f32;
                let s = if i % 3 == 0 { -1.0 } else { 1.0 };
                [i as f32, s * phi.cos(), s * phi.sin(), s * 0.01, 0.0]
            })
            .collect()
    }

    #[test]
    fn the_quaternion_hemisphere_applies_before_the_affine_map_and_is_off_by_default() {
        let layout = ObsLayout::from_sizes(&[("x", 1), ("q", 4)]);
        let frames = flipping_frames();
        let plain = NormConfig::default();
        let off = plain.fit_obs(&frames, 5, &layout).unwrap();
        assert_eq!(off, fit_normalizer(&frames, 5, 0.1).unwrap());
        // Off: absent from the serialised config and sidecar, so existing keys stay.
        assert!(!serde_json::to_string(&plain).unwrap().contains("quat"));
        assert!(!serde_json::to_string(&off).unwrap().contains("quat"));

        let on = NormConfig {
            quat_hemisphere: vec!["q".into()],
            ..NormConfig::default()
        };
        on.check().unwrap();
        let n = on.fit_obs(&frames, 5, &layout).unwrap();
        assert_eq!(n.quat_signs.len(), 1);
        // The fitted range is that of the sign-mapped data: q0 stays positive (cos of <= 0.78).
        assert!(n.input_min[1] > 0.5, "{:?}", n.input_min);
        let mut x = frames.clone();
        n.normalize_slice(&mut x).unwrap();
        let mut y = frames.clone();
        for row in y.chunks_exact_mut(5) {
            if row[1] < 0.0 {
                row[1..5].iter_mut().for_each(|v| *v = -*v);
            }
        }
        fit_normalizer(&y, 5, 0.1)
            .unwrap()
            .normalize_slice(&mut y)
            .unwrap();
        assert_eq!(x, y);
        let back: MinMaxNormalizer =
            serde_json::from_str(&serde_json::to_string(&n).unwrap()).unwrap();
        assert_eq!(back, n);
        back.validate_dim("obs", 5).unwrap();
        let t = Tensor::zeros((2, 5), candle_core::DType::F32, &Device::Cpu).unwrap();
        assert!(n
            .normalize(&t)
            .unwrap_err()
            .to_string()
            .contains("host rows"));

        for bad in ["q[", "", "q[1]x", "a b"] {
            let cfg = NormConfig {
                quat_hemisphere: vec![bad.into()],
                ..NormConfig::default()
            };
            let e = cfg.check().unwrap_err().to_string();
            assert!(e.contains("field[k]"), "{bad}: {e}");
        }
        let unknown = NormConfig {
            quat_hemisphere: vec!["nope".into()],
            ..NormConfig::default()
        };
        let e = unknown
            .fit_obs(&frames, 5, &layout)
            .unwrap_err()
            .to_string();
        assert!(e.contains("nope") && e.contains("q"), "{e}");
    }
}

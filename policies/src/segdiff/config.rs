//! SegDiff configuration: training (STM), reconstruction statistics and inference (DTE).
//!
//! Field names follow the paper and diffusion_policy (`n_obs_steps`, `interp_len` = L,
//! `eta`, `delta`, `delta_r`, `inversion_steps` = IS, `sampling_steps` = SS, `n_exec`).
//! Defaults are the paper's RLBench column of Tab. "Hyperparameters" except where the
//! field says otherwise; `quick()` is the CI-scale profile.

use serde::{Deserialize, Serialize};

use segbench_core::traj::{Interpolation, KeyposeConfig};

use crate::api::{FieldNeed, InferenceOverrides, Profile, RegistryConfig, EEF_POS};
use crate::common::checks;
use crate::common::error::{EngineError, Result};
use crate::common::optim::OptimConfig;
use crate::common::percentile::nearest_rank;
use crate::cond_model::NormConfig;
use crate::diffusion::schedule::DiffusionConfig;
use crate::diffusion::train::TrainConfig;
use crate::nets::{NetConfig, TransformerConfig};
use crate::segdiff::dte::DteMode;
use crate::segdiff::keypose_hold::{FingerRange, FingerReading};
use crate::segdiff::time_aware::BufferUpdate;

/// Which statistic of the training-set reconstruction RMSE is the DTE threshold delta.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum DeltaSpec {
    /// The maximum (paper default).
    Max,
    /// Twice the maximum.
    TwoMax,
    /// The 99th percentile.
    P99,
    /// The 95th percentile.
    P95,
    /// A fixed value (normalised action units).
    Value(f32),
}

impl DeltaSpec {
    /// Accepted spellings, for error messages.
    pub const ACCEPTED: &'static str = "max, 2max, p99, p95, or a non-negative number";

    /// Parses `max` / `2max` / `p99` / `p95` / a number.
    pub fn parse(s: &str) -> Result<Self> {
        match s.trim().to_ascii_lowercase().as_str() {
            "max" => Ok(DeltaSpec::Max),
            "2max" | "2xmax" | "2*max" => Ok(DeltaSpec::TwoMax),
            "p99" => Ok(DeltaSpec::P99),
            "p95" => Ok(DeltaSpec::P95),
            other => match other.parse::<f32>() {
                Ok(v) if v.is_finite() && v >= 0.0 => Ok(DeltaSpec::Value(v)),
                _ => Err(EngineError::invalid("delta", s, Self::ACCEPTED)),
            },
        }
    }

    /// The threshold value for the given statistics.
    pub fn resolve(self, stats: &ReconStats) -> f32 {
        match self {
            DeltaSpec::Max => stats.max,
            DeltaSpec::TwoMax => 2.0 * stats.max,
            DeltaSpec::P99 => stats.p99,
            DeltaSpec::P95 => stats.p95,
            DeltaSpec::Value(v) => v,
        }
    }
}

impl std::fmt::Display for DeltaSpec {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DeltaSpec::Max => f.write_str("max"),
            DeltaSpec::TwoMax => f.write_str("2max"),
            DeltaSpec::P99 => f.write_str("p99"),
            DeltaSpec::P95 => f.write_str("p95"),
            DeltaSpec::Value(v) => write!(f, "{v}"),
        }
    }
}

impl Serialize for DeltaSpec {
    fn serialize<S: serde::Serializer>(&self, s: S) -> std::result::Result<S::Ok, S::Error> {
        match self {
            DeltaSpec::Value(v) => s.serialize_f32(*v),
            other => s.serialize_str(&other.to_string()),
        }
    }
}

impl<'de> Deserialize<'de> for DeltaSpec {
    fn deserialize<D: serde::Deserializer<'de>>(d: D) -> std::result::Result<Self, D::Error> {
        #[derive(Deserialize)]
        #[serde(untagged)]
        enum Raw {
            Num(f64),
            Str(String),
        }
        let s = match Raw::deserialize(d)? {
            Raw::Num(v) => v.to_string(),
            Raw::Str(s) => s,
        };
        DeltaSpec::parse(&s).map_err(serde::de::Error::custom)
    }
}

/// Statistics of the DDIM reconstruction RMSE over the training set (paper appendix,
/// "DTE Threshold Analysis"), in normalised action units.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
pub struct ReconStats {
    /// Samples measured.
    pub n: usize,
    /// Maximum RMSE.
    pub max: f32,
    /// 99th percentile.
    pub p99: f32,
    /// 95th percentile.
    pub p95: f32,
    /// Mean.
    pub mean: f32,
    /// IS used for the measurement.
    pub inversion_steps: usize,
    /// SS used for the measurement.
    pub sampling_steps: usize,
}

impl ReconStats {
    /// Computes the statistics of a list of RMSE values (nearest-rank percentiles).
    pub fn from_values(values: &[f32], inversion_steps: usize, sampling_steps: usize) -> Self {
        let mut v: Vec<f32> = values.iter().copied().filter(|x| x.is_finite()).collect();
        v.sort_by(|a, b| a.total_cmp(b));
        let pct = |p: f64| nearest_rank(&v, p).unwrap_or(0.0);
        ReconStats {
            n: v.len(),
            max: v.last().copied().unwrap_or(0.0),
            p99: pct(0.99),
            p95: pct(0.95),
            mean: if v.is_empty() {
                0.0
            } else {
                v.iter().sum::<f32>() / v.len() as f32
            },
            inversion_steps,
            sampling_steps,
        }
    }
}

/// How the reconstruction statistics are measured after training.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct ReconConfig {
    /// Measure at most this many training samples (evenly strided, deterministic); 0 = all.
    /// Default 0: the paper's max is over the training set. The quick profile caps it at
    /// 512 (README "Deviations from the paper").
    pub max_samples: usize,
    /// Samples per batched inversion + sampling pass. Default 256.
    pub batch_size: usize,
}

impl Default for ReconConfig {
    fn default() -> Self {
        ReconConfig {
            max_samples: 0,
            batch_size: 256,
        }
    }
}

/// Inference-time settings: the axes of the paper's DTE ablations. Changing them never
/// requires retraining.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegDiffInference {
    /// RAND / INV / DTE. Default `dte`.
    pub mode: DteMode,
    /// Update factor eta in [0, 1]. Default 0.25.
    pub eta: f32,
    /// Threshold delta. Default `max`.
    pub delta: DeltaSpec,
    /// DDIM sampling steps SS. Default 50.
    #[serde(alias = "ss")]
    pub sampling_steps: usize,
    /// DDIM inversion steps IS. Default 10.
    #[serde(alias = "is")]
    pub inversion_steps: usize,
    /// Actions executed per prediction (n). Default 1.
    pub n_exec: usize,
    /// A segment ends when the end effector is within this distance of the keypose
    /// (metres). Default 0.01.
    pub delta_r: f32,
    /// When a segment ends, its keypose action (the buffer's last point, which carries the
    /// keypose's gripper command) is executed, and held until the observed gripper state is
    /// within `gripper_tolerance` of that command or stops moving (fingers closed on an
    /// object), for at most this many control steps.
    /// Why: the executed point of every prediction is its first one, and the gripper toggles
    /// only at a segment's last point, so without executing the keypose a grasp is never
    /// commanded. 0 disables it (the buffer is only dropped). Default 10.
    pub keypose_hold: usize,
    /// Gripper tolerance (0..1 units) that ends a keypose hold. Default 0.25.
    pub gripper_tolerance: f32,
    /// Settled arrival (a departure from the paper, off by default and in the `paper`
    /// profile): a segment also ends when the command being executed is within `delta_r`
    /// of the keypose and the end effector has moved less than 1 mm per step for this many
    /// consecutive steps. Why: an operational-space controller can settle centimetres short
    /// of its goal (robosuite Can: the scripted demos themselves stop 3.3 cm short of the
    /// carry keypose, whose command they hold), so the end effector never comes within
    /// `delta_r` and the segment never ends. 0 (default) keeps the paper's rule only.
    #[serde(skip_serializing_if = "is_zero")]
    pub settle_steps: usize,
    /// How the keypose hold maps robosuite's finger position (`robot0_gripper_qpos`) to a
    /// closure ([`FingerReading`]): `data` (default) between the demonstrations' extremes
    /// of the first finger, `normaliser` between the observation normaliser's floored
    /// range (the reading before the data range existed), `off` no reading (a hold lasts
    /// one step). Native tasks read their `gripper` field whatever this says.
    #[serde(skip_serializing_if = "FingerReading::is_default")]
    pub finger_reading: FingerReading,
    /// `[closed, open]` finger positions (metres) for `finger_reading = "data"`, instead of
    /// the checkpoint's (checkpoints written before it was stored have none).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub finger_range: Option<[f32; 2]>,
}

/// Serde helper: settings whose default is 0 stay out of serialised configs, so adding
/// one leaves every existing content key unchanged.
fn is_zero(v: &usize) -> bool {
    *v == 0
}

impl Default for SegDiffInference {
    fn default() -> Self {
        SegDiffInference {
            mode: DteMode::Dte,
            eta: 0.25,
            delta: DeltaSpec::Max,
            sampling_steps: 50,
            inversion_steps: 10,
            n_exec: 1,
            delta_r: 0.01,
            keypose_hold: 10,
            gripper_tolerance: 0.25,
            settle_steps: 0,
            finger_reading: FingerReading::Data,
            finger_range: None,
        }
    }
}

impl SegDiffInference {
    /// Checks ranges, naming the bad value.
    pub fn validate(&self, interp_len: usize, train_steps: usize) -> Result<()> {
        if !(0.0..=1.0).contains(&self.eta) {
            return Err(EngineError::invalid("eta", self.eta, "a number in [0, 1]"));
        }
        for (name, v) in [
            ("sampling_steps", self.sampling_steps),
            ("inversion_steps", self.inversion_steps),
        ] {
            if v == 0 || v > train_steps {
                return Err(EngineError::invalid(
                    name,
                    v,
                    format!("1 ..= {train_steps} (the number of training diffusion steps K)"),
                ));
            }
        }
        if self.n_exec == 0 || self.n_exec >= interp_len {
            return Err(EngineError::invalid(
                "n_exec",
                self.n_exec,
                format!("1 ..= {} (less than interp_len L)", interp_len - 1),
            ));
        }
        if let Some(r) = self.finger_range {
            FingerRange::from_option(r)?;
        }
        if !(self.delta_r > 0.0 && self.delta_r.is_finite()) {
            return Err(EngineError::invalid(
                "delta_r",
                self.delta_r,
                "a number > 0 (metres)",
            ));
        }
        Ok(())
    }
}

/// Everything that defines a SegDiff model and its default inference.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct SegDiffConfig {
    /// Observation history h (frames). Default 1 (paper, RLBench).
    pub n_obs_steps: usize,
    /// Interpolation length L. Default 25 (paper, RLBench).
    pub interp_len: usize,
    /// Translation interpolation: `cubic` (default) or `linear` (ablation).
    pub interpolation: Interpolation,
    /// Keypose extraction thresholds.
    pub keypose: KeyposeConfig,
    /// Normalisation range floors.
    pub normalizer: NormConfig,
    /// Noise network.
    pub net: NetConfig,
    /// Noise schedule (K = `num_train_timesteps`, default 50 as on RLBench).
    pub diffusion: DiffusionConfig,
    /// Optimizer, EMA and the training seed.
    pub train: TrainConfig,
    /// Batch size. Default 128.
    pub batch_size: usize,
    /// Optimisation steps. Default 100000 (paper).
    pub train_steps: u64,
    /// Reconstruction-statistics measurement.
    pub recon: ReconConfig,
    /// Default inference settings stored with the checkpoint.
    pub inference: SegDiffInference,
    /// How the action buffer advances after each control step: `literal` (the paper's,
    /// default, every profile) or `time_aware` (a departure, issue 15's L study: the model
    /// also predicts each point's time-to-go and the buffer is cut one control step ahead;
    /// [`crate::segdiff::time_aware`]). A training setting: it adds a channel to the
    /// trajectories the model learns.
    #[serde(skip_serializing_if = "BufferUpdate::is_literal")]
    pub buffer_update: BufferUpdate,
}

impl Default for SegDiffConfig {
    fn default() -> Self {
        Self::paper()
    }
}

impl SegDiffConfig {
    /// Paper profile (RLBench column): transformer d 256 / ff 1024, K 50, batch 128,
    /// lr 1e-4, weight decay 1e-4, 100k iterations, L 25, eta 0.25, delta max, SS 50, IS 10,
    /// min-max normalisation without a range floor (README deviation 5).
    pub fn paper() -> Self {
        let diffusion = DiffusionConfig {
            num_train_timesteps: 50,
            ..Default::default()
        };
        SegDiffConfig {
            n_obs_steps: 1,
            interp_len: 25,
            interpolation: Interpolation::Cubic,
            keypose: KeyposeConfig::default(),
            normalizer: NormConfig::unfloored(),
            net: NetConfig::Transformer(TransformerConfig::paper()),
            diffusion,
            train: TrainConfig {
                optim: OptimConfig {
                    lr: 1e-4,
                    weight_decay: 1e-4,
                    ..Default::default()
                },
                ..Default::default()
            },
            batch_size: 128,
            train_steps: 100_000,
            recon: ReconConfig::default(),
            inference: SegDiffInference::default(),
            buffer_update: BufferUpdate::Literal,
        }
    }

    /// CI-scale profile: a small transformer (d 64, 2 layers, ff 256), K 50, SS 10 / IS 10,
    /// L 10, 1000 steps at lr 1e-3, no EMA (an EMA over so few steps lags the weights badly:
    /// measured training-set reconstruction max RMSE 0.46 with EMA vs 0.16 without).
    /// L = 10, not the paper's 25: this small net fits 10-point segments much better
    /// (lift_cube, 100 demos, 6000 steps, DTE eta 0.25, 40 episodes: 97.5% at L 10 vs
    /// 42.5% at L 25; reach_target, 1000 steps: 95% at both).
    pub fn quick() -> Self {
        let mut c = Self::paper();
        c.interp_len = 10;
        // README deviation 5: the floored ranges (the paper profile has none).
        c.normalizer = NormConfig::default();
        c.net = NetConfig::Transformer(TransformerConfig::quick());
        c.batch_size = 64;
        c.train_steps = 1000;
        c.train.optim.lr = 1e-3;
        c.train.optim.lr_warmup_steps = 100;
        c.train.optim.weight_decay = 1e-6;
        c.train.use_ema = false;
        c.recon.max_samples = 512;
        c.inference.sampling_steps = 10;
        c.inference.inversion_steps = 10;
        c
    }

    /// robosuite at CPU scale (`configs/sweeps/robomimic_mid.toml`): the quick profile with
    /// the mid transformer (d 128, 4 layers, ff 512), 6000 steps, and settled arrival
    /// (`inference.settle_steps = 5`). Measured on robosuite Lift (100 demos, 25 episodes
    /// per seed, 2 seeds): the quick network at 3000 steps 52 / 48%, at 12000 steps 100 /
    /// 84%, the mid network at 3000 steps 100 / 96% in about the same time as 12000 quick
    /// steps. On Can every traced failure hovers 3-4 cm short of the carry keypose, where the
    /// demos' own arm settles 3.3 cm short of the command it holds: the paper's arrival rule
    /// never fires; settled arrival took the same Can model from 0% to 56%.
    pub fn robomimic_mid() -> Self {
        let mut c = Self::quick();
        c.net = NetConfig::Transformer(TransformerConfig::mid());
        c.train_steps = 6000;
        c.inference.settle_steps = 5;
        c
    }

    /// The fields that shape the STM training samples.
    pub fn stm_shape(&self) -> crate::segdiff::samples::StmShape<'_> {
        crate::segdiff::samples::StmShape {
            n_obs_steps: self.n_obs_steps,
            interp_len: self.interp_len,
            interpolation: self.interpolation,
            keypose: &self.keypose,
            buffer_update: self.buffer_update,
        }
    }

    /// Checks every field, naming the bad value.
    pub fn validate(&self) -> Result<()> {
        self.normalizer.check()?;
        checks::at_least_one(&[
            ("n_obs_steps", self.n_obs_steps as u64),
            ("batch_size", self.batch_size as u64),
            ("train_steps", self.train_steps),
        ])?;
        if self.interp_len < 2 {
            return Err(EngineError::invalid(
                "interp_len",
                self.interp_len,
                "2 or more",
            ));
        }
        self.keypose
            .validate()
            .map_err(|e| EngineError::invalid("keypose", e, "valid keypose thresholds"))?;
        self.net.validate()?;
        self.diffusion.validate()?;
        self.train.validate()?;
        self.inference
            .validate(self.interp_len, self.diffusion.num_train_timesteps)
    }
}

impl RegistryConfig for SegDiffConfig {
    fn check_layout(&self, layout: &segbench_core::ObsLayout) -> Result<()> {
        self.normalizer.check_layout(layout)
    }
    type Inference = SegDiffInference;
    const PROFILES: &'static [Profile<Self>] = &[
        ("quick", Self::quick),
        ("paper", Self::paper),
        ("robomimic_mid", Self::robomimic_mid),
    ];
    fn seed_mut(&mut self) -> &mut u64 {
        &mut self.train.seed
    }
    fn check(&self) -> Result<()> {
        SegDiffConfig::validate(self)
    }
    fn batch_size(&self) -> usize {
        self.batch_size
    }
    fn train_steps(&self) -> u64 {
        self.train_steps
    }
    fn inference(&self) -> &SegDiffInference {
        &self.inference
    }
    fn required_fields(&self) -> Vec<FieldNeed> {
        // The policy measures arrival at keyposes and DTE's buffer distances from it.
        vec![EEF_POS]
    }
}

impl InferenceOverrides for SegDiffInference {
    fn check(&self) -> Result<()> {
        if !(0.0..=1.0).contains(&self.eta) {
            return Err(EngineError::invalid("eta", self.eta, "a number in [0, 1]"));
        }
        if let Some(r) = self.finger_range {
            FingerRange::from_option(r)?;
        }
        if !(self.delta_r > 0.0 && self.delta_r.is_finite()) {
            return Err(EngineError::invalid(
                "delta_r",
                self.delta_r,
                "a number > 0 (metres)",
            ));
        }
        Ok(())
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn delta_spec_parses_and_resolves() {
        let stats = ReconStats::from_values(&[0.1, 0.2, 0.3, 0.4], 10, 10);
        assert_eq!(stats.max, 0.4);
        assert_eq!(DeltaSpec::parse("max").unwrap().resolve(&stats), 0.4);
        assert_eq!(DeltaSpec::parse("2max").unwrap().resolve(&stats), 0.8);
        assert_eq!(DeltaSpec::parse("0.05").unwrap().resolve(&stats), 0.05);
        let err = DeltaSpec::parse("huge").unwrap_err().to_string();
        assert!(err.contains("huge") && err.contains("p99"), "{err}");
        let j = serde_json::to_string(&DeltaSpec::P95).unwrap();
        assert_eq!(
            serde_json::from_str::<DeltaSpec>(&j).unwrap(),
            DeltaSpec::P95
        );
        assert_eq!(
            serde_json::from_str::<DeltaSpec>("0.5").unwrap(),
            DeltaSpec::Value(0.5)
        );
    }

    #[test]
    fn percentiles_nearest_rank() {
        let v: Vec<f32> = (1..=100).map(|i| i as f32).collect();
        let s = ReconStats::from_values(&v, 10, 50);
        assert_eq!((s.max, s.p99, s.p95, s.n), (100.0, 99.0, 95.0, 100));
    }

    #[test]
    fn validation_names_bad_fields() {
        let mut c = SegDiffConfig::quick();
        c.validate().unwrap();
        c.inference.eta = 1.5;
        assert!(c.validate().unwrap_err().to_string().contains("eta"));
        let mut c = SegDiffConfig::quick();
        c.inference.sampling_steps = 500;
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("sampling_steps"));
        let i = SegDiffInference::default();
        let ov =
            |k: &str, v: &str| crate::api::with_overrides(&i, &[(k.to_string(), v.to_string())]);
        assert!(ov("bogus", "1").unwrap_err().to_string().contains("eta"));
        assert_eq!(ov("mode", "rand").unwrap().mode, DteMode::Rand);
        assert_eq!(ov("is", "4").unwrap().inversion_steps, 4);
        assert_eq!(ov("delta", "p99").unwrap().delta, DeltaSpec::P99);
        assert_eq!(ov("delta", "0.5").unwrap().delta, DeltaSpec::Value(0.5));
        assert!(ov("mode", "bogus").unwrap_err().to_string().contains("dte"));
        assert!(ov("eta", "7").unwrap_err().to_string().contains("eta"));
        // The finger reading: names, an explicit range, and a bad range named.
        assert_eq!(
            ov("finger_reading", "off").unwrap().finger_reading,
            FingerReading::Off
        );
        assert!(ov("finger_reading", "bogus")
            .unwrap_err()
            .to_string()
            .contains("normaliser"));
        let r = ov("finger_range", "[0.02, 0.04]").unwrap();
        assert_eq!(r.finger_range, Some([0.02, 0.04]));
        let mut c = SegDiffConfig::quick();
        c.inference.finger_range = Some([0.04, 0.02]);
        assert!(c
            .validate()
            .unwrap_err()
            .to_string()
            .contains("finger_range"));
    }

    #[test]
    fn the_paper_profile_has_no_range_floor_and_defaults_stay_out_of_keys() {
        // README deviation 5: the floor is ours, so `paper` has none; `quick` (and
        // `robomimic_mid`, built on it) keep it.
        assert_eq!(SegDiffConfig::paper().normalizer, NormConfig::unfloored());
        assert_eq!(SegDiffConfig::quick().normalizer, NormConfig::default());
        assert_eq!(
            SegDiffConfig::robomimic_mid().normalizer,
            NormConfig::default()
        );
        // The finger options at their defaults are not serialised, so the content keys of
        // every existing sweep are unchanged.
        let json = serde_json::to_string(&SegDiffInference::default()).unwrap();
        assert!(!json.contains("finger"), "{json}");
    }
}

//! The policy plug-in contract: what a policy module gives the registry and what it gets.
//!
//! A policy is a [`PolicyEntry`]: a trainer ([`TrainFn`], fed a [`TrainRequest`] with the
//! demonstrations as [`crate::samples::TrainEpisode`]s), a loader ([`LoadFn`]) and a resolver
//! ([`ResolveFn`]). Training configs implement [`RegistryConfig`] and inference settings
//! [`InferenceOverrides`]; both are resolved by the same serde machinery here (profile ->
//! TOML -> dotted `key=value` overrides), so unknown keys and bad values are errors in one
//! format, naming the key and the accepted ones. Nothing in this module knows any policy.

use std::path::{Path, PathBuf};

use candle_core::Device;
use serde::de::DeserializeOwned;
use serde::Serialize;

use segbench_core::{ObsLayout, Policy};

use crate::common::checkpoint::{load_checkpoint, load_sidecar, save_checkpoint};
use crate::common::error::{EngineError, Result};
use crate::common::params::ParamStore;
use crate::samples::TrainEpisode;

/// Progress of a training run (for bars and learning curves).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct TrainProgress {
    /// Steps done.
    pub step: u64,
    /// Total steps.
    pub total: u64,
    /// Loss of the last step.
    pub loss: f32,
    /// Mean loss since the previous report.
    pub mean_loss: f32,
}

/// The demonstrations a policy trains from and where they came from: what a policy's own
/// trainer function takes (the registry resolves the config around it).
#[derive(Debug, Clone, Copy)]
pub struct TrainData<'a> {
    /// Demonstrations.
    pub episodes: &'a [TrainEpisode],
    /// Task id.
    pub task: &'a str,
    /// Observation layout of the task.
    pub obs_layout: &'a ObsLayout,
    /// SHA-256 of the demo file.
    pub dataset_hash: &'a str,
    /// Device.
    pub device: &'a Device,
}

/// Everything a registry trainer needs: the data, and the config to resolve.
pub struct TrainRequest<'a> {
    /// Demonstrations and their provenance.
    pub data: TrainData<'a>,
    /// `quick` or `paper`.
    pub profile: &'a str,
    /// Optional TOML text overriding the profile.
    pub config_toml: Option<&'a str>,
    /// Dotted `key=value` overrides applied last.
    pub sets: &'a [(String, String)],
    /// Training seed (overrides the config's).
    pub seed: u64,
    /// Where to write the weights (`.safetensors`; sidecar next to it).
    pub out: &'a Path,
}

/// What a trainer returns.
#[derive(Debug, Clone)]
pub struct TrainOutput {
    /// Weights path written.
    pub weights: PathBuf,
    /// Resolved config as JSON (written next to results).
    pub resolved_config: serde_json::Value,
    /// Short summary (final loss, sample count, policy-specific statistics).
    pub summary: serde_json::Value,
    /// Training samples built from the demonstrations.
    pub train_samples: usize,
    /// Parameter count of the network.
    pub params: usize,
    /// Rows per optimisation step: the resolved batch, capped at `train_samples` where the
    /// trainer draws without replacement ([`RegistryConfig::effective_batch`]).
    pub batch_size: usize,
    /// Per-sample reconstruction RMSE `(sample, rmse)` (SegDiff only).
    pub recon: Vec<(usize, f32)>,
}

/// Trains and saves a checkpoint, reporting progress.
pub type TrainFn = fn(&TrainRequest, &mut dyn FnMut(TrainProgress)) -> Result<TrainOutput>;
/// Loads a checkpoint with inference overrides (and, where the policy needs them for its
/// inference settings, the training demonstrations).
pub type LoadFn = fn(&Path, &[(String, String)], &Device, &LoadData) -> Result<Box<dyn Policy>>;

/// What a loader may need besides the checkpoint: the model's training demonstrations, for
/// statistics that depend on the inference settings (SegDiff's delta at an IS / SS other
/// than the training one). The harness passes a closure that reads the dataset only when it
/// is called and checks it is the one the model was trained on.
#[derive(Default, Clone, Copy)]
pub struct LoadData<'a> {
    /// Reads the training episodes (`None`: not available; a policy that needs them errors).
    pub demos: Option<&'a dyn Fn() -> Result<Vec<TrainEpisode>>>,
}

impl std::fmt::Debug for LoadData<'_> {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadData")
            .field("demos", &self.demos.map(|_| "<reader>"))
            .finish()
    }
}
/// Resolves `(profile, toml, overrides, seed)` into the training config as JSON.
pub type ResolveFn = fn(&str, Option<&str>, &[(String, String)], u64) -> Result<serde_json::Value>;

/// One registered policy.
pub struct PolicyEntry {
    /// Registry name (`segdiff`, `dp`, `act`, ...), also the checkpoint's `policy` field.
    pub name: &'static str,
    /// One-line description.
    pub about: &'static str,
    /// Trains and saves a checkpoint.
    pub train: TrainFn,
    /// Loads a checkpoint with inference overrides.
    pub load: LoadFn,
    /// The resolved config of a profile + overrides, as JSON (for hashing and `--dry-run`).
    pub resolve: ResolveFn,
    /// Checks inference overrides against the policy's inference settings without a
    /// checkpoint (sweep `--dry-run` / expansion, before any compute).
    pub check_overrides: CheckOverridesFn,
    /// Checks a config against a task's observation layout before any compute (`train` and
    /// sweeps): the fields it needs ([`RegistryConfig::required_fields`]) and the slices it
    /// names ([`RegistryConfig::check_layout`]).
    pub check_layout: CheckLayoutFn,
    /// Optional benchmark hooks (`segbench bench policies`): the variants to time and the
    /// PyTorch reference spec of a checkpoint. `None`: the policy is benchmarked with its
    /// stored inference settings (one `default` variant) and no PyTorch reference.
    pub bench: Option<&'static BenchHooks>,
    /// Optional sampling-fit probe (`segbench fit`, [`crate::fit`]): samples from fresh
    /// noise under demonstration observations, compared with the targets. `None`: the
    /// policy has none.
    pub fit: Option<FitFn>,
}

/// Measures a checkpoint's sampling fit on demonstrations (built into samples under the
/// checkpoint's own config).
pub type FitFn =
    fn(&Path, &Device, &[TrainEpisode], &crate::fit::FitRequest) -> Result<crate::fit::FitReport>;

/// Checks `key=value` inference overrides on the default inference settings of a profile.
pub type CheckOverridesFn = fn(&str, &[(String, String)]) -> Result<()>;
/// Checks a resolved `(profile, toml, overrides, seed)` config against an observation layout.
pub type CheckLayoutFn = fn(&str, Option<&str>, &[(String, String)], u64, &ObsLayout) -> Result<()>;

/// An observation field a policy cannot work without: one of `names` (native and robosuite
/// spellings), `len` values wide.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct FieldNeed {
    /// Accepted names, in order of preference.
    pub names: &'static [&'static str],
    /// Width in values.
    pub len: usize,
    /// What the policy uses it for (said in the error).
    pub why: &'static str,
}

/// The end-effector position (native `eef_pos`, robosuite `robot0_eef_pos`).
pub const EEF_POS: FieldNeed = FieldNeed {
    names: &["eef_pos", "robot0_eef_pos"],
    len: 3,
    why: "the end-effector position",
};
/// The end-effector orientation quaternion (native `eef_quat`, robosuite `robot0_eef_quat`).
pub const EEF_QUAT: FieldNeed = FieldNeed {
    names: &["eef_quat", "robot0_eef_quat"],
    len: 4,
    why: "the end-effector orientation",
};

/// Checks that `layout` has every field `policy` needs, before any compute: a missing one is
/// an error naming the field, what the policy uses it for, and the layout's fields.
pub fn check_fields(policy: &str, needs: &[FieldNeed], layout: &ObsLayout) -> Result<()> {
    for need in needs {
        let found = need
            .names
            .iter()
            .any(|n| layout.field(n).map(|f| f.len == need.len).unwrap_or(false));
        if !found {
            let have: Vec<String> = layout
                .fields
                .iter()
                .map(|f| format!("{} ({})", f.name, f.len))
                .collect();
            return Err(EngineError::invalid(
                format!("observation layout for policy `{policy}`"),
                format!(
                    "no `{}` field of {} values ({}); the layout has: {}",
                    need.names.join("` or `"),
                    need.len,
                    need.why,
                    if have.is_empty() {
                        "no named fields".to_string()
                    } else {
                        have.join(", ")
                    }
                ),
                format!(
                    "a task whose observation names `{}` ({} values); rename the plug-in's \
                     field or pick a policy that does not need it",
                    need.names[0], need.len
                ),
            ));
        }
    }
    Ok(())
}

/// What a policy offers `segbench bench policies` beyond training and loading.
pub struct BenchHooks {
    /// Training-config overrides of the few-step timing run (e.g. fewer reconstruction
    /// samples after training, which is not what is timed).
    pub train_sets: &'static [(&'static str, &'static str)],
    /// The inference variants to time at a profile (`quick` / `paper`), in report order.
    pub variants: fn(&str) -> Result<Vec<BenchVariant>>,
    /// What the PyTorch reference needs to rebuild the network, loss and optimiser of a
    /// saved checkpoint (`scripts/torch_reference.py` reads it).
    pub torch_spec: fn(&Path) -> Result<serde_json::Value>,
}

/// One inference variant a policy is timed with.
#[derive(Debug, Clone, PartialEq)]
pub struct BenchVariant {
    /// Short id (`dte_is10_ss50`, `wo_te`, `w_te`, `te`, `default`).
    pub name: String,
    /// Human label for tables.
    pub label: String,
    /// Inference overrides given to the loader.
    pub overrides: Vec<(String, String)>,
    /// The computation of one prediction, as the PyTorch reference runs it; `None`: no
    /// reference (the report has no ratio for it).
    pub workload: Option<TorchWorkload>,
}

impl BenchVariant {
    /// A variant from string pairs.
    pub fn new(
        name: &str,
        label: impl Into<String>,
        overrides: &[(&str, String)],
        workload: Option<TorchWorkload>,
    ) -> Self {
        BenchVariant {
            name: name.into(),
            label: label.into(),
            overrides: overrides
                .iter()
                .map(|(k, v)| (k.to_string(), v.clone()))
                .collect(),
            workload,
        }
    }
}

/// What the PyTorch reference runs for one prediction of an inference variant.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, serde::Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case", deny_unknown_fields)]
pub enum TorchWorkload {
    /// Invert B buffers with IS steps, then sample `[noise; inverted]` (2B rows) with SS.
    SegdiffDte {
        /// IS.
        inversion_steps: usize,
        /// SS.
        sampling_steps: usize,
    },
    /// Sample B noise rows with SS steps.
    DpSample {
        /// SS.
        sampling_steps: usize,
    },
    /// One decoder pass of B observations (z = 0).
    ActDecode,
    /// CoA: encode B observations, then generate the whole chain (the trained chain
    /// length, head 0, latent fed back, no stop rule, no KV cache: every step decodes the
    /// prefix again, as segbench does).
    CoaChain,
}

impl TorchWorkload {
    /// Stable key shared by the Rust report and the PyTorch results.
    pub fn key(&self) -> String {
        match self {
            TorchWorkload::SegdiffDte {
                inversion_steps,
                sampling_steps,
            } => format!("segdiff_dte_is{inversion_steps}_ss{sampling_steps}"),
            TorchWorkload::DpSample { sampling_steps } => format!("dp_ss{sampling_steps}"),
            TorchWorkload::ActDecode => "act".into(),
            TorchWorkload::CoaChain => "coa_chain".into(),
        }
    }
}

/// A trained model as the registry's generic train / load entries see it: every policy's
/// model type implements this once, and [`entry`] builds its [`PolicyEntry`].
pub trait RegisteredModel: Sized {
    /// The training config (profile, TOML and `--set` resolution); it names the inference
    /// settings type.
    type Config: RegistryConfig;
    /// The runtime policy.
    type Runtime: Policy + 'static;
    /// Trains on the demonstrations with the resolved config.
    fn train(
        data: &TrainData,
        cfg: &Self::Config,
        progress: &mut dyn FnMut(TrainProgress),
    ) -> Result<Trained<Self>>;
    /// Registry name, also the checkpoint sidecar's `policy` field.
    const NAME: &'static str;
    /// The checkpoint sidecar's metadata (everything but the weights).
    type Meta: Serialize + DeserializeOwned;
    /// Checks loaded sidecar metadata and builds the network it describes (weights freshly
    /// initialised; [`load`](Self::load) then overwrites them).
    fn from_meta(meta: Self::Meta, device: &Device) -> Result<Self>;
    /// What a checkpoint stores: the sidecar metadata and the weights.
    fn checkpoint_parts(&self) -> (&Self::Meta, &ParamStore);
    /// Saves weights and sidecar atomically at `weights`.
    fn save(&self, weights: &Path) -> Result<()> {
        let (meta, params) = self.checkpoint_parts();
        save_checkpoint(weights, params, meta)
    }
    /// Loads a checkpoint: the typed sidecar (one of another policy is an error naming it),
    /// the model built from it, then the weights, checked against both.
    fn load(weights: &Path, device: &Device) -> Result<Self> {
        let model = Self::from_meta(load_sidecar(weights, Self::NAME)?, device)?;
        load_checkpoint(weights, model.checkpoint_parts().1)?;
        Ok(model)
    }
    /// Sample and parameter counts and the `train_info.json` summary.
    fn card(&self) -> ModelCard;
    /// The resolved config the model was trained with (it holds the stored inference).
    fn config(&self) -> &Self::Config;
    /// Prepares what the inference settings need beyond the checkpoint, before
    /// [`into_runtime`](Self::into_runtime) (SegDiff: the reconstruction statistics at the
    /// inference IS / SS). `weights` is the checkpoint, beside which a policy may cache.
    /// Default: nothing.
    fn prepare_inference(
        &mut self,
        _inference: &InferenceOf<Self>,
        _weights: &Path,
        _data: &LoadData,
    ) -> Result<()> {
        Ok(())
    }
    /// The runtime policy with the given inference settings.
    fn into_runtime(self, inference: InferenceOf<Self>) -> Result<Self::Runtime>;
}

/// The inference settings type of a registered model.
pub type InferenceOf<M> = <<M as RegisteredModel>::Config as RegistryConfig>::Inference;

/// A freshly trained model and what its training measured.
#[derive(Debug)]
pub struct Trained<M> {
    /// The model.
    pub model: M,
    /// Per-sample reconstruction RMSE `(sample, rmse)` where the policy measures it.
    pub recon: Vec<(usize, f32)>,
}

impl<M> From<M> for Trained<M> {
    fn from(model: M) -> Self {
        Trained {
            model,
            recon: Vec::new(),
        }
    }
}

/// What a model tells `train_info.json` about itself.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelCard {
    /// Training samples built from the demonstrations.
    pub train_samples: usize,
    /// Parameter count of the network.
    pub params: usize,
    /// The policy's own summary (final losses, policy-specific statistics).
    pub summary: serde_json::Value,
}

/// The registry line of a policy whose model implements [`RegisteredModel`]; its name is
/// [`RegisteredModel::NAME`] (also the checkpoint sidecar's `policy` field), given once.
pub const fn entry<M: RegisteredModel>(about: &'static str) -> PolicyEntry {
    PolicyEntry {
        name: M::NAME,
        about,
        train: train_entry::<M>,
        load: load_entry::<M>,
        resolve: resolve_json::<M::Config>,
        check_overrides: check_overrides_entry::<M>,
        check_layout: check_layout_entry::<M>,
        bench: None,
        fit: None,
    }
}

impl PolicyEntry {
    /// The same entry with benchmark hooks.
    pub const fn with_bench(self, hooks: &'static BenchHooks) -> Self {
        PolicyEntry {
            bench: Some(hooks),
            ..self
        }
    }

    /// The same entry with a sampling-fit probe.
    pub const fn with_fit(self, fit: FitFn) -> Self {
        PolicyEntry {
            fit: Some(fit),
            ..self
        }
    }
}

fn train_entry<M: RegisteredModel>(
    req: &TrainRequest,
    progress: &mut dyn FnMut(TrainProgress),
) -> Result<TrainOutput> {
    let cfg: M::Config = resolve_profile(req.profile, req.config_toml, req.sets, req.seed)?;
    let Trained { model, recon } = M::train(&req.data, &cfg, progress)?;
    model.save(req.out)?;
    let card = model.card();
    Ok(TrainOutput {
        weights: req.out.to_path_buf(),
        resolved_config: config_json(&cfg)?,
        summary: card.summary,
        train_samples: card.train_samples,
        params: card.params,
        batch_size: cfg.effective_batch(card.train_samples),
        recon,
    })
}

fn load_entry<M: RegisteredModel>(
    weights: &Path,
    overrides: &[(String, String)],
    device: &Device,
    data: &LoadData,
) -> Result<Box<dyn Policy>> {
    let mut model = M::load(weights, device)?;
    let inf = with_overrides(model.config().inference(), overrides)?;
    model.prepare_inference(&inf, weights, data)?;
    Ok(Box::new(model.into_runtime(inf)?))
}

fn check_layout_entry<M: RegisteredModel>(
    profile: &str,
    config_toml: Option<&str>,
    sets: &[(String, String)],
    seed: u64,
    layout: &ObsLayout,
) -> Result<()> {
    let cfg = resolve_profile::<M::Config>(profile, config_toml, sets, seed)?;
    check_fields(M::NAME, &cfg.required_fields(), layout)?;
    cfg.check_layout(layout)
}

fn check_overrides_entry<M: RegisteredModel>(
    profile: &str,
    overrides: &[(String, String)],
) -> Result<()> {
    let cfg = M::Config::named_profile(profile)?;
    with_overrides(cfg.inference(), overrides)?.check()
}

impl std::fmt::Debug for PolicyEntry {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("PolicyEntry")
            .field("name", &self.name)
            .field("about", &self.about)
            .finish_non_exhaustive()
    }
}

/// A named profile of a training config: its name and its constructor.
pub type Profile<C> = (&'static str, fn() -> C);

/// Rows per optimisation step for a trainer that shuffles its `train_samples` samples once
/// per epoch and draws without replacement: the configured batch, capped at the sample count
/// (and at least 1). Every such trainer calls this, and [`RegistryConfig::effective_batch`]
/// reports it, so the bench's samples/s and `TrainOutput::batch_size` count what was trained.
pub fn capped_batch(batch_size: usize, train_samples: usize) -> usize {
    batch_size.min(train_samples).max(1)
}

/// A policy's training config as the registry resolves it: a named profile, then a TOML
/// file, then dotted overrides, then the run's seed, then the config's own checks.
pub trait RegistryConfig: Serialize + DeserializeOwned + 'static {
    /// The inference settings the config carries (stored in checkpoints).
    type Inference: InferenceOverrides;
    /// The named profiles, `(name, constructor)`, in the order an error lists them.
    const PROFILES: &'static [Profile<Self>];
    /// The seed of weight initialisation and every training draw.
    fn seed_mut(&mut self) -> &mut u64;
    /// Checks the config's invariants.
    fn check(&self) -> Result<()>;
    /// Training batch size.
    fn batch_size(&self) -> usize;
    /// Optimisation steps.
    fn train_steps(&self) -> u64;
    /// Rows per optimisation step on `train_samples` samples: the batch capped at the
    /// sample count (the trainers that shuffle samples per epoch), unless the trainer draws
    /// with replacement (CoA's segments) and keeps its full batch.
    fn effective_batch(&self, train_samples: usize) -> usize {
        capped_batch(self.batch_size(), train_samples)
    }
    /// The default inference settings.
    fn inference(&self) -> &Self::Inference;
    /// The observation fields this config cannot work without (default: none; a policy
    /// that reads a named field, e.g. the end-effector pose, declares it here so a task
    /// without it fails before training, not at evaluation).
    fn required_fields(&self) -> Vec<FieldNeed> {
        Vec::new()
    }
    /// Checks what the config names inside a task's observation layout (default: nothing;
    /// the policies with a `normalizer` check its quaternion slices), before any compute.
    fn check_layout(&self, _layout: &ObsLayout) -> Result<()> {
        Ok(())
    }
    /// The named profile; an unknown name is an error naming it and the known ones.
    fn named_profile(name: &str) -> Result<Self> {
        match Self::PROFILES.iter().find(|(n, _)| *n == name) {
            Some((_, make)) => Ok(make()),
            None => Err(EngineError::invalid(
                "profile",
                name,
                Self::PROFILES
                    .iter()
                    .map(|(n, _)| *n)
                    .collect::<Vec<_>>()
                    .join(", "),
            )),
        }
    }
}

/// A policy's inference settings, which checkpoints store and `--set key=value` overrides
/// (without retraining) at load time. Overrides go through the same serde resolution as
/// training configs ([`with_overrides`]): the type denies unknown fields and declares short
/// spellings as `#[serde(alias = ...)]`, so there is no hand-kept key list.
pub trait InferenceOverrides: Clone + Serialize + DeserializeOwned {
    /// Range checks that need no model (a value's own domain), naming the bad value.
    fn check(&self) -> Result<()> {
        Ok(())
    }
}

/// `profile` + `config_toml` + `sets`, with `seed`, checked (see [`RegistryConfig`]).
pub fn resolve_profile<C: RegistryConfig>(
    profile: &str,
    config_toml: Option<&str>,
    sets: &[(String, String)],
    seed: u64,
) -> Result<C> {
    let mut c: C = resolve_config(&C::named_profile(profile)?, config_toml, sets)?;
    *c.seed_mut() = seed;
    check_budget(c.train_steps(), c.batch_size())?;
    c.check()?;
    Ok(c)
}

/// Upper bound of `train_steps` for every policy: 100x the paper's 100k iterations. A larger
/// value is a typo (or `1e12`), and would only fail, or run for years, after the demos were
/// read and the model built.
pub const MAX_TRAIN_STEPS: u64 = 10_000_000;
/// Upper bound of `batch_size` for every policy (the paper's largest is 256).
pub const MAX_BATCH_SIZE: usize = 65_536;

/// The registry-wide budget keys in range: `train_steps` in `1 ..= MAX_TRAIN_STEPS`,
/// `batch_size` in `1 ..= MAX_BATCH_SIZE`, checked before any data is read.
fn check_budget(train_steps: u64, batch_size: usize) -> Result<()> {
    if !(1..=MAX_TRAIN_STEPS).contains(&train_steps) {
        return Err(EngineError::invalid(
            "train_steps",
            train_steps,
            format!("1 ..= {MAX_TRAIN_STEPS}"),
        ));
    }
    if !(1..=MAX_BATCH_SIZE).contains(&batch_size) {
        return Err(EngineError::invalid(
            "batch_size",
            batch_size,
            format!("1 ..= {MAX_BATCH_SIZE}"),
        ));
    }
    Ok(())
}

/// [`resolve_profile`] as JSON: every policy's [`ResolveFn`].
pub fn resolve_json<C: RegistryConfig>(
    profile: &str,
    config_toml: Option<&str>,
    sets: &[(String, String)],
    seed: u64,
) -> Result<serde_json::Value> {
    config_json(&resolve_profile::<C>(profile, config_toml, sets, seed)?)
}

/// A config as JSON (the resolved config written next to results).
pub fn config_json<T: Serialize>(config: &T) -> Result<serde_json::Value> {
    serde_json::to_value(config).map_err(|e| json_err("config", e))
}

/// A checkpoint's stored inference settings with the load-time `overrides` applied in order.
///
/// Each key is a field of `I` or one of its serde aliases; an alias replaces the field it
/// names (found by asking serde which field it duplicates). Unknown keys and bad values are
/// serde's errors, which name the key and list the accepted fields.
pub fn with_overrides<I: InferenceOverrides>(
    stored: &I,
    overrides: &[(String, String)],
) -> Result<I> {
    let mut obj = match serde_json::to_value(stored).map_err(|e| json_err("inference", e))? {
        serde_json::Value::Object(m) => m,
        other => {
            return Err(EngineError::invalid(
                "inference settings",
                other,
                "a table of fields",
            ))
        }
    };
    for (key, raw) in overrides {
        let value = parse_scalar(raw);
        let bad = |e: serde_json::Error| {
            EngineError::invalid(
                format!("inference override `{key}={raw}`"),
                e,
                "the policy's inference fields",
            )
        };
        if obj.contains_key(key) {
            obj.insert(key.clone(), value);
            serde_json::from_value::<I>(serde_json::Value::Object(obj.clone())).map_err(bad)?;
            continue;
        }
        let mut probe = obj.clone();
        probe.insert(key.clone(), value.clone());
        match serde_json::from_value::<I>(serde_json::Value::Object(probe)) {
            Err(e) if e.to_string().contains("duplicate field") => {
                // `key` is an alias of a field present in `obj`: drop that field.
                let target = obj
                    .keys()
                    .find(|field| {
                        let mut without = obj.clone();
                        without.remove(*field);
                        without.insert(key.clone(), value.clone());
                        !serde_json::from_value::<I>(serde_json::Value::Object(without))
                            .is_err_and(|e| e.to_string().contains("duplicate field"))
                    })
                    .cloned()
                    .ok_or_else(|| bad(e))?;
                obj.remove(&target);
                obj.insert(target, value);
                serde_json::from_value::<I>(serde_json::Value::Object(obj.clone())).map_err(bad)?;
            }
            Err(e) => return Err(bad(e)),
            Ok(_) => {
                obj.insert(key.clone(), value);
            }
        }
    }
    let inf: I = serde_json::from_value(serde_json::Value::Object(obj)).map_err(|e| {
        EngineError::invalid("inference overrides", e, "the policy's inference fields")
    })?;
    inf.check()?;
    Ok(inf)
}

/// Resolves a config: `base`, then the TOML text's fields, then dotted overrides.
///
/// Unknown keys are errors (the config types deny unknown fields); override values are
/// parsed as TOML/JSON scalars when they look like numbers, booleans or arrays, else taken
/// as strings.
pub fn resolve_config<C: Serialize + DeserializeOwned>(
    base: &C,
    config_toml: Option<&str>,
    sets: &[(String, String)],
) -> Result<C> {
    let mut v = serde_json::to_value(base).map_err(|e| json_err("config", e))?;
    if let Some(text) = config_toml {
        let t: toml::Value = toml::from_str(text)
            .map_err(|e| EngineError::invalid("config file", e.message(), "valid TOML"))?;
        let j = serde_json::to_value(t).map_err(|e| json_err("config file", e))?;
        merge(&mut v, j);
    }
    for (k, val) in sets {
        set_path(&mut v, k, parse_scalar(val))?;
    }
    serde_json::from_value(v).map_err(|e| {
        let keys: Vec<&str> = sets.iter().map(|(k, _)| k.as_str()).collect();
        let what = if keys.is_empty() {
            "config".to_string()
        } else {
            format!("config (overrides: {})", keys.join(", "))
        };
        EngineError::invalid(what, e, "fields of the policy config")
    })
}

fn json_err(what: &str, e: serde_json::Error) -> EngineError {
    EngineError::invalid(what, e, "serialisable config")
}

fn merge(dst: &mut serde_json::Value, src: serde_json::Value) {
    match (dst, src) {
        (serde_json::Value::Object(d), serde_json::Value::Object(s)) => {
            for (k, v) in s {
                match d.get_mut(&k) {
                    // A tagged table (`kind = ...`) switching kind replaces the whole table.
                    Some(existing)
                        if existing.is_object()
                            && v.is_object()
                            && (v.get("kind").is_none()
                                || v.get("kind") == existing.get("kind")) =>
                    {
                        merge(existing, v)
                    }
                    _ => {
                        d.insert(k, v);
                    }
                }
            }
        }
        (d, s) => *d = s,
    }
}

fn parse_scalar(s: &str) -> serde_json::Value {
    if let Ok(v) = serde_json::from_str::<serde_json::Value>(s) {
        return v;
    }
    serde_json::Value::String(s.to_string())
}

fn set_path(v: &mut serde_json::Value, path: &str, value: serde_json::Value) -> Result<()> {
    let mut cur = v;
    let parts: Vec<&str> = path.split('.').collect();
    for (i, p) in parts.iter().enumerate() {
        let obj = cur.as_object_mut().ok_or_else(|| {
            EngineError::invalid(
                "override key",
                path,
                "a dotted path into the config's tables",
            )
        })?;
        if i + 1 == parts.len() {
            // A key the serialised config lacks may still be a field (one not serialised at
            // its default, e.g. `keypose.method`); the typed deserialisation that follows
            // rejects it, listing the fields, if it is not.
            obj.insert(p.to_string(), value);
            return Ok(());
        }
        // A table the serialised config lacks (one skipped at its default, e.g.
        // `keypose.awe`) is created; the typed deserialisation rejects it if it is no field.
        cur = obj
            .entry(p.to_string())
            .or_insert_with(|| serde_json::Value::Object(Default::default()));
    }
    Ok(())
}

/// Parses `key=value` strings.
pub fn parse_sets(items: &[String]) -> Result<Vec<(String, String)>> {
    items
        .iter()
        .map(|s| {
            s.split_once('=')
                .map(|(k, v)| (k.trim().to_string(), v.trim().to_string()))
                .ok_or_else(|| EngineError::invalid("override", s, "key=value"))
        })
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;
    use serde::Deserialize;

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
    #[serde(default, deny_unknown_fields)]
    struct Inf {
        eta: f32,
        #[serde(alias = "ss")]
        sampling_steps: usize,
        mode: String,
    }
    impl Default for Inf {
        fn default() -> Self {
            Inf {
                eta: 0.25,
                sampling_steps: 50,
                mode: "dte".into(),
            }
        }
    }
    impl InferenceOverrides for Inf {
        fn check(&self) -> Result<()> {
            if !(0.0..=1.0).contains(&self.eta) {
                return Err(EngineError::invalid("eta", self.eta, "a number in [0, 1]"));
            }
            Ok(())
        }
    }

    #[derive(Debug, Clone, PartialEq, Serialize, Deserialize, Default)]
    #[serde(default, deny_unknown_fields)]
    struct Cfg {
        batch_size: usize,
        interp_len: usize,
        inference: Inf,
    }

    fn sets(pairs: &[(&str, &str)]) -> Vec<(String, String)> {
        pairs
            .iter()
            .map(|(k, v)| (k.to_string(), v.to_string()))
            .collect()
    }

    #[test]
    fn training_overrides_and_unknown_keys() {
        let base = Cfg::default();
        let c: Cfg = resolve_config(
            &base,
            None,
            &sets(&[("interp_len", "10"), ("inference.eta", "0.5")]),
        )
        .unwrap();
        assert_eq!((c.interp_len, c.inference.eta), (10, 0.5));
        let err = resolve_config(&base, None, &sets(&[("inference.bogus", "1")]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("inference.bogus") && err.contains("eta"),
            "{err}"
        );
        let toml = "batch_size = 32\n[inference]\nmode = \"rand\"\n";
        let c: Cfg = resolve_config(&base, Some(toml), &[]).unwrap();
        assert_eq!((c.batch_size, c.inference.mode.as_str()), (32, "rand"));
        let err = resolve_config::<Cfg>(&base, Some("nope = 1"), &[])
            .unwrap_err()
            .to_string();
        assert!(err.contains("nope"), "{err}");
    }

    #[test]
    fn inference_overrides_use_serde_fields_and_aliases() {
        let base = Inf::default();
        let i = with_overrides(&base, &sets(&[("ss", "10"), ("mode", "rand")])).unwrap();
        assert_eq!((i.sampling_steps, i.mode.as_str()), (10, "rand"));
        let i = with_overrides(&base, &sets(&[("ss", "10"), ("sampling_steps", "3")])).unwrap();
        assert_eq!(i.sampling_steps, 3);
        let err = with_overrides(&base, &sets(&[("bogus", "1")]))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("bogus") && err.contains("sampling_steps"),
            "{err}"
        );
        let err = with_overrides(&base, &sets(&[("ss", "many")]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("ss=many"), "{err}");
        let err = with_overrides(&base, &sets(&[("eta", "7")]))
            .unwrap_err()
            .to_string();
        assert!(err.contains("eta") && err.contains("[0, 1]"), "{err}");
        assert_eq!(with_overrides(&base, &[]).unwrap(), base);
        assert!(parse_sets(&["a=1".into()]).is_ok());
        assert!(parse_sets(&["a".into()]).is_err());
    }
}

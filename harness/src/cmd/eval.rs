//! `segbench eval`: roll a checkpoint out on held-out seeds and write `eval_info.json`.
//!
//! The output is an [`EvalInfo`], LeRobot's eval_info layout: `per_episode` records and an
//! `aggregated` block (`pc_success` in percent, as LeRobot prints it, plus `success_rate` as
//! a fraction), with the inference overrides and the checkpoint they applied to. [`eval`] is
//! the library call (sweeps run it); [`run`] is the subcommand around it.

use std::path::{Path, PathBuf};

use segbench_core::EpisodeRecord;
use segbench_envs::registry as envs;
use segbench_policies::common::checkpoint::sidecar_path;

use crate::atomic::check_new_output;
use crate::checkpoint::{resolve_checkpoint, Checkpoint, TrainDemos};
use crate::error::HarnessError;
use crate::progress;
use crate::results::{write_result, Aggregated, EvalInfo, EVAL_INFO};
use crate::rollout::{evaluate_traced, RolloutConfig};
use crate::trace::{
    trace_path, write_trace, EpisodeTrace, TracedEpisode, TRACE_SCHEMA, TRACE_VERSION,
};

/// What to evaluate.
#[derive(Debug, Clone)]
pub struct EvalJob {
    /// Checkpoint weights path (or a training output directory).
    pub checkpoint: PathBuf,
    /// Task override (default: the checkpoint's task).
    pub task: Option<String>,
    /// Inference overrides (`mode`, `eta`, `delta`, `inversion_steps`, ...).
    pub overrides: Vec<(String, String)>,
    /// Episodes, batch size and seeds.
    pub rollout: RolloutConfig,
    /// Where to write eval_info.json (None = don't write).
    pub out: Option<PathBuf>,
    /// The model's training demos, for what the inference settings need from them (SegDiff's
    /// delta at another IS / SS). `None`: the ones `train_info.json` beside the checkpoint
    /// names, if it exists.
    pub demos: Option<TrainDemos>,
}

/// Runs an evaluation; `on_episode` sees each finished episode. Traces (`rollout.trace`)
/// go to `traces/` beside `job.out`.
pub fn eval(
    job: &EvalJob,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<EvalInfo, HarnessError> {
    let trace_dir = job
        .out
        .as_ref()
        .map(|o| o.parent().unwrap_or(Path::new(".")).to_path_buf());
    eval_traced(job, trace_dir.as_deref(), on_episode)
}

/// [`eval`] with traces written under `trace_dir` (`<trace_dir>/traces/episode_NNNN.json.gz`)
/// whatever `job.out` is: sweeps write eval_info.json themselves.
pub fn eval_traced(
    job: &EvalJob,
    trace_dir: Option<&Path>,
    on_episode: &mut dyn FnMut(&EpisodeRecord),
) -> Result<EvalInfo, HarnessError> {
    // Without a directory there is nowhere to put the traces: refuse before any compute.
    if job.rollout.trace > 0 && trace_dir.is_none() {
        return Err(HarnessError::Invalid {
            what: "trace".into(),
            value: job.rollout.trace.to_string(),
            accepted: "0 when the evaluation writes no eval_info.json".into(),
        });
    }
    let trace_dir = trace_dir.filter(|_| job.rollout.trace > 0);
    let ckpt = Checkpoint::open(&job.checkpoint)?;
    let task = job.task.as_deref().unwrap_or(&ckpt.meta.task);
    let device = candle_core::Device::Cpu;
    let demos = job.demos.clone().or_else(|| ckpt.training_demos());
    let mut policy = ckpt.load(&job.overrides, &device, demos.as_ref())?;
    // One lookup for registered ids and `python:` plug-ins alike (issue 21: eval used to
    // accept registered ids only, so a plug-in sweep failed here after collect and train).
    let task_id = envs::canonical_id(task)?;
    let make =
        || -> Result<Box<dyn segbench_core::Env>, HarnessError> { Ok(envs::make(&task_id)?) };
    let layout = ckpt.meta.obs_layout.clone();
    let t0 = std::time::Instant::now();
    let records = evaluate_traced(
        &make,
        policy.as_mut(),
        &job.rollout,
        on_episode,
        &mut |ep: TracedEpisode| {
            let Some(dir) = trace_dir else { return Ok(()) };
            let trace = EpisodeTrace {
                schema: TRACE_SCHEMA.into(),
                version: TRACE_VERSION,
                task: task_id.clone(),
                policy: ckpt.meta.policy.clone(),
                checkpoint: ckpt.weights.display().to_string(),
                overrides: job.overrides.iter().cloned().collect(),
                layout: layout.clone(),
                episode: ep.episode,
                seed: ep.seed,
                success: ep.success,
                steps: ep.steps,
            };
            write_trace(&trace_path(dir, ep.episode), &trace)
        },
    )?;
    let info = EvalInfo {
        task: task_id.clone(),
        policy: policy.name().to_string(),
        checkpoint: ckpt.weights.display().to_string(),
        overrides: job.overrides.iter().cloned().collect(),
        rollout: job.rollout.clone(),
        aggregated: Aggregated::of(&records, t0.elapsed().as_secs_f64()),
        per_episode: records,
        sweep_job: None,
        policy_info: policy.info(),
    };
    if let Some(out) = &job.out {
        write_result(out, &info)?;
    }
    Ok(info)
}

/// The command line's inference settings.
#[derive(Debug, Clone, Default)]
pub struct EvalOverrides {
    /// SegDiff inference mode.
    pub mode: Option<String>,
    /// SegDiff update factor eta.
    pub eta: Option<f32>,
    /// SegDiff threshold.
    pub delta: Option<String>,
    /// DDIM inversion steps.
    pub inversion_steps: Option<usize>,
    /// DDIM sampling steps.
    pub sampling_steps: Option<usize>,
    /// Other `key=value` overrides (`--set`), applied first.
    pub sets: Vec<(String, String)>,
}

impl EvalOverrides {
    /// As `key=value` pairs: `--set` ones, then the named flags that were given.
    pub fn pairs(self) -> Vec<(String, String)> {
        let named = [
            ("mode", self.mode),
            ("eta", self.eta.map(|v| v.to_string())),
            ("delta", self.delta),
            (
                "inversion_steps",
                self.inversion_steps.map(|v| v.to_string()),
            ),
            ("sampling_steps", self.sampling_steps.map(|v| v.to_string())),
        ];
        let mut out = self.sets;
        out.extend(
            named
                .into_iter()
                .filter_map(|(k, v)| v.map(|v| (k.to_string(), v))),
        );
        out
    }
}

/// `segbench eval --checkpoint C [...]`: evaluates with a progress bar, writes
/// eval_info.json (default: next to the weights) and prints the success rate.
pub fn run(
    checkpoint: PathBuf,
    task: Option<String>,
    overrides: EvalOverrides,
    rollout: RolloutConfig,
    out: Option<PathBuf>,
    demos: Option<PathBuf>,
    force: bool,
) -> Result<(), HarnessError> {
    let weights = resolve_checkpoint(&checkpoint);
    let out = out.unwrap_or_else(|| {
        weights
            .parent()
            .map(|p| p.join(EVAL_INFO))
            .unwrap_or_else(|| PathBuf::from(EVAL_INFO))
    });
    let sidecar = sidecar_path(&weights);
    let mut inputs: Vec<(&str, &Path)> = vec![("--checkpoint", &weights), ("sidecar", &sidecar)];
    if let Some(d) = &demos {
        inputs.push(("--demos", d));
    }
    check_new_output(&out, "--out", &inputs, force)?;
    let episodes = rollout.episodes;
    let trained_demos = Checkpoint::open(&checkpoint)
        .ok()
        .and_then(|c| c.trained_demo_count());
    let job = EvalJob {
        checkpoint,
        task,
        overrides: overrides.pairs(),
        rollout,
        out: Some(out.clone()),
        // The first num_demos of the file, as train_info.json says the model took.
        demos: demos.map(|path| TrainDemos {
            max_demos: trained_demos,
            path,
        }),
    };
    let bar = progress::bar(episodes as u64, "eval");
    let (mut ok, mut done) = (0usize, 0usize);
    let info = eval(&job, &mut |r| {
        done += 1;
        ok += usize::from(r.success);
        bar.set_message(format!("eval success {ok}/{done}"));
        bar.inc(1);
    })?;
    bar.finish_and_clear();
    let agg = &info.aggregated;
    println!(
        "{} on {}: success {:.1}% over {} episodes ({:.1} ms/step policy latency)",
        info.policy, info.task, agg.pc_success, agg.n_episodes, agg.mean_latency_ms
    );
    println!("wrote {}", out.display());
    Ok(())
}

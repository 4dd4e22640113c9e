//! The sweep file format (TOML) and its validation.
//!
//! A sweep names the tasks, demo counts and training seeds, and lists *variants*: one row of
//! a results table each (a policy, a hyperparameter profile, training-time overrides,
//! inference-time overrides and a label, such as the paper's "RAND" or "L=10 (w/o DTE)").
//! A variant may carry grid axes (`train_grid`, `eval_grid`) that expand cartesian-wise into
//! several variants. Every table denies unknown fields, and every check names the offending
//! field (`variant[3].eval_grid.eta`), so a typo fails before any compute is spent.
//!
//! ```toml
//! name = "example"
//! tasks = ["reach_target", "lift_cube"]
//! demos = [20]
//! seeds = [0, 1, 2]
//!
//! [eval]                      # rollout settings (segbench::rollout::RolloutConfig)
//! episodes = 25
//! n_envs = 25
//!
//! [defaults.segdiff]          # applied to every variant of that policy
//! profile = "quick"
//! train_sets = { train_steps = 2000 }
//!
//! [[variant]]
//! label = "SegDiff"           # policy defaults to "segdiff"
//!
//! [[variant]]
//! label = "RAND"
//! eval_sets = { mode = "rand" }
//!
//! [[variant]]
//! label = "eta={eta}"         # `{key}` is replaced by the axis value
//! eval_grid = { eta = [0, 0.5, 1] }
//! ```
//!
//! A task may train on an existing file instead of collected demos (a real robomimic dataset,
//! or demos collected once elsewhere): `[datasets]` maps the task to the path, and each demo
//! count takes that many demos from the start of the file.
//!
//! ```toml
//! [datasets]
//! robosuite_lift = "data/robomimic/lift/ph/low_dim.hdf5"
//! ```

use std::collections::BTreeMap;

use serde::Deserialize;

use crate::error::HarnessError;
use crate::limits::MAX_DEMOS;
use crate::rollout::RolloutConfig;

/// The policy a variant uses when it names none.
pub const DEFAULT_POLICY: &str = "segdiff";
/// The profile a variant uses when neither it nor its policy's defaults name one.
pub const DEFAULT_PROFILE: &str = "quick";

fn default_replay_min_success() -> f64 {
    crate::cmd::replay::DEFAULT_MIN_SUCCESS
}

/// A whole sweep file.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SweepConfig {
    /// Sweep name (letters, digits, `_`, `-`, `.`); `segbench sweep` writes to
    /// `results/<name>` unless `--out` says otherwise. Required.
    pub name: String,
    /// Free text shown by `--dry-run`. Default empty.
    #[serde(default)]
    pub description: String,
    /// Task ids (versioned or bare names, see `segbench tasks`). Required, non-empty.
    pub tasks: Vec<String>,
    /// Demo counts: each trains on a dataset of that many expert demos. Required, non-empty.
    pub demos: Vec<usize>,
    /// Training seeds (paper: 0, 1, 2). Required, non-empty.
    pub seeds: Vec<u64>,
    /// Rollout settings of every evaluation (episodes, n_envs, seed_base, history).
    /// Default: `RolloutConfig::default()` (25 episodes, seeds 100000 + i).
    #[serde(default)]
    pub eval: RolloutConfig,
    /// Per-policy defaults (`[defaults.segdiff]`, `[defaults.dp]`, ...), applied under each
    /// variant's own settings.
    #[serde(default)]
    pub defaults: BTreeMap<String, PolicyDefaults>,
    /// Existing datasets by task (versioned or bare id -> path, relative to the working
    /// directory): those tasks are not collected; a demo count N trains on the file's first N
    /// demos (the file must hold at least N). Default: none (every task is collected).
    #[serde(default)]
    pub datasets: BTreeMap<String, std::path::PathBuf>,
    /// The replay gate (`segbench replay`): before any training on a dataset, collected or
    /// from `datasets`, its actions are replayed open loop from each demo's recorded start,
    /// and the sweep stops naming the file unless at least this share of demos succeeds.
    /// Default 0.95; 0 turns the gate off.
    #[serde(default = "default_replay_min_success")]
    pub replay_min_success: f64,
    /// The paper's numbers, printed beside ours by `segbench table`: variant label -> task
    /// -> demo count -> success fraction, e.g. `[paper.SegDiff]` then
    /// `robosuite_can = { 30 = 0.66, 100 = 0.92 }`. Every label, task and demo count must
    /// be one of the sweep's. Default: none.
    #[serde(default)]
    pub paper: BTreeMap<String, BTreeMap<String, BTreeMap<String, f64>>>,
    /// The rows. Required, non-empty.
    #[serde(default, rename = "variant")]
    pub variants: Vec<VariantSpec>,
}

/// Settings shared by every variant of one policy.
#[derive(Debug, Clone, Default, Deserialize)]
#[serde(default, deny_unknown_fields)]
pub struct PolicyDefaults {
    /// Hyperparameter profile (`quick` / `paper`).
    pub profile: Option<String>,
    /// Training-time overrides (dotted config paths -> values).
    pub train_sets: BTreeMap<String, toml::Value>,
    /// Inference-time overrides (passed to eval; never change the training key).
    pub eval_sets: BTreeMap<String, toml::Value>,
}

/// One row (or, with grid axes, a family of rows) of the results table.
#[derive(Debug, Clone, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct VariantSpec {
    /// Row label, unique in the sweep. With grid axes, `{key}` is replaced by the axis value;
    /// axes without a placeholder are appended as ` [key=value, ...]`. Required.
    pub label: String,
    /// Policy registry name (`segdiff`, `dp`, `act`). Default `segdiff`.
    #[serde(default)]
    pub policy: Option<String>,
    /// Hyperparameter profile. Default: the policy's `[defaults]`, else `quick`.
    #[serde(default)]
    pub profile: Option<String>,
    /// Training-time overrides, dotted config paths (`interp_len`, `net.hidden`,
    /// `train_steps`, ...) -> values. Values are used as given (an array is a value here).
    #[serde(default)]
    pub train_sets: BTreeMap<String, toml::Value>,
    /// Inference-time overrides (SegDiff: `mode`, `eta`, `delta`, `sampling_steps`,
    /// `inversion_steps`, `n_exec`, `delta_r`; DP: `temporal_ensembling`, `n_action_steps`).
    #[serde(default)]
    pub eval_sets: BTreeMap<String, toml::Value>,
    /// Training-time grid axes: key -> list of values (one variant per combination).
    #[serde(default)]
    pub train_grid: BTreeMap<String, Vec<toml::Value>>,
    /// Inference-time grid axes: key -> list of values.
    #[serde(default)]
    pub eval_grid: BTreeMap<String, Vec<toml::Value>>,
    /// Only these tasks (default: the sweep's).
    #[serde(default)]
    pub tasks: Option<Vec<String>>,
    /// Only these demo counts (default: the sweep's).
    #[serde(default)]
    pub demos: Option<Vec<usize>>,
    /// Only these training seeds (default: the sweep's).
    #[serde(default)]
    pub seeds: Option<Vec<u64>>,
}

/// Parses a sweep file's text; `origin` names it in errors.
pub fn parse(text: &str, origin: &str) -> Result<SweepConfig, HarnessError> {
    toml::from_str(text).map_err(|e| HarnessError::Format {
        path: origin.to_string(),
        message: e.to_string(),
    })
}

/// Reads and parses a sweep file.
pub fn read(path: &std::path::Path) -> Result<(SweepConfig, String), HarnessError> {
    let text = std::fs::read_to_string(path).map_err(|source| HarnessError::Io {
        path: path.display().to_string(),
        source,
    })?;
    Ok((parse(&text, &path.display().to_string())?, text))
}

/// An error about sweep field `field`.
pub(crate) fn field_err(
    field: &str,
    value: impl ToString,
    accepted: impl ToString,
) -> HarnessError {
    HarnessError::Invalid {
        what: format!("sweep field `{field}`"),
        value: value.to_string(),
        accepted: accepted.to_string(),
    }
}

impl SweepConfig {
    /// Structural checks that need no registry: names, non-empty lists, positive counts,
    /// duplicate entries, the rollout settings.
    pub fn validate_structure(&self) -> Result<(), HarnessError> {
        if !is_safe_name(&self.name) {
            return Err(field_err(
                "name",
                &self.name,
                "a non-empty name of letters, digits, `_`, `-` and `.`",
            ));
        }
        non_empty("tasks", &self.tasks)?;
        non_empty("demos", &self.demos)?;
        non_empty("seeds", &self.seeds)?;
        if self.variants.is_empty() {
            return Err(field_err(
                "variant",
                "no [[variant]] tables",
                "at least one [[variant]] with a `label`",
            ));
        }
        check_demos("demos", &self.demos)?;
        no_duplicates("tasks", &self.tasks)?;
        no_duplicates("demos", &self.demos)?;
        no_duplicates("seeds", &self.seeds)?;
        self.eval.validate().map_err(|e| match e {
            HarnessError::Invalid {
                what,
                value,
                accepted,
            } => field_err(&format!("eval.{what}"), value, accepted),
            other => other,
        })?;
        for (i, v) in self.variants.iter().enumerate() {
            let f = |name: &str| format!("variant[{i}].{name}");
            if v.label.trim().is_empty() {
                return Err(field_err(&f("label"), &v.label, "a non-empty label"));
            }
            if let Some(t) = &v.tasks {
                non_empty(&f("tasks"), t)?;
                no_duplicates(&f("tasks"), t)?;
            }
            if let Some(d) = &v.demos {
                non_empty(&f("demos"), d)?;
                check_demos(&f("demos"), d)?;
                no_duplicates(&f("demos"), d)?;
            }
            if let Some(s) = &v.seeds {
                non_empty(&f("seeds"), s)?;
                no_duplicates(&f("seeds"), s)?;
            }
            for (axis, grid) in [("train_grid", &v.train_grid), ("eval_grid", &v.eval_grid)] {
                for (k, vals) in grid {
                    if vals.is_empty() {
                        return Err(field_err(
                            &f(&format!("{axis}.{k}")),
                            "[]",
                            "a non-empty list of values",
                        ));
                    }
                }
            }
            for k in v.train_grid.keys() {
                if v.train_sets.contains_key(k) {
                    return Err(field_err(
                        &f(&format!("train_grid.{k}")),
                        k,
                        "a key not also fixed in train_sets",
                    ));
                }
            }
            for k in v.eval_grid.keys() {
                if v.eval_sets.contains_key(k) {
                    return Err(field_err(
                        &f(&format!("eval_grid.{k}")),
                        k,
                        "a key not also fixed in eval_sets",
                    ));
                }
            }
        }
        Ok(())
    }
}

fn is_safe_name(s: &str) -> bool {
    !s.is_empty()
        && s.chars()
            .all(|c| c.is_ascii_alphanumeric() || matches!(c, '_' | '-' | '.'))
}

fn non_empty<T>(field: &str, v: &[T]) -> Result<(), HarnessError> {
    if v.is_empty() {
        Err(field_err(field, "[]", "a non-empty list"))
    } else {
        Ok(())
    }
}

fn check_demos(field: &str, v: &[usize]) -> Result<(), HarnessError> {
    match v.iter().find(|&&n| !(1..=MAX_DEMOS).contains(&n)) {
        Some(&n) => Err(field_err(
            field,
            n,
            format!("demo counts in 1 ..= {MAX_DEMOS}"),
        )),
        None => Ok(()),
    }
}

fn no_duplicates<T: PartialEq + std::fmt::Debug>(field: &str, v: &[T]) -> Result<(), HarnessError> {
    for (i, a) in v.iter().enumerate() {
        if v[..i].contains(a) {
            return Err(field_err(field, format!("{a:?}"), "each entry once"));
        }
    }
    Ok(())
}

/// A TOML value as the override string the policy registry parses (`parse_sets` style):
/// strings bare, numbers in shortest form (`1.0` -> `1`), arrays and tables as JSON.
pub fn value_string(field: &str, v: &toml::Value) -> Result<String, HarnessError> {
    Ok(match v {
        toml::Value::String(s) => s.clone(),
        toml::Value::Integer(i) => i.to_string(),
        toml::Value::Float(f) if f.is_finite() => format!("{f}"),
        toml::Value::Float(f) => {
            return Err(field_err(field, f, "a finite number"));
        }
        toml::Value::Boolean(b) => b.to_string(),
        toml::Value::Datetime(d) => {
            return Err(field_err(
                field,
                d,
                "a string, number, boolean, array or table",
            ));
        }
        toml::Value::Array(_) | toml::Value::Table(_) => serde_json::to_string(v)
            .map_err(|e| field_err(field, e, "a JSON-representable value"))?,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_strings_are_canonical() {
        let s = |t: &str| {
            let v: toml::Table = toml::from_str(&format!("x = {t}")).unwrap();
            value_string("x", &v["x"]).unwrap()
        };
        assert_eq!(s("1.0"), "1");
        assert_eq!(s("0.25"), "0.25");
        assert_eq!(s("10"), "10");
        assert_eq!(s("\"p99\""), "p99");
        assert_eq!(s("[32, 32]"), "[32,32]");
        assert_eq!(s("true"), "true");
    }

    #[test]
    fn structure_errors_name_the_field() {
        let base = "name = \"t\"\ntasks = [\"reach_target\"]\ndemos = [3]\nseeds = [0]\n";
        let err = |extra: &str| {
            parse(&format!("{base}{extra}"), "t.toml")
                .and_then(|c| c.validate_structure())
                .unwrap_err()
                .to_string()
        };
        assert!(err("").contains("variant"));
        let e = err("[[variant]]\nlabel = \"a\"\neval_grid = { eta = [] }\n");
        assert!(e.contains("variant[0].eval_grid.eta"), "{e}");
        let e = err("[[variant]]\nlabel = \" \"\n");
        assert!(e.contains("variant[0].label"), "{e}");
        let e = err("[eval]\nepisodes = 0\n[[variant]]\nlabel = \"a\"\n");
        assert!(e.contains("eval.episodes"), "{e}");
    }

    /// Counts far beyond any real use (typos such as 1e12) fail at parse, naming the field,
    /// the value and the bound, so `--dry-run` catches them before any compute.
    #[test]
    fn huge_counts_fail_at_parse_naming_the_bound() {
        let with = |demos: &str, eval: &str| {
            let text = format!(
                "name = \"t\"\ntasks = [\"reach_target\"]\ndemos = [{demos}]\nseeds = [0]\n\
                 [eval]\n{eval}\n[[variant]]\nlabel = \"a\"\n"
            );
            parse(&text, "t.toml")
                .and_then(|c| c.validate_structure())
                .map(|_| ())
                .map_err(|e| e.to_string())
        };
        with("10000", "episodes = 100000\nn_envs = 1024").unwrap();
        let e = with("10001", "").unwrap_err();
        assert!(
            e.contains("demos") && e.contains("10001") && e.contains("1 ..= 10000"),
            "{e}"
        );
        let e = with("3", "episodes = 1000000000000").unwrap_err();
        assert!(e.contains("episodes") && e.contains("1 ..= 100000"), "{e}");
        let e = with("3", "n_envs = 1025").unwrap_err();
        assert!(e.contains("n_envs") && e.contains("1 ..= 1024"), "{e}");
    }
}

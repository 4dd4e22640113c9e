//! The variants of a sweep (its table rows) expanded from `[[variant]]` specs: policy
//! defaults merged with the variant's fixed overrides, cartesian `train_grid` / `eval_grid`
//! axes, `{key}` placeholders filled in labels, and labels turned into directory names;
//! every bad field is an error naming it.

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use segbench_envs::registry as envs;
use segbench_policies::registry as policies;

use super::config::{field_err, value_string, SweepConfig, DEFAULT_POLICY, DEFAULT_PROFILE};
use crate::error::HarnessError;

/// One expanded variant (a table row).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Variant {
    /// Position in the sweep (table row order).
    pub index: usize,
    /// Row label.
    pub label: String,
    /// File-system-safe form of the label (job directory component).
    pub slug: String,
    /// Policy registry name.
    pub policy: String,
    /// Hyperparameter profile.
    pub profile: String,
    /// Training-time overrides, sorted by key.
    pub train_sets: Vec<(String, String)>,
    /// Inference-time overrides, sorted by key.
    pub eval_sets: Vec<(String, String)>,
    /// Resolved task ids.
    pub tasks: Vec<String>,
    /// Demo counts.
    pub demos: Vec<usize>,
    /// Training seeds.
    pub seeds: Vec<u64>,
}

/// A label as a directory name: letters, digits, `-`, `_`, `.`, `=`, `+` kept, the
/// paper's Greek letters spelled out, runs of anything else become one `_`.
pub fn slugify(label: &str) -> String {
    let mut s = String::new();
    for c in label.trim().chars() {
        // The paper's symbols, spelled out so the directory names stay ASCII.
        let word = match c {
            'δ' | 'Δ' => Some("delta"),
            'η' => Some("eta"),
            '×' => Some("x"),
            _ => None,
        };
        if let Some(w) = word {
            s.push_str(w);
        } else if c.is_ascii_alphanumeric() || matches!(c, '-' | '_' | '.' | '=' | '+') {
            s.push(c);
        } else if !s.ends_with('_') {
            s.push('_');
        }
    }
    let s = s.trim_matches('_').to_string();
    if s.is_empty() || s == "." || s == ".." {
        "variant".to_string()
    } else {
        s
    }
}

/// Resolves a task id, naming the sweep field on failure. `python:` plug-in ids pass as given.
pub(super) fn resolve_task(field: &str, id: &str) -> Result<String, HarnessError> {
    envs::canonical_id(id).map_err(|_| {
        field_err(
            field,
            id,
            format!(
                "a registered task id or bare name: {}",
                envs::task_ids().join(", ")
            ),
        )
    })
}

/// Checks that `name` is a registered policy, naming the sweep field otherwise.
pub(super) fn check_policy(field: &str, name: &str) -> Result<(), HarnessError> {
    policies::lookup(name).map(|_| ()).map_err(|_| {
        field_err(
            field,
            name,
            format!(
                "a registered policy: {}",
                policies::policy_names().join(", ")
            ),
        )
    })
}

/// Fills `{key}` placeholders of a label template; axes without a placeholder are appended.
fn fill_label(template: &str, axes: &[(String, String)], n_combos: usize) -> String {
    let mut label = template.to_string();
    let mut rest = Vec::new();
    for (k, v) in axes {
        let ph = format!("{{{k}}}");
        if label.contains(&ph) {
            label = label.replace(&ph, v);
        } else if n_combos > 1 {
            rest.push(format!("{k}={v}"));
        }
    }
    if !rest.is_empty() {
        label = format!("{label} [{}]", rest.join(", "));
    }
    label
}

/// One grid axis: which override table, the key, the field name and the value strings.
struct Axis {
    train: bool,
    key: String,
    values: Vec<String>,
}

/// A sweep table of overrides (`train_sets`, `eval_sets`) as written.
type Sets = BTreeMap<String, toml::Value>;

/// Expands the variants of a sweep (grid axes, defaults, policies), checking each field.
pub fn expand_variants(cfg: &SweepConfig, tasks: &[String]) -> Result<Vec<Variant>, HarnessError> {
    for name in cfg.defaults.keys() {
        check_policy(&format!("defaults.{name}"), name)?;
    }
    let mut out: Vec<Variant> = Vec::new();
    // Which sweep field each variant came from, for error messages.
    let mut origin: Vec<usize> = Vec::new();
    for (i, spec) in cfg.variants.iter().enumerate() {
        let f = |name: &str| format!("variant[{i}].{name}");
        let policy = spec
            .policy
            .clone()
            .unwrap_or_else(|| DEFAULT_POLICY.to_string());
        check_policy(&f("policy"), &policy)?;
        let defaults = cfg.defaults.get(&policy).cloned().unwrap_or_default();
        let profile = spec
            .profile
            .clone()
            .or(defaults.profile.clone())
            .unwrap_or_else(|| DEFAULT_PROFILE.to_string());
        // The policy's defaults, then the variant's own values, as override strings.
        let merged = |table: &str, defaults: &Sets, own: &Sets| {
            let mut out = BTreeMap::new();
            for (k, v) in defaults {
                let field = format!("defaults.{policy}.{table}.{k}");
                out.insert(k.clone(), value_string(&field, v)?);
            }
            for (k, v) in own {
                out.insert(k.clone(), value_string(&f(&format!("{table}.{k}")), v)?);
            }
            Ok::<_, HarnessError>(out)
        };
        let train_base = merged("train_sets", &defaults.train_sets, &spec.train_sets)?;
        let eval_base = merged("eval_sets", &defaults.eval_sets, &spec.eval_sets)?;
        let mut axes = Vec::new();
        for (train, grid, name) in [
            (true, &spec.train_grid, "train_grid"),
            (false, &spec.eval_grid, "eval_grid"),
        ] {
            for (k, vals) in grid {
                let values = vals
                    .iter()
                    .enumerate()
                    .map(|(j, v)| value_string(&f(&format!("{name}.{k}[{j}]")), v))
                    .collect::<Result<Vec<_>, _>>()?;
                axes.push(Axis {
                    train,
                    key: k.clone(),
                    values,
                });
            }
        }
        let v_tasks = match &spec.tasks {
            Some(list) => {
                let mut r = Vec::new();
                for (j, t) in list.iter().enumerate() {
                    let id = resolve_task(&f(&format!("tasks[{j}]")), t)?;
                    if !tasks.contains(&id) {
                        return Err(field_err(
                            &f(&format!("tasks[{j}]")),
                            t,
                            format!("one of the sweep's tasks: {}", tasks.join(", ")),
                        ));
                    }
                    r.push(id);
                }
                r
            }
            None => tasks.to_vec(),
        };
        let demos = spec.demos.clone().unwrap_or_else(|| cfg.demos.clone());
        let seeds = spec.seeds.clone().unwrap_or_else(|| cfg.seeds.clone());
        let n_combos: usize = axes.iter().map(|a| a.values.len()).product();
        for combo in 0..n_combos {
            // Mixed-radix decoding of the combination index; the last axis varies fastest.
            let mut rem = combo;
            let mut picked = vec![0usize; axes.len()];
            for (j, a) in axes.iter().enumerate().rev() {
                picked[j] = rem % a.values.len();
                rem /= a.values.len();
            }
            let mut train_sets = train_base.clone();
            let mut eval_sets = eval_base.clone();
            let mut filled = Vec::new();
            for (a, &p) in axes.iter().zip(&picked) {
                let v = a.values[p].clone();
                filled.push((a.key.clone(), v.clone()));
                if a.train {
                    train_sets.insert(a.key.clone(), v);
                } else {
                    eval_sets.insert(a.key.clone(), v);
                }
            }
            let label = fill_label(&spec.label, &filled, n_combos);
            out.push(Variant {
                index: out.len(),
                slug: slugify(&label),
                label,
                policy: policy.clone(),
                profile: profile.clone(),
                train_sets: train_sets.into_iter().collect(),
                eval_sets: eval_sets.into_iter().collect(),
                tasks: v_tasks.clone(),
                demos: demos.clone(),
                seeds: seeds.clone(),
            });
            origin.push(i);
        }
    }
    for (a, va) in out.iter().enumerate() {
        for vb in &out[..a] {
            if va.label == vb.label {
                return Err(field_err(
                    &format!("variant[{}].label", origin[a]),
                    &va.label,
                    "a label used by no other variant",
                ));
            }
            if va.slug == vb.slug {
                return Err(field_err(
                    &format!("variant[{}].label", origin[a]),
                    &va.label,
                    format!(
                        "a label whose directory name `{}` differs from that of `{}`",
                        va.slug, vb.label
                    ),
                ));
            }
        }
    }
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn slugs_and_labels() {
        assert_eq!(slugify("L=10 (w/o DTE)"), "L=10_w_o_DTE");
        assert_eq!(slugify("δ=p99"), "delta=p99");
        assert_eq!(slugify("η = 0.5"), "eta_=_0.5");
        assert_eq!(slugify("///"), "variant");
        let axes = vec![
            ("eta".to_string(), "0.5".to_string()),
            ("mode".to_string(), "rand".to_string()),
        ];
        assert_eq!(fill_label("eta={eta}", &axes, 4), "eta=0.5 [mode=rand]");
        assert_eq!(fill_label("x", &axes[..0], 1), "x");
    }
}

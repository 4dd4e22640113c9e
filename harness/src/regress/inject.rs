//! Deliberate regressions and model reuse for testing the gate itself.
//!
//! `--inject VARIANT:KEY=VALUE` adds an inference override to one variant of the sweep before
//! it runs (the variant keeps its label, so its cells are compared with the reference's cells
//! of that label): `SegDiff:mode=rand` turns DTE off, the paper's own ablation, a known large
//! drop on package. Training keys do not depend on inference overrides, so with
//! `--models-from DIR` (the output of an earlier run of the same sweep) only the evaluations
//! run: the datasets and trained models of matching content keys are hard-linked (copied where
//! links fail) from DIR. Together they let CI check, at evaluation cost only, that the gate
//! fails on a real regression and that re-evaluating unchanged models reproduces every
//! episode.

use std::path::Path;

use crate::error::{io_err, HarnessError};
use crate::results::TRAIN_DIR;
use crate::sweep::config;
use crate::sweep::graph::{expand, JobGraph};

/// One `--inject VARIANT:KEY=VALUE`.
#[derive(Debug, Clone, PartialEq)]
pub struct Injection {
    /// Variant label as written in the sweep file.
    pub variant: String,
    /// Inference override key.
    pub key: String,
    /// Its value (TOML: `rand` reads as a string, `0.5` as a float, `true` as a bool).
    pub value: toml::Value,
}

impl std::fmt::Display for Injection {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}:{}={}", self.variant, self.key, self.value)
    }
}

/// Parses `VARIANT:KEY=VALUE` (the variant label may itself hold `:`; the last `:` before
/// the `=` splits).
pub fn parse_injection(s: &str) -> Result<Injection, HarnessError> {
    let bad = |why: &str| HarnessError::Invalid {
        what: "--inject".into(),
        value: s.to_string(),
        accepted: format!(
            "VARIANT:KEY=VALUE, an inference override for one variant of the sweep, e.g. \
             `SegDiff:mode=rand` ({why})"
        ),
    };
    let (lhs, value) = s.split_once('=').ok_or_else(|| bad("no `=`"))?;
    let (variant, key) = lhs.rsplit_once(':').ok_or_else(|| bad("no `:`"))?;
    let (variant, key, value) = (variant.trim(), key.trim(), value.trim());
    if variant.is_empty() || key.is_empty() || value.is_empty() {
        return Err(bad("empty part"));
    }
    let value = toml::from_str::<toml::Table>(&format!("v = {value}"))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(value.to_string()));
    Ok(Injection {
        variant: variant.to_string(),
        key: key.to_string(),
        value,
    })
}

/// Reads a sweep file and applies `injections` to its variants; returns the graph and the
/// text recorded with the results (the file, plus a comment naming the injections).
pub fn load_sweep_injected(
    path: &Path,
    injections: &[Injection],
) -> Result<(JobGraph, String), HarnessError> {
    let (mut cfg, mut text) = config::read(path)?;
    for inj in injections {
        let labels: Vec<String> = cfg.variants.iter().map(|v| v.label.clone()).collect();
        let v = cfg
            .variants
            .iter_mut()
            .find(|v| v.label == inj.variant)
            .ok_or_else(|| HarnessError::Invalid {
                what: "--inject variant".into(),
                value: inj.variant.clone(),
                accepted: format!(
                    "a variant label of {}: {}",
                    path.display(),
                    labels.join(", ")
                ),
            })?;
        if v.eval_grid.contains_key(&inj.key) {
            return Err(HarnessError::Invalid {
                what: "--inject key".into(),
                value: inj.to_string(),
                accepted: format!("a key that is not an eval_grid axis of `{}`", inj.variant),
            });
        }
        v.eval_sets.insert(inj.key.clone(), inj.value.clone());
    }
    if !injections.is_empty() {
        let list: Vec<String> = injections.iter().map(Injection::to_string).collect();
        text.push_str(&format!(
            "\n# segbench regress --inject (applied on top of the file above): {}\n",
            list.join(", ")
        ));
    }
    Ok((expand(&cfg)?, text))
}

fn link_or_copy(from: &Path, to: &Path) -> Result<(), HarnessError> {
    if to.exists() {
        return Ok(());
    }
    if std::fs::hard_link(from, to).is_err() {
        // Another filesystem: copy to a temporary name, then rename, so a kill leaves no
        // half-written file under the real name.
        let tmp = to.with_extension("partial");
        std::fs::copy(from, &tmp).map_err(io_err(from))?;
        std::fs::rename(&tmp, to).map_err(io_err(to))?;
    }
    Ok(())
}

/// Links the datasets and trained models of `graph` that `from` holds into `out`; returns
/// how many training jobs were found. Unknown keys in `from` are ignored.
pub fn link_models(graph: &JobGraph, from: &Path, out: &Path) -> Result<usize, HarnessError> {
    if !from.join(TRAIN_DIR).is_dir() {
        return Err(HarnessError::Invalid {
            what: "--models-from".into(),
            value: from.display().to_string(),
            accepted: format!(
                "the output directory of an earlier run of this sweep (with a `{TRAIN_DIR}/` \
                 directory)"
            ),
        });
    }
    let mut rel: Vec<std::path::PathBuf> = Vec::new();
    for c in graph.collects.iter().filter(|c| c.source.is_none()) {
        let p = c.rel_path();
        rel.push(p.with_extension("json"));
        rel.push(p);
    }
    let mut found = 0;
    for t in &graph.trains {
        let dir = from.join(t.rel_dir());
        if !dir.is_dir() {
            continue;
        }
        found += 1;
        for entry in std::fs::read_dir(&dir).map_err(io_err(&dir))? {
            let entry = entry.map_err(io_err(&dir))?;
            if entry.file_type().map_err(io_err(&dir))?.is_file() {
                rel.push(t.rel_dir().join(entry.file_name()));
            }
        }
    }
    for r in rel {
        let src = from.join(&r);
        if !src.is_file() {
            continue;
        }
        let dst = out.join(&r);
        if let Some(parent) = dst.parent() {
            std::fs::create_dir_all(parent).map_err(io_err(parent))?;
        }
        link_or_copy(&src, &dst)?;
    }
    Ok(found)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn injections_parse_with_toml_values() {
        let i = parse_injection("SegDiff:mode=rand").unwrap();
        assert_eq!((i.variant.as_str(), i.key.as_str()), ("SegDiff", "mode"));
        assert_eq!(i.value, toml::Value::String("rand".into()));
        let i = parse_injection("DP (w/o TE):n_action_steps=4").unwrap();
        assert_eq!(i.variant, "DP (w/o TE)");
        assert_eq!(i.value, toml::Value::Integer(4));
        let i = parse_injection("a:b:eta=0.5").unwrap();
        assert_eq!((i.variant.as_str(), i.key.as_str()), ("a:b", "eta"));
        for bad in [
            "SegDiff",
            "SegDiff=rand",
            ":mode=rand",
            "SegDiff:=x",
            "SegDiff:mode=",
        ] {
            let e = parse_injection(bad).unwrap_err().to_string();
            assert!(e.contains("VARIANT:KEY=VALUE"), "{bad}: {e}");
        }
    }
}

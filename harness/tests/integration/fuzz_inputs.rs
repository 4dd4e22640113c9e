//! Structure-aware fuzzing of the files users hand to segbench, seeded so every run tries the
//! same cases (datasets are fuzzed in segbench-data, `fuzzed_datasets_never_crash_the_reader`):
//! - every shipped sweep TOML (`configs/sweeps/`), mutated at the value level (a leaf
//!   replaced by a hostile value: huge, negative, zero, NaN, the wrong type, an empty or
//!   nested container), the key level (a key removed, a table emptied) and the text level (a
//!   line dropped, duplicated or cut), then parsed and expanded to its job graph as
//!   `sweep --dry-run` does;
//! - the sidecars of toy SegDiff and BC checkpoints, mutated at the value level (and arrays
//!   lengthened or shortened), then opened, loaded and asked for one action.
//!
//! Each case must end in a value or an error, never a panic (a panic fails the test with the
//! case). Every tenth case also runs through the binary (`sweep --dry-run`, `eval`) under an
//! 8 GiB address-space limit (a robosuite sweep's dry run embeds Python and MuJoCo, which
//! need 2-4 GiB of address space): it must exit (no signal, so no abort and no allocation past
//! the limit), and a failed `eval` must leave no file at its `--out`. `SEGBENCH_FUZZ_CASES` scales the counts (the default is CI's; a long run:
//! `SEGBENCH_FUZZ_CASES=20000 cargo test --release -p segbench --test integration -- fuzz`).

use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use segbench::checkpoint::Checkpoint;
use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench_core::{ObsHistory, Observation};

use crate::common::{collect_reach, segbench, segbench_limited, text};

/// The address space a fuzzed command may use: a native run needs under 1 GiB, a dry run of
/// a robosuite sweep with the Python bridge aborts at 2 GiB and passes at 4 (measured).
const FUZZ_AS: u64 = 8 << 30;

/// Asserts a bounded run ended by exiting, not by a signal.
fn assert_exited(o: &std::process::Output, what: &str) {
    assert!(
        o.status.code().is_some(),
        "{what}: killed by a signal: {}",
        text(o)
    );
}

fn cases(default: usize) -> usize {
    std::env::var("SEGBENCH_FUZZ_CASES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(default)
}

/// A hostile replacement for a value.
fn hostile_json(rng: &mut ChaCha8Rng) -> serde_json::Value {
    use serde_json::json;
    match rng.random_range(0..14) {
        0 => json!(-1),
        1 => json!(0),
        2 => json!(u64::MAX),
        3 => json!(1e300),
        4 => json!(-1e300),
        5 => json!(i64::MIN),
        6 => json!("NaN"),
        7 => json!(""),
        8 => json!("bogus"),
        9 => json!(true),
        10 => json!([]),
        11 => json!({}),
        12 => json!([[1e30, -1e30], [0]]),
        _ => json!(null),
    }
}

/// A random leaf (or container) of `v`, by a random walk from the root.
fn pick<'a>(v: &'a mut serde_json::Value, rng: &mut ChaCha8Rng) -> &'a mut serde_json::Value {
    let descend = rng.random_bool(0.85);
    let len = match &*v {
        serde_json::Value::Object(m) => m.len(),
        serde_json::Value::Array(a) => a.len(),
        _ => 0,
    };
    if len == 0 || !descend {
        return v;
    }
    let i = rng.random_range(0..len);
    match v {
        serde_json::Value::Object(m) => {
            let key = m.keys().nth(i).unwrap().clone();
            pick(m.get_mut(&key).unwrap(), rng)
        }
        serde_json::Value::Array(a) => pick(&mut a[i], rng),
        _ => unreachable!(),
    }
}

/// One structure-aware mutation of a JSON document.
fn mutate_json(doc: &mut serde_json::Value, rng: &mut ChaCha8Rng) {
    let target = pick(doc, rng);
    match (rng.random_range(0..4), &mut *target) {
        (0, serde_json::Value::Object(m)) if !m.is_empty() => {
            let key = m.keys().nth(rng.random_range(0..m.len())).unwrap().clone();
            m.remove(&key);
        }
        (1, serde_json::Value::Array(a)) if !a.is_empty() => {
            if rng.random_bool(0.5) {
                a.truncate(rng.random_range(0..a.len()));
            } else {
                let last = a.last().unwrap().clone();
                a.extend(std::iter::repeat_n(last, rng.random_range(1..5)));
            }
        }
        _ => *target = hostile_json(rng),
    }
}

/// A TOML value for a mutated sweep.
fn hostile_toml(rng: &mut ChaCha8Rng) -> toml::Value {
    use toml::Value as T;
    match rng.random_range(0..13) {
        0 => T::Integer(-1),
        1 => T::Integer(0),
        2 => T::Integer(i64::MAX),
        3 => T::Integer(1_000_000_000_000),
        4 => T::Float(f64::NAN),
        5 => T::Float(f64::INFINITY),
        6 => T::Float(-1e300),
        7 => T::String(String::new()),
        8 => T::String("bogus".into()),
        9 => T::Boolean(true),
        10 => T::Array(vec![]),
        11 => T::Table(Default::default()),
        _ => T::Array(vec![T::Integer(u32::MAX.into()), T::String("x".into())]),
    }
}

fn pick_toml<'a>(v: &'a mut toml::Value, rng: &mut ChaCha8Rng) -> &'a mut toml::Value {
    let len = match &*v {
        toml::Value::Table(t) => t.len(),
        toml::Value::Array(a) => a.len(),
        _ => 0,
    };
    if len == 0 || !rng.random_bool(0.85) {
        return v;
    }
    let i = rng.random_range(0..len);
    match v {
        toml::Value::Table(t) => {
            let key = t.keys().nth(i).unwrap().clone();
            pick_toml(t.get_mut(&key).unwrap(), rng)
        }
        toml::Value::Array(a) => pick_toml(&mut a[i], rng),
        _ => unreachable!(),
    }
}

/// One mutation of a sweep file's text: structural (through the TOML tree) or textual.
fn mutate_sweep(text: &str, rng: &mut ChaCha8Rng) -> String {
    let lines: Vec<&str> = text.lines().collect();
    match rng.random_range(0..5) {
        0 if !lines.is_empty() => {
            let i = rng.random_range(0..lines.len());
            let mut l = lines.clone();
            l.remove(i);
            l.join("\n")
        }
        1 if !lines.is_empty() => {
            let i = rng.random_range(0..lines.len());
            let mut l = lines.clone();
            l.insert(i, lines[i]);
            l.join("\n")
        }
        2 if !lines.is_empty() => {
            let i = rng.random_range(0..lines.len());
            let cut = rng.random_range(0..=lines[i].len());
            let mut l: Vec<String> = lines.iter().map(|s| s.to_string()).collect();
            l[i] = lines[i].chars().take(cut).collect();
            l.join("\n")
        }
        _ => {
            let Ok(mut tree) = text.parse::<toml::Table>().map(toml::Value::Table) else {
                return text.to_string();
            };
            let target = pick_toml(&mut tree, rng);
            match target {
                toml::Value::Table(t) if !t.is_empty() && rng.random_bool(0.5) => {
                    let key = t.keys().nth(rng.random_range(0..t.len())).unwrap().clone();
                    t.remove(&key);
                }
                _ => *target = hostile_toml(rng),
            }
            toml::to_string(&tree).unwrap_or_default()
        }
    }
}

#[test]
fn fuzzed_sweep_files_parse_or_fail_never_panic() {
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../configs/sweeps");
    let mut files: Vec<_> = std::fs::read_dir(&root)
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "toml"))
        .collect();
    files.sort();
    assert!(files.len() >= 10, "{files:?}");
    let per_file = cases(40);
    let mut rng = ChaCha8Rng::seed_from_u64(2026);
    let (mut ok, mut errors, mut bounded) = (0usize, 0usize, 0usize);
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("fuzz.toml");
    let out = dir.path().join("out");
    for file in &files {
        let original = std::fs::read_to_string(file).unwrap();
        for case in 0..per_file {
            let mut text = original.clone();
            // 1-3 stacked mutations.
            for _ in 0..rng.random_range(1..=3) {
                text = mutate_sweep(&text, &mut rng);
            }
            let run =
                std::panic::catch_unwind(|| parse(&text, "fuzz.toml").and_then(|c| expand(&c)));
            match run {
                Ok(Ok(_)) => ok += 1,
                Ok(Err(_)) => errors += 1,
                Err(_) => panic!("{} case {case} panicked on:\n{text}", file.display()),
            }
            if case % 10 == 0 {
                std::fs::write(&cfg, &text).unwrap();
                let args = [
                    "sweep",
                    cfg.to_str().unwrap(),
                    "--out",
                    out.to_str().unwrap(),
                    "--dry-run",
                ];
                let o = segbench_limited(&args, libc::RLIMIT_AS, FUZZ_AS);
                let what = format!("{} case {case}", file.display());
                assert_exited(&o, &what);
                assert!(!out.exists(), "{what}: --dry-run wrote {}", out.display());
                bounded += 1;
            }
        }
    }
    eprintln!(
        "{} mutated sweep files: {ok} expanded, {errors} errors; {bounded} also run as \
         `sweep --dry-run` under an 8 GiB limit",
        files.len() * per_file
    );
    assert!(
        errors > 0,
        "no mutation was rejected: the mutator does nothing"
    );
}

#[test]
fn fuzzed_checkpoint_sidecars_load_or_fail_never_panic() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos.hdf5");
    collect_reach(&demos, "3");
    // Toy scale (common::segdiff_toy_sets as --set flags; values are JSON).
    let segdiff = [
        "train_steps=20",
        r#"net={"kind":"mlp","hidden":[32]}"#,
        "recon.max_samples=16",
        "inference.sampling_steps=3",
        "inference.inversion_steps=3",
        "train.optim.lr_warmup_steps=5",
    ];
    let mut rng = ChaCha8Rng::seed_from_u64(18);
    let per_policy = cases(150);
    for (policy, sets) in [("segdiff", &segdiff[..]), ("bc", &["train_steps=20"][..])] {
        let out = dir.path().join(policy);
        let mut args = vec![
            "train",
            "--policy",
            policy,
            "--demos",
            demos.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        for s in sets {
            args.extend(["--set", s]);
        }
        let o = segbench(&args);
        assert!(o.status.success(), "{}", text(&o));
        let sidecar = out.join("model.json");
        let mut original: serde_json::Value =
            serde_json::from_slice(&std::fs::read(&sidecar).unwrap()).unwrap();
        // Without its checksum the sidecar is read unchecked, so the mutations reach the
        // parser and the loader (with it, every mutation is caught before parsing).
        original
            .as_object_mut()
            .unwrap()
            .remove(segbench_policies::common::checkpoint::SIDECAR_SHA_FIELD);
        let dim = Checkpoint::open(&out).unwrap().meta.obs_layout.dim();
        let (mut loaded, mut errors, mut bounded) = (0usize, 0usize, 0usize);
        let eval_out = dir.path().join(format!("{policy}_eval.json"));
        for case in 0..per_policy {
            let mut doc = original.clone();
            for _ in 0..rng.random_range(1..=3) {
                mutate_json(&mut doc, &mut rng);
            }
            std::fs::write(&sidecar, serde_json::to_vec(&doc).unwrap()).unwrap();
            let run = std::panic::catch_unwind(|| -> Result<(), String> {
                let ck = Checkpoint::open(&out).map_err(|e| e.to_string())?;
                let mut p = ck
                    .load(&[], &candle_core::Device::Cpu, None)
                    .map_err(|e| e.to_string())?;
                p.reset(1, 0).map_err(|e| e.to_string())?;
                let h = ObsHistory {
                    frames: vec![Observation::new(vec![0.0; dim]); p.n_obs_steps()],
                };
                p.act(&[h]).map_err(|e| e.to_string())?;
                Ok(())
            });
            match run {
                Ok(Ok(())) => loaded += 1,
                Ok(Err(_)) => errors += 1,
                Err(_) => panic!(
                    "{policy} case {case} panicked on sidecar:\n{}",
                    serde_json::to_string_pretty(&doc).unwrap()
                ),
            }
            if case % 10 == 0 {
                let args = [
                    "eval",
                    "--checkpoint",
                    out.to_str().unwrap(),
                    "--episodes",
                    "2",
                    "--n-envs",
                    "2",
                    "--out",
                    eval_out.to_str().unwrap(),
                ];
                let o = segbench_limited(&args, libc::RLIMIT_AS, FUZZ_AS);
                let what = format!("{policy} case {case}");
                assert_exited(&o, &what);
                if o.status.success() {
                    std::fs::remove_file(&eval_out).unwrap();
                } else {
                    assert!(!eval_out.exists(), "{what}: a failed eval left its --out");
                }
                bounded += 1;
            }
        }
        eprintln!(
            "{per_policy} mutated {policy} sidecars: {loaded} loaded and acted, {errors} errors; \
             {bounded} also run as `eval` under an 8 GiB limit"
        );
        assert!(errors > 0, "no {policy} mutation was rejected");
    }
}

//! Kill -9 at random points, and a full disk: `train` into an existing checkpoint, `collect`
//! into a new file, `eval --force` over an existing result and a whole `sweep`, each killed
//! at 24 points spread over an uninterrupted run's duration (stratified, seeded, so every
//! part of the run is hit: start-up, loading, the work, the final writes). After every kill
//! the output is whole: `train`'s directory holds the previous checkpoint or the new one
//! (weights, sidecar and `train_info.json` from the same run), never a mix; `collect`'s path
//! is absent or complete; `eval`'s result is the previous one or the new one; a killed sweep
//! resumed to the end gives the uninterrupted sweep's datasets, models and results. A rerun
//! after the kills gives the uninterrupted run's bytes and leaves nothing of the killed runs
//! behind. The full disk is a file-size limit (`RLIMIT_FSIZE`, with SIGXFSZ ignored, so a
//! write past it fails with EFBIG as on a full disk): each command fails with an error, the
//! previous output stays as it was and no temporary file is left.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{collect_reach, eval_results, segbench, segbench_limited, text, toy_sweep};

/// Kill points per command.
const KILLS: usize = 24;

/// Starts `segbench args`, kills it with SIGKILL after `after` (unless it finished first);
/// returns its wall time when it finished on its own.
fn run_killed(args: &[&str], after: Duration) -> Option<Duration> {
    let mut child = Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args(args)
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .spawn()
        .unwrap();
    let t0 = Instant::now();
    while t0.elapsed() < after {
        if let Some(status) = child.try_wait().unwrap() {
            assert!(status.success(), "segbench {args:?} failed on its own");
            return Some(t0.elapsed());
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    None
}

/// Runs `segbench args` to completion; returns its wall time.
fn run_timed(args: &[&str]) -> Duration {
    let t0 = Instant::now();
    let o = segbench(args);
    assert!(o.status.success(), "{}", text(&o));
    t0.elapsed()
}

/// `KILLS` kill times over `[0, 1.1 t)`, one per stratum, jittered by a seeded generator,
/// where `t` is the command's uninterrupted wall time: the reference run's at first, then the
/// shortest a run that finished before its kill took. A reference slowed by a busy machine
/// or a cold start would otherwise put most kill points past the end (CI, 2026-12-24: 16 of
/// 24 sweeps finished before their kill).
struct KillTimes {
    t: Duration,
    fractions: Vec<f64>,
}

impl KillTimes {
    fn new(t: Duration, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let fractions = (0..KILLS)
            .map(|i| 1.1 * (i as f64 + rng.random::<f64>()) / KILLS as f64)
            .collect();
        KillTimes { t, fractions }
    }

    /// The `i`-th kill time.
    fn at(&self, i: usize) -> Duration {
        self.t.mul_f64(self.fractions[i])
    }

    /// Records a run that finished on its own in `took`; returns 1 if it did, else 0.
    fn finished(&mut self, took: Option<Duration>) -> usize {
        match took {
            Some(d) => {
                self.t = self.t.min(d);
                1
            }
            None => 0,
        }
    }
}

/// The files that make one checkpoint, read.
fn checkpoint(dir: &Path) -> Option<[Vec<u8>; 2]> {
    Some([
        std::fs::read(dir.join("model.safetensors")).ok()?,
        std::fs::read(dir.join("model.json")).ok()?,
    ])
}

/// The training seed `train_info.json` records.
fn info_seed(dir: &Path) -> u64 {
    let v: serde_json::Value =
        serde_json::from_slice(&std::fs::read(dir.join("train_info.json")).unwrap()).unwrap();
    v["seed"].as_u64().unwrap()
}

/// Names in `dir` starting with `prefix` (what killed writers of a path left beside it).
fn leftovers(dir: &Path, prefix: &str) -> Vec<String> {
    std::fs::read_dir(dir)
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .filter(|n| n.starts_with(prefix))
        .collect()
}

/// `collect` of 6 reach_target demos into `out`.
fn collect_args(out: &Path) -> Vec<String> {
    [
        "collect",
        "--task",
        "reach_target",
        "--episodes",
        "6",
        "--out",
    ]
    .iter()
    .map(|s| s.to_string())
    .chain([out.display().to_string()])
    .collect()
}

fn train_args<'a>(demos: &'a str, out: &'a str, seed: &'a str) -> Vec<&'a str> {
    vec![
        "train",
        "--policy",
        "bc",
        "--demos",
        demos,
        "--seed",
        seed,
        "--set",
        "train_steps=300",
        "--out",
        out,
    ]
}

#[test]
fn train_killed_anywhere_leaves_the_old_checkpoint_or_the_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos.hdf5");
    collect_reach(&demos, "3");
    let demos = demos.to_str().unwrap();
    let ck = dir.path().join("ck");
    let reference = dir.path().join("reference");
    let ck_s = ck.to_str().unwrap();
    // The checkpoint that is there before every killed run (seed 0), and the one every
    // killed run is writing (seed 1), uninterrupted.
    run_timed(&train_args(demos, ck_s, "0"));
    let old = checkpoint(&ck).unwrap();
    let saved_old = dir.path().join("saved_old");
    copy_dir(&ck, &saved_old);
    let t = run_timed(&train_args(demos, reference.to_str().unwrap(), "1"));
    let new = checkpoint(&reference).unwrap();
    assert_ne!(old, new);

    let mut finished = 0;
    let mut kills = KillTimes::new(t, 18);
    for i in 0..KILLS {
        let after = kills.at(i);
        finished += kills.finished(run_killed(&train_args(demos, ck_s, "1"), after));
        let now = checkpoint(&ck).unwrap_or_else(|| panic!("kill {i} at {after:?}: no checkpoint"));
        if now == old {
            assert_eq!(
                info_seed(&ck),
                0,
                "kill {i} at {after:?}: train_info of another run"
            );
        } else {
            assert!(
                now == new,
                "kill {i} at {after:?}: a checkpoint of neither run"
            );
            assert_eq!(
                info_seed(&ck),
                1,
                "kill {i} at {after:?}: train_info of another run"
            );
            // Put the previous checkpoint back for the next kill.
            std::fs::remove_dir_all(&ck).unwrap();
            copy_dir(&saved_old, &ck);
        }
    }
    assert!(
        finished < KILLS / 2,
        "only {finished} of {KILLS} runs were killed"
    );
    // A rerun writes the uninterrupted run's bytes and removes the killed runs' leftovers.
    run_timed(&train_args(demos, ck_s, "1"));
    assert_eq!(checkpoint(&ck).unwrap(), new);
    assert_eq!(leftovers(dir.path(), ".ck."), Vec::<String>::new());
}

#[test]
fn collect_killed_anywhere_leaves_no_file_or_a_whole_one() {
    let dir = tempfile::tempdir().unwrap();
    let reference = dir.path().join("reference.hdf5");
    let path = dir.path().join("demos.hdf5");
    let args = collect_args;
    let run = |p: &PathBuf, after: Option<Duration>| {
        let a = args(p);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        match after {
            None => Some(run_timed(&a)),
            Some(t) => run_killed(&a, t),
        }
    };
    let t = run(&reference, None).unwrap();
    let whole = std::fs::read(&reference).unwrap();
    let mut finished = 0;
    let mut kills = KillTimes::new(t, 7);
    for i in 0..KILLS {
        let after = kills.at(i);
        finished += kills.finished(run(&path, Some(after)));
        if let Ok(bytes) = std::fs::read(&path) {
            assert!(bytes == whole, "kill {i} at {after:?}: a partial dataset");
            std::fs::remove_file(&path).unwrap();
        }
    }
    assert!(
        finished < KILLS / 2,
        "only {finished} of {KILLS} runs were killed"
    );
    run(&path, None);
    assert_eq!(std::fs::read(&path).unwrap(), whole);
}

fn eval_args<'a>(ck: &'a str, episodes: &'a str, out: &'a str) -> Vec<&'a str> {
    vec![
        "eval",
        "--checkpoint",
        ck,
        "--episodes",
        episodes,
        "--n-envs",
        "2",
        "--out",
        out,
        "--force",
    ]
}

/// An eval result without its wall-clock fields (what two runs must agree on).
fn eval_content(path: &Path) -> Option<serde_json::Value> {
    let bytes = std::fs::read(path).ok()?;
    let mut v: serde_json::Value = serde_json::from_slice(&bytes).ok()?;
    strip_timings(&mut v);
    Some(v)
}

fn strip_timings(v: &mut serde_json::Value) {
    match v {
        serde_json::Value::Object(m) => {
            m.retain(|k, _| !(k.ends_with("_s") || k.ends_with("_ms")));
            m.values_mut().for_each(strip_timings);
        }
        serde_json::Value::Array(a) => a.iter_mut().for_each(strip_timings),
        _ => {}
    }
}

#[test]
fn eval_killed_anywhere_leaves_the_old_result_or_the_new_one() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("demos.hdf5");
    collect_reach(&demos, "3");
    let ck = dir.path().join("ck");
    run_timed(&train_args(
        demos.to_str().unwrap(),
        ck.to_str().unwrap(),
        "0",
    ));
    let ck_before = checkpoint(&ck).unwrap();
    let ck = ck.to_str().unwrap();
    let out = dir.path().join("eval_info.json");
    let reference = dir.path().join("reference.json");
    let out_s = out.to_str().unwrap();
    // The result that is there before every killed run (2 episodes), and the one every
    // killed run is writing (6 episodes), uninterrupted.
    run_timed(&eval_args(ck, "2", out_s));
    let old = std::fs::read(&out).unwrap();
    let t = run_timed(&eval_args(ck, "6", reference.to_str().unwrap()));
    let new = eval_content(&reference).unwrap();
    assert_ne!(eval_content(&out).unwrap(), new);
    let mut finished = 0;
    let mut kills = KillTimes::new(t, 29);
    for i in 0..KILLS {
        let after = kills.at(i);
        finished += kills.finished(run_killed(&eval_args(ck, "6", out_s), after));
        let now = std::fs::read(&out).unwrap_or_else(|_| panic!("kill {i}: no result"));
        if now != old {
            assert_eq!(
                eval_content(&out),
                Some(new.clone()),
                "kill {i} at {after:?}: a result of neither run"
            );
            std::fs::write(&out, &old).unwrap();
        }
    }
    assert!(
        finished < KILLS / 2,
        "only {finished} of {KILLS} runs were killed"
    );
    run_timed(&eval_args(ck, "6", out_s));
    assert_eq!(eval_content(&out).unwrap(), new);
    assert_eq!(checkpoint(Path::new(ck)).unwrap(), ck_before);
    assert_eq!(
        leftovers(dir.path(), "eval_info.json."),
        Vec::<String>::new()
    );
}

/// Every file of a sweep's output that two runs must agree on, by relative path: datasets
/// (`data/*.hdf5`) and their collection markers, model weights and sidecars byte for byte,
/// eval results without wall-clock fields (the replay reports beside the datasets name their
/// directory).
fn sweep_outputs(root: &Path) -> Vec<(PathBuf, String)> {
    let mut out: Vec<(PathBuf, String)> = eval_results(root)
        .into_iter()
        .map(|(p, v)| (p, v.to_string()))
        .collect();
    for name in ["model.safetensors", "model.json"] {
        for p in crate::common::files_named(root, name) {
            let rel = p.strip_prefix(root).unwrap().to_path_buf();
            out.push((rel, format!("{:?}", std::fs::read(&p).unwrap())));
        }
    }
    let data = root.join("data");
    if let Ok(rd) = std::fs::read_dir(&data) {
        // The datasets and their collection markers (`<key>.json`; not the replay reports,
        // `<key>.replay.json`, which name their directory).
        for e in rd.flatten().filter(|e| {
            let name = e.file_name().to_string_lossy().into_owned();
            name.ends_with(".hdf5") || (name.ends_with(".json") && !name.ends_with(".replay.json"))
        }) {
            let rel = e.path().strip_prefix(root).unwrap().to_path_buf();
            out.push((rel, format!("{:?}", std::fs::read(e.path()).unwrap())));
        }
    }
    out.sort();
    out
}

#[test]
fn a_sweep_killed_anywhere_resumes_to_the_uninterrupted_result() {
    let dir = tempfile::tempdir().unwrap();
    let cfg = dir.path().join("kill.toml");
    std::fs::write(
        &cfg,
        toy_sweep(
            "kill",
            "[0]",
            4,
            60,
            "[[variant]]\nlabel = \"SegDiff\"\npolicy = \"segdiff\"\n",
        ),
    )
    .unwrap();
    let cfg = cfg.to_str().unwrap();
    let sweep = |out: &Path| -> Vec<String> {
        ["sweep", cfg, "--out", out.to_str().unwrap()]
            .iter()
            .map(|s| s.to_string())
            .collect()
    };
    let reference = dir.path().join("reference");
    let a = sweep(&reference);
    let t = run_timed(&a.iter().map(String::as_str).collect::<Vec<_>>());
    let want = sweep_outputs(&reference);
    assert!(want.len() >= 4, "{want:?}");
    let work = dir.path().join("work");
    let mut finished = 0;
    let mut kills = KillTimes::new(t, 41);
    for i in 0..KILLS {
        let after = kills.at(i);
        let _ = std::fs::remove_dir_all(&work);
        let a = sweep(&work);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        finished += kills.finished(run_killed(&a, after));
        // Resumed after the kill, the sweep finishes with the uninterrupted bytes.
        run_timed(&a);
        let got = sweep_outputs(&work);
        let differing: Vec<&PathBuf> = got
            .iter()
            .zip(&want)
            .filter(|(g, w)| g != w)
            .map(|(g, _)| &g.0)
            .collect();
        assert!(
            got.len() == want.len() && differing.is_empty(),
            "kill {i} at {after:?}: the resumed sweep differs from the uninterrupted one in \
             {differing:?} ({} vs {} files)",
            got.len(),
            want.len()
        );
        let stray: Vec<String> = walk_names(&work)
            .into_iter()
            .filter(|n| n.contains(".tmp-") || n.contains(".part-") || n.contains(".staging-"))
            .collect();
        assert_eq!(stray, Vec::<String>::new(), "kill {i} at {after:?}");
    }
    assert!(
        finished < KILLS / 2,
        "only {finished} of {KILLS} runs were killed"
    );
}

/// Names of every file and directory under `root`.
fn walk_names(root: &Path) -> Vec<String> {
    let mut out = Vec::new();
    if let Ok(rd) = std::fs::read_dir(root) {
        for e in rd.flatten() {
            out.push(e.file_name().to_string_lossy().into_owned());
            if e.path().is_dir() {
                out.extend(walk_names(&e.path()));
            }
        }
    }
    out
}

/// Runs `segbench args` with files limited to `max_bytes` (a full disk: writes past it fail
/// with EFBIG); returns the output, which must be a failure.
fn run_disk_full(args: &[&str], max_bytes: u64) -> String {
    let o = segbench_limited(args, libc::RLIMIT_FSIZE, max_bytes);
    assert!(!o.status.success(), "{args:?} succeeded on a full disk");
    assert!(
        o.status.code().is_some(),
        "{args:?} died of a signal on a full disk: {}",
        text(&o)
    );
    text(&o)
}

#[test]
fn a_full_disk_fails_the_command_and_keeps_the_previous_output() {
    let dir = tempfile::tempdir().unwrap();
    let root = dir.path();
    // collect: no dataset, no temporary.
    let demos = root.join("demos.hdf5");
    let whole = root.join("whole.hdf5");
    collect_reach(&whole, "6");
    let size = std::fs::metadata(&whole).unwrap().len();
    let args = collect_args(&demos);
    let args: Vec<&str> = args.iter().map(String::as_str).collect();
    let msg = run_disk_full(&args, size / 2);
    assert!(msg.contains("demos.hdf5"), "{msg}");
    assert!(!demos.exists());
    assert_eq!(leftovers(root, "demos.hdf5."), Vec::<String>::new());
    // train into an existing checkpoint: the old one stays whole, no staging is left.
    let whole = whole.to_str().unwrap();
    let ck = root.join("ck");
    run_timed(&train_args(whole, ck.to_str().unwrap(), "0"));
    let old = checkpoint(&ck).unwrap();
    let weights = old[0].len() as u64;
    let msg = run_disk_full(&train_args(whole, ck.to_str().unwrap(), "1"), weights / 2);
    assert!(msg.contains("ck"), "{msg}");
    assert_eq!(checkpoint(&ck).unwrap(), old);
    assert_eq!(info_seed(&ck), 0);
    assert_eq!(leftovers(root, ".ck."), Vec::<String>::new());
    // eval over an existing result: the old result stays, no temporary is left.
    let out = root.join("eval_info.json");
    let ck_s = ck.to_str().unwrap();
    run_timed(&eval_args(ck_s, "2", out.to_str().unwrap()));
    let before = std::fs::read(&out).unwrap();
    let msg = run_disk_full(&eval_args(ck_s, "4", out.to_str().unwrap()), 64);
    assert!(msg.contains("eval_info.json"), "{msg}");
    assert_eq!(std::fs::read(&out).unwrap(), before);
    assert_eq!(leftovers(root, "eval_info.json."), Vec::<String>::new());
}

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

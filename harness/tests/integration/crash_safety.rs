//! Kill -9 at random points: `train` into an existing checkpoint and `collect` into a new
//! file, each killed at 24 points spread over an uninterrupted run's duration (stratified,
//! seeded, so every part of the run is hit: start-up, loading, the work, the final writes).
//! After every kill the output is whole: `train`'s directory holds the previous checkpoint
//! or the new one (weights, sidecar and `train_info.json` from the same run), never a mix;
//! `collect`'s path is absent or complete. A rerun after the kills gives the uninterrupted
//! run's bytes and leaves nothing of the killed runs behind.

use std::path::{Path, PathBuf};
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::common::{collect_reach, segbench, text};

/// Kill points per command.
const KILLS: usize = 24;

/// Starts `segbench args`, kills it with SIGKILL after `after` (unless it finished first);
/// returns whether it finished on its own.
fn run_killed(args: &[&str], after: Duration) -> bool {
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
            return true;
        }
        std::thread::sleep(Duration::from_millis(2));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    false
}

/// Runs `segbench args` to completion; returns its wall time.
fn run_timed(args: &[&str]) -> Duration {
    let t0 = Instant::now();
    let o = segbench(args);
    assert!(o.status.success(), "{}", text(&o));
    t0.elapsed()
}

/// `KILLS` kill times over `[0, 1.1 t)`, one per stratum, jittered by a seeded generator.
fn kill_points(t: Duration, seed: u64) -> Vec<Duration> {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    (0..KILLS)
        .map(|i| t.mul_f64(1.1 * (i as f64 + rng.random::<f64>()) / KILLS as f64))
        .collect()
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
    for (i, after) in kill_points(t, 18).into_iter().enumerate() {
        finished += usize::from(run_killed(&train_args(demos, ck_s, "1"), after));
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
    let args = |p: &Path| -> Vec<String> {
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
        .chain([p.display().to_string()])
        .collect()
    };
    let run = |p: &PathBuf, after: Option<Duration>| {
        let a = args(p);
        let a: Vec<&str> = a.iter().map(String::as_str).collect();
        match after {
            None => {
                run_timed(&a);
                true
            }
            Some(t) => run_killed(&a, t),
        }
    };
    let t0 = Instant::now();
    run(&reference, None);
    let t = t0.elapsed();
    let whole = std::fs::read(&reference).unwrap();
    let mut finished = 0;
    for (i, after) in kill_points(t, 7).into_iter().enumerate() {
        finished += usize::from(run(&path, Some(after)));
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

fn copy_dir(from: &Path, to: &Path) {
    std::fs::create_dir_all(to).unwrap();
    for e in std::fs::read_dir(from).unwrap() {
        let e = e.unwrap();
        std::fs::copy(e.path(), to.join(e.file_name())).unwrap();
    }
}

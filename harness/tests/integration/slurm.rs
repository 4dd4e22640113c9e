//! A sweep on a real (one-node) Slurm cluster, end to end (issue 17): `scripts/slurm_local.sh
//! start` brings up munged, slurmctld and slurmd; `segbench sweep --slurm 3` runs a toy
//! sweep as a 3-task array plus a collate job, and its tables and evaluation results equal
//! a local run of the same sweep (timings and paths aside); then a fresh submission has one
//! array task cancelled mid-run (`scancel`), `--status` reports it killed, the same command
//! resubmits only that shard, and the results are again identical. Bad input (N = 0, N above
//! the training jobs, a missing sbatch) fails before anything is queued. The cluster is
//! stopped at the end unless it was already running. Skips, saying why, only when the
//! Slurm packages are missing and cannot be installed (not root, or no apt).

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::time::{Duration, Instant};

use crate::common::{eval_results, text, toy_sweep};

const SLURM_CONF: &str = "/tmp/segbench-slurm/slurm.conf";
/// Bound of every wait (the whole test takes ~30 s here).
const WAIT: Duration = Duration::from_secs(180);

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .parent()
        .unwrap()
        .to_path_buf()
}

fn cluster(cmd: &str) -> Output {
    Command::new("bash")
        .arg(repo().join("scripts/slurm_local.sh"))
        .arg(cmd)
        .output()
        .unwrap()
}

fn segbench_slurm(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_segbench"))
        .args(args)
        .env("SLURM_CONF", SLURM_CONF)
        .output()
        .unwrap()
}

fn slurm_cmd(prog: &str, args: &[&str]) -> Output {
    Command::new(prog)
        .args(args)
        .env("SLURM_CONF", SLURM_CONF)
        .output()
        .unwrap()
}

/// Waits until `done()` holds, or panics after [`WAIT`] naming `what` with `diag()`.
fn wait_until(what: &str, mut done: impl FnMut() -> bool, diag: impl Fn() -> String) {
    let t0 = Instant::now();
    while !done() {
        assert!(
            t0.elapsed() < WAIT,
            "timed out waiting for {what}: {}",
            diag()
        );
        std::thread::sleep(Duration::from_millis(200));
    }
}

/// The job ids a `--slurm` submission printed.
fn job_ids(o: &Output) -> (String, String) {
    let t = text(o);
    let line = t
        .lines()
        .find(|l| l.starts_with("submitted array job "))
        .unwrap_or_else(|| panic!("no submission line: {t}"));
    let w: Vec<&str> = line.split_whitespace().collect();
    let array = w[3].to_string();
    let collate = w[w.iter().position(|x| *x == "collate").unwrap() + 2].to_string();
    (array, collate)
}

fn in_queue(job: &str) -> bool {
    let o = slurm_cmd("squeue", &["-h", "-o", "%i", "-j", job]);
    o.status.success() && !String::from_utf8_lossy(&o.stdout).trim().is_empty()
}

fn status(out: &str) -> String {
    text(&segbench_slurm(&["sweep", "--status", out]))
}

fn same_results(a: &Path, b: &Path) {
    for f in ["table.md", "table.csv", "cells.csv"] {
        assert_eq!(
            std::fs::read(a.join(f)).unwrap(),
            std::fs::read(b.join(f)).unwrap(),
            "{f} of {} and {}",
            a.display(),
            b.display()
        );
    }
    let (ra, rb) = (eval_results(a), eval_results(b));
    assert_eq!(ra.len(), 8);
    assert_eq!(ra, rb);
}

#[test]
fn a_slurm_sweep_equals_a_local_run_and_resumes_a_killed_task() {
    let was_running = cluster("status").status.success();
    let up = cluster("start");
    if !up.status.success() {
        let t = text(&up);
        if t.contains("installing them needs root")
            || t.contains("could not install")
            || t.contains("not a Debian-like system")
        {
            eprintln!("SKIP slurm test: the Slurm packages cannot be installed here: {t}");
            return;
        }
        panic!("the local Slurm cluster did not start: {t}");
    }
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    // 4 trainings (SegDiff and DP, seeds 0 and 1) of 1500 toy steps, long enough (a few
    // seconds) to cancel one mid-run; 8 evaluations.
    let sweep = toy_sweep(
        "slurm_toy",
        "[0, 1]",
        4,
        1500,
        "[[variant]]\nlabel = \"SegDiff\"\n\n[[variant]]\nlabel = \"RAND\"\neval_sets = { mode = \"rand\" }\n\n\
         [[variant]]\nlabel = \"DP\"\npolicy = \"dp\"\n\n[[variant]]\nlabel = \"DP (w/ TE)\"\npolicy = \"dp\"\neval_sets = { temporal_ensembling = true }\n",
    );
    std::fs::write(p("toy.toml"), &sweep).unwrap();
    let cfg = p("toy.toml");

    // Bad input fails before anything is queued.
    for (n, want) in [("0", "1 to 4 shards"), ("5", "1 to 4 shards")] {
        let o = segbench_slurm(&["sweep", &cfg, "--out", &p("never"), "--slurm", n]);
        assert!(
            !o.status.success() && text(&o).contains(want),
            "{}",
            text(&o)
        );
    }
    let o = segbench_slurm(&[
        "sweep",
        &cfg,
        "--out",
        &p("never"),
        "--slurm",
        "2",
        "--sbatch",
        "/no/sbatch",
    ]);
    assert!(
        text(&o).contains("`/no/sbatch` (not found)"),
        "{}",
        text(&o)
    );
    let o = segbench_slurm(&[
        "sweep",
        &cfg,
        "--out",
        &p("never"),
        "--slurm",
        "2",
        "--sbatch-arg=--cpus-per-task=64",
    ]);
    assert!(
        !o.status.success() && text(&o).contains("--test-only"),
        "more CPUs than the node has must be refused at submission: {}",
        text(&o)
    );
    assert!(!Path::new(&p("never")).exists(), "nothing may be written");

    // The reference: the same sweep run locally.
    let local = p("local");
    let o = segbench_slurm(&["sweep", &cfg, "--out", &local]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(segbench_slurm(&["table", &local]).status.success());

    // 1. Three shards on Slurm, then the collate job.
    let out = p("slurm");
    let o = segbench_slurm(&["sweep", &cfg, "--out", &out, "--slurm", "3"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("is under /tmp"), "{}", text(&o));
    let (array, collate) = job_ids(&o);
    wait_until(
        "the array and collate jobs",
        || !in_queue(&array) && !in_queue(&collate),
        || status(&out),
    );
    let st = status(&out);
    assert!(st.contains("3 done, 0 running, 0 failed"), "{st}");
    same_results(Path::new(&local), Path::new(&out));
    // Resubmitting a finished sweep queues nothing.
    let o = segbench_slurm(&["sweep", &cfg, "--out", &out, "--slurm", "3"]);
    assert!(text(&o).contains("nothing submitted"), "{}", text(&o));

    // 2. A task cancelled mid-run: the shard with the most trainings is killed once it has
    // started; the same command resubmits it alone; the results are again identical.
    let out2 = p("slurm2");
    let o = segbench_slurm(&["sweep", &cfg, "--out", &out2, "--slurm", "3"]);
    assert!(o.status.success(), "{}", text(&o));
    let (array2, collate2) = job_ids(&o);
    let victim = (0..3u64)
        .max_by_key(|i| {
            let s = segbench::sweep::Shard {
                index: *i,
                count: 3,
            };
            let g = segbench::sweep::graph::expand(
                &segbench::sweep::config::parse(&sweep, "toy").unwrap(),
            )
            .unwrap();
            (s.select(&g).trains.len(), std::cmp::Reverse(*i))
        })
        .unwrap();
    let record = Path::new(&out2)
        .join("shards")
        .join(format!("{victim}-of-3.json"));
    wait_until(
        "the victim shard to start",
        || record.is_file(),
        || status(&out2),
    );
    let o = slurm_cmd("scancel", &[&format!("{array2}_{victim}")]);
    assert!(o.status.success(), "{}", text(&o));
    wait_until(
        "the array and collate jobs after scancel",
        || !in_queue(&array2) && !in_queue(&collate2),
        || status(&out2),
    );
    let st = status(&out2);
    assert!(
        st.contains(&format!("| {victim}/3 | killed |")),
        "the cancelled shard must show as killed: {st}"
    );
    assert!(st.contains("resubmit the unfinished shards"), "{st}");
    let o = segbench_slurm(&["sweep", &cfg, "--out", &out2, "--slurm", "3"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains(&format!("(shards {victim} of 3)")),
        "only the killed shard is resubmitted: {}",
        text(&o)
    );
    let (array3, collate3) = job_ids(&o);
    wait_until(
        "the resubmitted shard and its collate job",
        || !in_queue(&array3) && !in_queue(&collate3),
        || status(&out2),
    );
    assert!(status(&out2).contains("3 done"), "{}", status(&out2));
    same_results(Path::new(&local), Path::new(&out2));

    if !was_running {
        let o = cluster("stop");
        assert!(o.status.success(), "{}", text(&o));
        assert!(!Path::new("/tmp/segbench-slurm").exists());
    }
}

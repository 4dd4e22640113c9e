//! A sweep on a Python plug-in task, end to end (issue 21): `python:<module>:<Class>` ids go
//! through the same lookup as registered ones in collect, train, eval and the sweep, and come
//! out as their own table column. The task is the toy plug-in
//! `scripts/segbench_py/toy_env.py:PointReach` (a speed-limited point reaching a seeded goal
//! that is part of the observation); the policy is BC, the cheapest to train. Measured with
//! exactly this setup on Intel Xeon: 10 / 10. Cost: a few CPU-seconds.

use segbench::sweep::config::parse;
use segbench::sweep::graph::expand;
use segbench::sweep::run::{run_sweep, RunOptions};

const POINT: &str = "python:segbench_py.toy_env:PointReach";

#[test]
fn a_sweep_collects_trains_and_evaluates_on_a_python_plugin() {
    let dir = tempfile::tempdir().unwrap();
    let sweep = format!(
        r#"
name = "plugin"
tasks = ["{POINT}"]
demos = [20]
seeds = [0]
[eval]
episodes = 10
n_envs = 10
[defaults.bc]
profile = "quick"
train_sets = {{ train_steps = 300 }}
[[variant]]
label = "BC"
policy = "bc"
"#
    );
    let graph = expand(&parse(&sweep, "plugin.toml").unwrap()).unwrap();
    assert_eq!((graph.trains.len(), graph.evals.len()), (1, 1));
    let out = dir.path().join("out");
    let summary = run_sweep(
        &graph,
        &sweep,
        &RunOptions {
            progress: false,
            ..RunOptions::new(&out)
        },
    )
    .unwrap();
    assert!(summary.failed.is_empty(), "{:?}", summary.failed);

    let (table, res) = segbench::cmd::table::write_tables(&out).unwrap();
    assert_eq!(res.tasks, [POINT]);
    assert_eq!(res.records.len(), 1);
    let r = &res.records[0];
    assert_eq!(r.episodes, 10);
    eprintln!("BC on {POINT}: {} / {}", r.successes, r.episodes);
    assert!(r.successes >= 8, "BC on {POINT}: {} / 10", r.successes);
    assert_eq!(table.rows.len(), 1);
}

/// `segbench tasks --task ID` builds a named plug-in and prints its row; an id that cannot be
/// loaded, and a name that matches no registered task, are errors (they used to print an empty
/// table and exit 0).
#[test]
fn the_task_table_lists_a_named_plugin_and_refuses_unknown_ids() {
    let row = segbench::cmd::tasks::plugin_row(POINT).unwrap();
    assert_eq!(
        (row.id.as_str(), row.max_steps, row.obs_dim, row.keyposes),
        (POINT, 60, Some(6), Some(1))
    );
    let err = segbench::cmd::tasks::plugin_row("python:segbench_py.toy_env:Nope")
        .unwrap_err()
        .to_string();
    assert!(err.contains("Nope") && err.contains("PointReach"), "{err}");
    let err = segbench::cmd::tasks::run(false, 1, Some("no_such_task"))
        .unwrap_err()
        .to_string();
    assert!(
        err.contains("no_such_task") && err.contains("reach_target-v0"),
        "{err}"
    );
}

/// A policy's required observation fields are checked before any compute (issue 21): CoA
/// and DP+AWE read the end-effector orientation, which the toy plug-in does not have, so a
/// sweep training them on it fails at `--dry-run`, naming the field and the task's layout,
/// and writes nothing.
#[test]
fn a_policy_needing_a_field_the_plugin_lacks_fails_before_compute() {
    let dir = tempfile::tempdir().unwrap();
    for (policy, profile) in [("coa", "quick"), ("dp", "quick_awe")] {
        let sweep = format!(
            r#"
name = "needs"
tasks = ["{POINT}"]
demos = [5]
seeds = [0]
[[variant]]
label = "X"
policy = "{policy}"
profile = "{profile}"
"#
        );
        let graph = expand(&parse(&sweep, "needs.toml").unwrap()).unwrap();
        let out = dir.path().join(policy);
        for dry_run in [true, false] {
            let err = run_sweep(
                &graph,
                &sweep,
                &RunOptions {
                    progress: false,
                    dry_run,
                    ..RunOptions::new(&out)
                },
            )
            .unwrap_err()
            .to_string();
            assert!(
                err.contains("`eef_quat` or `robot0_eef_quat` field of 4 values")
                    && err.contains("eef_pos (3), goal (3)")
                    && err.contains(policy),
                "{policy} / {profile}: {err}"
            );
            assert!(!out.exists(), "nothing may be written: {err}");
        }
    }
}

/// `segbench check-task` on Python plug-ins (issue 21): the worked example passes every check
/// that applies; a plug-in whose `step` raises fails the checks that step it, with the
/// Python error in the detail, and the report is still printed (no crash).
#[test]
fn check_task_reports_on_python_plugins() {
    use segbench::cmd::check_task::{check_task, markdown, Verdict};
    let rows = check_task(POINT, 3).unwrap();
    let report = markdown(POINT, &rows);
    eprintln!("{report}");
    assert!(rows.iter().all(|r| r.verdict != Verdict::Fail), "{report}");
    assert!(
        report.contains("| expert success | pass | 3 / 3 seeds |"),
        "{report}"
    );
    let crash = "python:segbench_py.toy_env:CrashingEnv";
    let rows = check_task(crash, 2).unwrap();
    let report = markdown(crash, &rows);
    eprintln!("{report}");
    let det = rows.iter().find(|r| r.check == "determinism").unwrap();
    assert_eq!(det.verdict, Verdict::Fail, "{report}");
    assert!(det.detail.contains("error"), "{report}");
}

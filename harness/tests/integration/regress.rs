//! `segbench regress` end to end on a toy sweep: `--update` writes a reference with its
//! provenance header, a rerun passes, a reference the run falls significantly below fails
//! with a table of what dropped, a reference cell the sweep lacks fails, malformed or foreign
//! references fail before any compute with the line at fault, an existing output directory is
//! refused unless `--reuse` / `--fresh`, `--jobs 2` workers reproduce the same episodes,
//! `--explain` prints the rule and power without running, and `--inject` with
//! `--models-from` re-evaluates the trained models only, with the injected variant's cells
//! changed and every other cell identical episode for episode.

use std::path::Path;

use segbench::regress::{
    parse_reference, read_reference, CellCount, COLUMNS, LEGACY_COLUMNS, RUN_CELLS,
};

use crate::common::{segbench, text, toy_sweep};

/// SegDiff and DP at toy scale on reach_target (MLP noise nets of width 32, 30 steps,
/// 3 demos, 4 evaluation episodes): two models, three cells.
fn sweep() -> String {
    toy_sweep(
        "toy",
        "[0]",
        4,
        30,
        r#"
[[variant]]
label = "SegDiff"

[[variant]]
label = "RAND"
eval_sets = { mode = "rand" }

[[variant]]
label = "DP (w/o TE)"
policy = "dp"
"#,
    )
}

/// Writes cells in the older counts-only layout (so these checks use the unpaired test).
fn write_cells(path: &Path, header: &str, cells: &[CellCount]) {
    let mut s = format!("{header}{}\n", LEGACY_COLUMNS.join(","));
    for c in cells {
        s.push_str(&format!(
            "{},\"{}\",{},{},{},{},{:.4},{}\n",
            c.id.task,
            c.id.variant,
            c.id.n_demos,
            c.id.seed,
            c.successes,
            c.episodes,
            c.rate(),
            c.eval_key
        ));
    }
    std::fs::write(path, s).unwrap();
}

#[test]
fn update_check_drop_missing_and_workers() {
    let dir = tempfile::tempdir().unwrap();
    let p = |name: &str| dir.path().join(name).to_str().unwrap().to_string();
    std::fs::write(p("toy.toml"), sweep()).unwrap();
    let (cfg, reference, out) = (p("toy.toml"), p("ref.csv"), p("out"));

    // `segbench regress --sweep toy.toml --reference ref.csv` plus `extra`.
    let check = |extra: &[&str]| {
        let mut args = vec!["regress", "--sweep", &cfg, "--reference", &reference];
        args.extend_from_slice(extra);
        segbench(&args)
    };

    // A check needs a reference, and says how to make one.
    let o = check(&["--out", &out]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("no such file") && text(&o).contains("--update"),
        "{}",
        text(&o)
    );
    assert!(
        !Path::new(&out).exists(),
        "nothing may run without a reference"
    );

    // --update runs the sweep and writes the reference with its provenance.
    let o = check(&["--out", &out, "--update"]);
    assert!(o.status.success(), "{}", text(&o));
    let raw = std::fs::read_to_string(&reference).unwrap();
    assert!(
        raw.contains(&format!(
            "# regenerate: segbench regress --sweep {cfg} --reference {reference} --update"
        )),
        "{raw}"
    );
    let r = read_reference(Path::new(&reference)).unwrap();
    for k in [
        "sweep",
        "sweep_sha256",
        "commit",
        "date",
        "machine",
        "rollout",
    ] {
        assert!(r.meta.contains_key(k), "header lacks `{k}`: {raw}");
    }
    assert_eq!(r.meta["sweep"], "toy");
    let labels: Vec<&str> = r.cells.iter().map(|c| c.id.variant.as_str()).collect();
    assert_eq!(labels, ["SegDiff", "RAND", "DP (w/o TE)"]);
    assert!(r
        .cells
        .iter()
        .all(|c| c.episodes == 4 && c.eval_key.len() == 16));
    // Every episode's outcome is kept, seeds from the rollout's base.
    for c in &r.cells {
        let o = c.outcomes.as_ref().expect("per-episode outcomes");
        assert_eq!(o.seed_base, 100_000);
        assert_eq!(o.success.iter().filter(|&&x| x).count(), c.successes);
    }
    assert!(r.meta.contains_key("cpu"), "{raw}");
    assert!(
        raw.contains("# - rule: per cell, the exact one-sided paired test"),
        "{raw}"
    );
    assert!(Path::new(&out).join("regress.md").is_file());
    assert!(Path::new(&out).join(RUN_CELLS).is_file());

    // --explain reads the reference and prints the rule and each cell's power; no compute.
    let o = check(&["--explain", "--out", &p("never_explain")]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("Holm's step-down rule over all 3 cells"),
        "{}",
        text(&o)
    );
    assert!(text(&o).contains("reach_target-v0 / SegDiff / 3 demos / seed 0: 4 episodes"));
    assert!(!Path::new(&p("never_explain")).exists());

    // An output directory with results is refused unless asked to reuse or replace it.
    let o = check(&["--out", &out]);
    assert!(!o.status.success());
    assert!(text(&o).contains("already holds results") && text(&o).contains("--reuse"));

    // Checking the same results against their own reference passes, every cell `ok`.
    let o = check(&["--out", &out, "--reuse"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(
        text(&o).contains("3 cells: 0 DROP, 0 MISSING, 0 improved, 3 ok, 0 new"),
        "{}",
        text(&o)
    );
    assert_eq!(text(&o).matches("| same | ok |").count(), 3, "{}", text(&o));
    assert_eq!(
        text(&o).matches("| paired: -0 / +0 |").count(),
        3,
        "{}",
        text(&o)
    );

    // A deliberate regression, evaluated on the trained models of `out`: the injected
    // variant's cells change configuration, the others are re-evaluated and identical.
    let inj_out = p("inject");
    let o = check(&[
        "--out",
        &inj_out,
        "--models-from",
        &out,
        "--inject",
        "SegDiff:mode=rand",
    ]);
    let t = text(&o);
    assert!(t.contains("reused 2 of 2 trained model(s)"), "{t}");
    assert!(!t.contains("] train "), "no training may run: {t}");
    let cells = read_reference(&Path::new(&inj_out).join(RUN_CELLS)).unwrap();
    let again = |label: &str| {
        let (a, b) = (
            r.cells.iter().find(|c| c.id.variant == label).unwrap(),
            cells.cells.iter().find(|c| c.id.variant == label).unwrap(),
        );
        (a.eval_key == b.eval_key, a.outcomes == b.outcomes)
    };
    assert_eq!(again("RAND"), (true, true), "{t}");
    assert_eq!(again("DP (w/o TE)"), (true, true), "{t}");
    assert!(
        !again("SegDiff").0,
        "the injected cell has another key: {t}"
    );
    assert!(t.contains("| changed |"), "{t}");
    // An injected run never becomes a reference; bad injections fail before any compute.
    let o = check(&[
        "--out",
        &p("never2"),
        "--update",
        "--inject",
        "SegDiff:mode=rand",
    ]);
    assert!(text(&o).contains("--update with --inject"), "{}", text(&o));
    let o = check(&["--out", &p("never2"), "--inject", "Nope:mode=rand"]);
    assert!(
        text(&o).contains("`Nope`") && text(&o).contains("SegDiff, RAND, DP (w/o TE)"),
        "{}",
        text(&o)
    );
    let o = check(&["--out", &p("never2"), "--inject", "SegDiff:mode=sideways"]);
    assert!(!o.status.success(), "{}", text(&o));
    let o = check(&["--out", &p("never2"), "--models-from", &p("nothing")]);
    assert!(text(&o).contains("--models-from"), "{}", text(&o));
    assert!(!Path::new(&p("never2")).exists());

    // A reference the run falls far below: every episode of many succeeded there.
    let victim = r
        .cells
        .iter()
        .position(|c| c.successes < c.episodes)
        .expect("the toy models cannot be perfect on every cell");
    let mut high = r.cells.clone();
    high[victim].successes = 1000;
    high[victim].episodes = 1000;
    write_cells(Path::new(&reference), "# sweep: toy\n", &high);
    let o = check(&["--out", &out, "--reuse"]);
    assert!(!o.status.success(), "{}", text(&o));
    let t = text(&o);
    assert!(t.contains("Failing cells:"), "{t}");
    let row = format!(
        "| reach_target-v0 | {} | 3 | 0 | 1000/1000 (100.0%) |",
        high[victim].id.variant
    );
    assert_eq!(
        t.matches(&row).count(),
        2,
        "full table and failing table: {t}"
    );
    assert!(
        t.contains("DROP reach_target-v0 / ") && t.contains("--update"),
        "{t}"
    );

    // A reference cell the sweep does not have fails too; one the reference lacks warns.
    let mut extra = r.cells.clone();
    extra[0].id.variant = "renamed".into();
    write_cells(Path::new(&reference), "# sweep: toy\n", &extra);
    let o = check(&["--out", &out, "--reuse"]);
    assert!(!o.status.success());
    let t = text(&o);
    assert!(
        t.contains("1 MISSING") && t.contains("MISSING reach_target-v0 / renamed"),
        "{t}"
    );
    assert!(
        t.contains("warning: 1 cell(s) are not in the reference"),
        "{t}"
    );

    // Malformed and foreign references fail before running anything.
    let fresh_out = p("never");
    std::fs::write(
        &reference,
        format!(
            "{}\nreach_target-v0,SegDiff,3,0,2,4,0.5\n",
            COLUMNS.join(",")
        ),
    )
    .unwrap();
    let o = check(&["--out", &fresh_out]);
    assert!(!o.status.success());
    assert!(
        text(&o).contains("line 2: 7 fields, expected 10"),
        "{}",
        text(&o)
    );
    write_cells(Path::new(&reference), "# sweep: quick\n", &r.cells);
    let o = check(&["--out", &fresh_out]);
    assert!(text(&o).contains("made for sweep `quick`"), "{}", text(&o));
    assert!(!Path::new(&fresh_out).exists());

    // Two worker processes, from scratch, reproduce the counts (and the eval keys).
    write_cells(Path::new(&reference), "# sweep: toy\n", &r.cells);
    let out2 = p("out2");
    let o = check(&["--out", &out2, "--jobs", "2"]);
    assert!(o.status.success(), "{}", text(&o));
    assert!(text(&o).contains("[worker 1] "), "{}", text(&o));
    assert!(text(&o).contains("3 cells: 0 DROP, 0 MISSING, 0 improved, 3 ok, 0 new"));
    let update2 = check(&["--out", &out2, "--reuse", "--update"]);
    assert!(update2.status.success(), "{}", text(&update2));
    let again = parse_reference(&std::fs::read_to_string(&reference).unwrap(), "ref").unwrap();
    assert_eq!(again.cells, r.cells);
    assert!(again
        .cells
        .iter()
        .all(|c| matches!(c.outcomes, Some(ref o) if o.seed_base == 100_000)));
    // --fresh replaces a sweep directory, but nothing else.
    let not_sweep = p("not_sweep");
    std::fs::create_dir_all(&not_sweep).unwrap();
    std::fs::write(Path::new(&not_sweep).join("keep.txt"), "x").unwrap();
    let o = check(&["--out", &not_sweep, "--fresh"]);
    assert!(
        !o.status.success() && text(&o).contains("refusing to delete"),
        "{}",
        text(&o)
    );
    assert!(Path::new(&not_sweep).join("keep.txt").is_file());
}

//! `segbench regress` end to end on a toy sweep: `--update` writes a reference with its
//! provenance header, a rerun passes, a reference the run falls significantly below fails
//! with a table of what dropped, a reference cell the sweep lacks fails, malformed or foreign
//! references fail before any compute with the line at fault, an existing output directory is
//! refused unless `--reuse` / `--fresh`, and `--jobs 2` workers reproduce the same counts.

use std::path::Path;

use segbench::regress::{parse_reference, read_reference, CellCount, COLUMNS};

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

fn write_cells(path: &Path, header: &str, cells: &[CellCount]) {
    let mut s = format!("{header}{}\n", COLUMNS.join(","));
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
    assert!(Path::new(&out).join("regress.md").is_file());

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
        text(&o).contains("line 2: 7 fields, expected 8"),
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

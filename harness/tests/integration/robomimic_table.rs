//! `scripts/analysis/robomimic_table.py`, the pooled RoboMimic table of issue 16: the
//! committed `table_current.md` / `cells_current.csv` must be exactly what the script
//! writes from the committed `cells.csv` files it names (so a result added without
//! regenerating the table, or a table edited by hand, fails here), and a source file that
//! is missing is refused with its name instead of being skipped.

use std::path::{Path, PathBuf};
use std::process::Command;

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn script(args: &[&str]) -> std::process::Output {
    Command::new("python3")
        .arg(repo().join("scripts/analysis/robomimic_table.py"))
        .args(args)
        .output()
        .expect("python3 runs (CI's setup installs it)")
}

#[test]
fn committed_table_is_what_the_script_writes_from_the_committed_cells() {
    let dir = tempfile::tempdir().unwrap();
    let (md, csv) = (dir.path().join("t.md"), dir.path().join("c.csv"));
    let out = script(&[
        "--out",
        md.to_str().unwrap(),
        "--csv",
        csv.to_str().unwrap(),
    ]);
    assert!(
        out.status.success(),
        "{}",
        String::from_utf8_lossy(&out.stderr)
    );
    let reference = repo().join("results/reference/robomimic");
    for (written, committed) in [(&md, "table_current.md"), (&csv, "cells_current.csv")] {
        let a = std::fs::read_to_string(written).unwrap();
        let b = std::fs::read_to_string(reference.join(committed)).unwrap();
        assert!(
            a == b,
            "results/reference/robomimic/{committed} is not what robomimic_table.py writes; \
             regenerate it (see the script's header)"
        );
    }
    // It also printed the table.
    assert!(String::from_utf8_lossy(&out.stdout).contains("| method | demos |"));
}

#[test]
fn a_missing_source_is_refused_by_name() {
    let dir = tempfile::tempdir().unwrap();
    let reference = repo().join("results/reference/robomimic");
    // A copy of the sources with one of them gone.
    let copy = dir.path().join("robomimic");
    for entry in walk(&reference) {
        let rel = entry.strip_prefix(&reference).unwrap();
        if rel.extension().is_some_and(|e| e == "csv") {
            let to = copy.join(rel);
            std::fs::create_dir_all(to.parent().unwrap()).unwrap();
            std::fs::copy(&entry, &to).unwrap();
        }
    }
    std::fs::remove_file(copy.join("coa_curve/cells.csv")).unwrap();
    let md = dir.path().join("t.md");
    let out = script(&[
        "--ref",
        copy.to_str().unwrap(),
        "--out",
        md.to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("coa_curve/cells.csv") && err.contains("does not exist"),
        "{err}"
    );
    assert!(!md.exists(), "nothing written on a refusal");
}

fn walk(dir: &Path) -> Vec<PathBuf> {
    let mut out = Vec::new();
    for e in std::fs::read_dir(dir).unwrap() {
        let p = e.unwrap().path();
        if p.is_dir() {
            out.extend(walk(&p));
        } else {
            out.push(p);
        }
    }
    out
}

//! `segbench keyposes` end to end on collected demos: PerAct finds the expert's keyposes,
//! AWE's count falls as its budget grows and always ends at the last frame, bad settings fail
//! before the file is read, and `--plot` writes a whole PNG.

use segbench::cmd::collect::collect;
use segbench::cmd::keyposes::{keyposes, plot_demo, KeyposeJob};
use segbench_core::traj::{AweSelection, KeyposeMethod};

fn job(path: &std::path::Path, method: KeyposeMethod, eps: f64) -> KeyposeJob {
    KeyposeJob {
        dataset: path.to_path_buf(),
        method,
        eps,
        selection: AweSelection::Dp,
        max_demos: None,
        plot: None,
        plot_demo: 0,
    }
}

#[test]
fn keyposes_of_collected_demos_by_both_methods() {
    let dir = tempfile::tempdir().unwrap();
    let demos = dir.path().join("lift.hdf5");
    collect("lift_cube", 3, &demos, false).unwrap();

    // PerAct: the expert's two keyposes (grasp, lift) per demo, the last at the last frame.
    let (per, sum) = keyposes(&job(&demos, KeyposeMethod::Peract, 0.02)).unwrap();
    assert_eq!(per.len(), 3);
    assert_eq!(sum.waypoints, 6, "{per:?}");
    for d in &per {
        assert_eq!(*d.keyposes.last().unwrap(), d.frames - 1, "{d:?}");
    }
    // AWE: a feasible budget gives a few waypoints per demo, fewer for a larger budget,
    // always the last frame, never frame 0.
    let mut last = usize::MAX;
    for eps in [0.02, 0.05, 0.2] {
        let (awe, sum) = keyposes(&job(&demos, KeyposeMethod::Awe, eps)).unwrap();
        assert!(sum.waypoints <= last, "eps {eps}: {awe:?}");
        last = sum.waypoints;
        for d in &awe {
            assert_eq!(*d.keyposes.last().unwrap(), d.frames - 1);
            assert!(
                !d.keyposes.contains(&0) && d.keyposes.len() < d.frames / 4,
                "{d:?}"
            );
        }
    }
    // Bad budgets are errors naming the value, before the file is read.
    for eps in [0.0, -1.0, f64::NAN] {
        let missing = dir.path().join("nope.hdf5");
        let e = keyposes(&job(&missing, KeyposeMethod::Awe, eps))
            .unwrap_err()
            .to_string();
        assert!(e.contains("eps") && !e.contains("nope.hdf5"), "{e}");
    }
    // The plot: a PNG at the path, no temporary file left beside it.
    let png = dir.path().join("kp.png");
    plot_demo(&job(&demos, KeyposeMethod::Awe, 0.02), &png).unwrap();
    let bytes = std::fs::read(&png).unwrap();
    assert_eq!(&bytes[1..4], b"PNG");
    let left: Vec<_> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().to_string())
        .filter(|n| n.contains("tmp"))
        .collect();
    assert!(left.is_empty(), "{left:?}");
}

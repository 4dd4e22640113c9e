//! Micro-benchmark of the small-row product (`nets/skinny.rs`), not a test: GFLOP/s of each
//! SIMD build on the paper-size networks' Linear shapes with everything in cache, so that
//! the kernel's own speed is seen apart from the weight streaming of a whole forward pass.
//!
//! `SEGBENCH_SIMD=avx2 cargo run --release -p segbench-policies --example skinny_bench`
//! (and `=avx512`); the level the run used is printed first.

use std::time::Instant;

use segbench_policies::nets::{simd, skinny};

fn main() {
    println!("level {:?} (CPU has {:?})", simd::level(), simd::detected());
    // (rows, out, in): batch-1 DP (10 tokens) and SegDiff (25) through d 256 / FF 1024,
    // CoA's 2-row decoder steps, 50 rows (two 25-token rows).
    for &(rows, n, k) in &[
        (10usize, 1024usize, 256usize),
        (10, 256, 1024),
        (25, 1024, 256),
        (25, 256, 1024),
        (2, 1024, 256),
        (50, 256, 256),
    ] {
        let x: Vec<f32> = (0..rows * k).map(|i| (i % 5) as f32 * 0.1).collect();
        let w: Vec<f32> = (0..n * k).map(|i| (i % 7) as f32 * 0.1).collect();
        let mut out = vec![0f32; rows * n];
        if !skinny::linear_rows(&x, &w, &mut out, rows, n, k) {
            println!("{rows}x{n}x{k}: no SIMD build at this level (gemm runs it)");
            continue;
        }
        let reps = 2000;
        let t = Instant::now();
        for _ in 0..reps {
            skinny::linear_rows(&x, &w, &mut out, rows, n, k);
        }
        let dt = t.elapsed().as_secs_f64() / reps as f64;
        println!(
            "{rows} x {n} x {k}: {:.1} us, {:.1} GFLOP/s",
            dt * 1e6,
            2.0 * (rows * n * k) as f64 / dt / 1e9
        );
    }
}

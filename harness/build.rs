//! Build script of the segbench harness. With the `python` feature the `segbench` binary
//! embeds CPython through segbench-envs, and it must load the libpython pyo3 linked (sysconfig's
//! LIBDIR of `$PYO3_PYTHON`, else `python3`), not whichever libpython the system loader finds
//! first (here Debian's 3.11.2 instead of the 3.11.7 the venv was made from). envs/build.rs
//! records such an rpath for that crate's own tests only, because `rustc-link-arg` never
//! reaches a dependent's binaries; this script does the same for the harness's binary and
//! tests, so `target/release/segbench` runs without `LD_LIBRARY_PATH`.

use std::process::Command;

fn main() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_none() {
        return;
    }
    let python = std::env::var("PYO3_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = Command::new(&python)
        .args([
            "-c",
            "import sysconfig; print(sysconfig.get_config_var('LIBDIR') or '')",
        ])
        .output();
    match out {
        Ok(o) if o.status.success() => {
            let libdir = String::from_utf8_lossy(&o.stdout).trim().to_string();
            if libdir.is_empty() {
                println!("cargo:warning={python} reports no LIBDIR; no rpath set");
            } else {
                println!("cargo:rustc-link-arg=-Wl,-rpath,{libdir}");
            }
        }
        _ => println!("cargo:warning=could not run {python} to find libpython; no rpath set"),
    }
}

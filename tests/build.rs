//! Build script of segbench-tests. With the `python` feature its test binaries embed CPython
//! (through segbench-envs) and must load the libpython pyo3 linked (sysconfig's LIBDIR of
//! `$PYO3_PYTHON`, else `python3`) rather than another one the system loader finds first;
//! `rustc-link-arg` from envs/build.rs or harness/build.rs does not reach this package's
//! binaries, so the rpath is recorded here too (the same logic).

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

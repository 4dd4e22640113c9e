// Shared by the build scripts of segbench-envs, segbench (harness) and segbench-tests through
// `include!`: with the `python` feature, record an rpath to the libpython pyo3 links against
// (sysconfig's LIBDIR of `$PYO3_PYTHON`, else `python3`). Without it a binary that embeds
// CPython may load whichever libpython the system loader finds first at run time (here Debian's
// 3.11.2 instead of the 3.11.7 the venv was made from), whose stdlib and ABI need not match.
// `cargo:rustc-link-arg` reaches only the binaries of the package whose build script prints it,
// so every package that links CPython into its binaries or tests needs its own copy of the line.

/// Prints the cargo directives for the libpython rpath (nothing without the `python` feature).
fn emit_python_rpath() {
    println!("cargo:rerun-if-changed=build.rs");
    println!("cargo:rerun-if-changed=../build-support/pyo3_rpath.rs");
    if std::env::var_os("CARGO_FEATURE_PYTHON").is_none() {
        return;
    }
    // Only where the rpath depends on it: maturin sets PYO3_PYTHON and plain cargo does not,
    // so watching it without the feature reran these build scripts (and rebuilt their
    // crates, ~70 s) at every switch between `make test` and a wheel build.
    println!("cargo:rerun-if-env-changed=PYO3_PYTHON");
    let python = std::env::var("PYO3_PYTHON").unwrap_or_else(|_| "python3".to_string());
    let out = std::process::Command::new(&python)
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

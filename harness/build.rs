//! Build script of the segbench harness: the `segbench` binary embeds CPython (through
//! segbench-envs) with the `python` feature, and must run without `LD_LIBRARY_PATH`. The libpython
//! rpath logic is shared by the three packages that link CPython (build-support/pyo3_rpath.rs says
//! why each needs its own build script).

include!("../build-support/pyo3_rpath.rs");

fn main() {
    emit_python_rpath();
}

//! Build script of segbench-envs: its own tests and examples embed CPython with the `python`
//! feature. The libpython rpath logic is shared by the three packages that link CPython
//! (build-support/pyo3_rpath.rs says why each needs its own build script).

include!("../build-support/pyo3_rpath.rs");

fn main() {
    emit_python_rpath();
}

//! `segbench seal`: checks or records the checksum in a dataset's user block
//! (`segbench_data::seal`). Every reader checks it anyway; this command reports it by hand
//! (`--check`) and, without `--check`, records the digest of a file edited on purpose with
//! another tool (robomimic's `split_train_val.py` adds masks in place), after which readers
//! accept it again.

use std::path::PathBuf;

use segbench_data::seal::{self, SealState};

use crate::error::HarnessError;

/// Checks (`check`) or seals every file in `files`, printing one line each; the first file
/// that fails ends the command with its error.
pub fn run(files: &[PathBuf], check: bool) -> Result<(), HarnessError> {
    for f in files {
        if check {
            match seal::verify(f)? {
                SealState::Verified(sha) => {
                    println!("{}: sealed, SHA-256 {sha} matches", f.display())
                }
                SealState::Unsealed => println!(
                    "{}: no segbench checksum header (a foreign or older file; read unchecked)",
                    f.display()
                ),
            }
        } else {
            let sha = seal::seal(f)?;
            println!("{}: sealed, SHA-256 {sha}", f.display());
        }
    }
    Ok(())
}

//! A SHA-256 seal in every dataset segbench writes, checked before libhdf5 parses the file.
//!
//! The checking child of `crate::contain` keeps a damaged file from taking the process
//! down, but a damaged file that still parses (a flipped bit inside an action array) would
//! train silently on wrong data. So the writer reserves HDF5's user block, the first
//! [`USER_BLOCK`] bytes of the file that the library skips (the superblock then starts at
//! offset 512; h5py, robomimic and `h5dump` read such files unchanged), and after the file
//! is closed writes a plain-text header there: [`MAGIC`], the SHA-256 of every byte after
//! the block, and that byte count. Every reader verifies it before parsing anything; a
//! mismatch is an error naming the file and both digests. Files without the header (written
//! by robomimic, h5py, or segbench before the seal existed) are read as before, through the
//! checking child only. A file edited on purpose by another tool (robomimic's
//! `split_train_val.py` adds masks in place) fails the check until `segbench seal <file>`
//! records its new digest.

use std::fs::{File, OpenOptions};
use std::io::{Read, Seek, SeekFrom, Write};
use std::path::Path;

use sha2::{Digest, Sha256};

use crate::error::DataError;

/// Size of the user block the writer reserves (HDF5 accepts powers of two from 512).
pub const USER_BLOCK: u64 = 512;

/// First bytes of a sealed file's user block (version 1 of the header).
pub const MAGIC: &[u8; 16] = b"segbench-seal-1\n";

/// Up to this many changed bytes of [`MAGIC`] count as a damaged header (an error) rather
/// than a foreign user block.
const MAX_MAGIC_DAMAGE: usize = 4;

/// HDF5's superblock signature: at offset 0 in a file without a user block, at
/// [`USER_BLOCK`] in one with ours.
const HDF5_SIGNATURE: &[u8; 8] = b"\x89HDF\r\n\x1a\n";

/// What the check found.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum SealState {
    /// The header is there and the digest matches; the hex SHA-256.
    Verified(String),
    /// No segbench header (a foreign or older file); nothing was checked.
    Unsealed,
}

/// The user block for `content` (every byte of the file after the block): the magic, the
/// digest and the length, zero-padded to [`USER_BLOCK`] bytes.
pub fn header_for(content: &[u8]) -> [u8; USER_BLOCK as usize] {
    header_from(&hex::encode(Sha256::digest(content)), content.len() as u64)
}

fn header_from(sha: &str, len: u64) -> [u8; USER_BLOCK as usize] {
    let mut block = [0u8; USER_BLOCK as usize];
    let text = format!("sha256 {sha}\nbytes {len}\n");
    block[..MAGIC.len()].copy_from_slice(MAGIC);
    block[MAGIC.len()..MAGIC.len() + text.len()].copy_from_slice(text.as_bytes());
    block
}

/// SHA-256 (hex) and length of everything in `f` from [`USER_BLOCK`] on.
fn digest_after_block(f: &mut File, path: &Path) -> Result<(String, u64), DataError> {
    f.seek(SeekFrom::Start(USER_BLOCK))
        .map_err(DataError::io(path))?;
    let mut h = Sha256::new();
    let mut buf = vec![0u8; 1 << 16];
    let mut len = 0u64;
    loop {
        let n = f.read(&mut buf).map_err(DataError::io(path))?;
        if n == 0 {
            break;
        }
        h.update(&buf[..n]);
        len += n as u64;
    }
    Ok((hex::encode(h.finalize()), len))
}

/// Reads the first `USER_BLOCK` bytes (fewer for a shorter file).
fn read_block(f: &mut File, path: &Path) -> Result<Vec<u8>, DataError> {
    let mut block = Vec::with_capacity(USER_BLOCK as usize);
    f.take(USER_BLOCK)
        .read_to_end(&mut block)
        .map_err(DataError::io(path))?;
    Ok(block)
}

/// Parses a header's digest and length; `None` unless the block is exactly what
/// [`header_for`] writes for them (the zero padding included: every byte is checked).
fn parse_header(block: &[u8]) -> Option<(String, u64)> {
    let text = std::str::from_utf8(&block[MAGIC.len()..]).ok()?;
    let mut lines = text.lines();
    let sha = lines.next()?.strip_prefix("sha256 ")?;
    let len = lines.next()?.strip_prefix("bytes ")?.parse().ok()?;
    let well_formed = sha.len() == 64 && sha.bytes().all(|b| b.is_ascii_hexdigit());
    (well_formed && header_from(sha, len)[..] == *block).then(|| (sha.to_string(), len))
}

/// Checks the seal of `path` before anything parses it: `Unsealed` for a file without our
/// header; an error naming the file when the header is damaged, the length or the digest
/// differs.
pub fn verify(path: &Path) -> Result<SealState, DataError> {
    let Ok(mut f) = File::open(path) else {
        // Missing or unreadable: the reader reports that in its own words.
        return Ok(SealState::Unsealed);
    };
    let block = read_block(&mut f, path)?;
    let fail = |message: String| Err(DataError::dataset(path, message));
    if block.len() < MAGIC.len() {
        return Ok(SealState::Unsealed);
    }
    // A magic with a few bytes changed is our header damaged, not a foreign user block.
    let differing = MAGIC.iter().zip(&block).filter(|(a, b)| a != b).count();
    match differing {
        0 => {}
        1..=MAX_MAGIC_DAMAGE => {
            return fail("the checksum header in its first 512 bytes is damaged".into())
        }
        _ => return Ok(SealState::Unsealed),
    }
    if block.len() < USER_BLOCK as usize {
        return fail(format!(
            "truncated: {} bytes, shorter than its own {USER_BLOCK}-byte checksum header",
            block.len()
        ));
    }
    let Some((want, want_len)) = parse_header(&block) else {
        return fail("the checksum header in its first 512 bytes is damaged".into());
    };
    let (got, got_len) = digest_after_block(&mut f, path)?;
    if got_len != want_len {
        return fail(format!(
            "{got_len} bytes of HDF5 data where its checksum header says {want_len} \
             (truncated or appended to since segbench wrote it)"
        ));
    }
    if got != want {
        return fail(format!(
            "SHA-256 {got} differs from the {want} recorded when segbench wrote it (corrupt; \
             if you edited it on purpose with another tool, `segbench seal {}` records the \
             new digest)",
            path.display()
        ));
    }
    Ok(SealState::Verified(got))
}

/// Writes (or rewrites) the seal of a file that has segbench's user block: the writer calls
/// this on its closed temporary file, `segbench seal` on a file edited by another tool.
/// Returns the new digest. A file without a user block (HDF5's signature at offset 0) cannot
/// be sealed: an error naming it.
pub fn seal(path: &Path) -> Result<String, DataError> {
    let mut f = OpenOptions::new()
        .read(true)
        .write(true)
        .open(path)
        .map_err(DataError::io(path))?;
    let block = read_block(&mut f, path)?;
    let mut sig = [0u8; 8];
    f.seek(SeekFrom::Start(USER_BLOCK))
        .and_then(|_| f.read_exact(&mut sig))
        .map_err(|_| DataError::dataset(path, "shorter than a user block and a superblock"))?;
    let ours = block.iter().all(|&b| b == 0) || block.starts_with(MAGIC);
    if !ours || &sig != HDF5_SIGNATURE {
        return Err(DataError::dataset(
            path,
            format!(
                "has no {USER_BLOCK}-byte user block for a checksum (not written by segbench's \
                 writer); rewrite it with `segbench import` to get a sealed copy"
            ),
        ));
    }
    let (sha, len) = digest_after_block(&mut f, path)?;
    f.seek(SeekFrom::Start(0))
        .and_then(|_| f.write_all(&header_from(&sha, len)))
        .and_then(|_| f.sync_all())
        .map_err(DataError::io(path))?;
    Ok(sha)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sealed_file(dir: &Path, content: &[u8]) -> std::path::PathBuf {
        let path = dir.join("f.hdf5");
        let mut bytes = vec![0u8; USER_BLOCK as usize];
        bytes.extend_from_slice(content);
        std::fs::write(&path, &bytes).unwrap();
        seal(&path).unwrap();
        path
    }

    #[test]
    fn a_sealed_file_verifies_and_any_change_after_the_block_is_caught() {
        let dir = tempfile::tempdir().unwrap();
        let mut content = HDF5_SIGNATURE.to_vec();
        content.extend((0..5000u32).map(|i| (i * 7) as u8));
        let path = sealed_file(dir.path(), &content);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(&bytes[..USER_BLOCK as usize], &header_for(&content)[..]);
        let sha = hex::encode(Sha256::digest(&content));
        assert_eq!(verify(&path).unwrap(), SealState::Verified(sha));
        for (at, what) in [
            (600, "differs"),
            (5000, "differs"),
            (20, "damaged"),
            (3, "damaged"),
            (400, "damaged"),
        ] {
            let mut m = bytes.clone();
            m[at] ^= 0x10;
            std::fs::write(&path, &m).unwrap();
            let e = verify(&path).unwrap_err().to_string();
            assert!(e.contains("f.hdf5") && e.contains(what), "{at}: {e}");
        }
        std::fs::write(&path, &bytes[..4000]).unwrap();
        let e = verify(&path).unwrap_err().to_string();
        assert!(e.contains("truncated"), "{e}");
        std::fs::write(&path, &bytes[..300]).unwrap();
        assert!(verify(&path).unwrap_err().to_string().contains("shorter"));
    }

    #[test]
    fn files_without_the_header_are_unsealed_and_cannot_be_sealed_without_a_user_block() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("foreign.hdf5");
        let mut bytes = HDF5_SIGNATURE.to_vec();
        bytes.resize(2048, 1);
        std::fs::write(&path, &bytes).unwrap();
        assert_eq!(verify(&path).unwrap(), SealState::Unsealed);
        let e = seal(&path).unwrap_err().to_string();
        assert!(
            e.contains("foreign.hdf5") && e.contains("user block"),
            "{e}"
        );
        assert_eq!(std::fs::read(&path).unwrap(), bytes, "refused seal wrote");
        assert_eq!(
            verify(&dir.path().join("missing.hdf5")).unwrap(),
            SealState::Unsealed
        );
    }
}

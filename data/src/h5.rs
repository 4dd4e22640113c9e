//! The one HDF5 layer of the crate: opening a robomimic-layout file, listing its demos,
//! string / JSON attributes, masks, observation groups, and the writer's dataset and
//! attribute primitives.
//!
//! The readers here return bare messages (no path): the dataset reader wraps them in
//! [`DataError::Dataset`](crate::DataError::Dataset), the robomimic importer in
//! [`DataError::Import`](crate::DataError::Import), each naming the file.

use std::collections::BTreeMap;
use std::path::Path;

use hdf5::types::{FixedAscii, FixedUnicode, TypeDescriptor, VarLenAscii, VarLenUnicode};
use segbench_core::ObsLayout;
use serde::de::DeserializeOwned;

/// Longest demo name the writer accepts (mask strings are stored at fixed width).
pub(crate) const MAX_NAME_LEN: usize = 64;

/// A result whose error is a message about the file being read.
pub(crate) type Msg<T> = Result<T, String>;

/// An HDF5 result, its error prefixed with `what` was being done.
pub(crate) fn h5<T>(what: &str, r: hdf5::Result<T>) -> Msg<T> {
    r.map_err(|e| format!("{what}: {e}"))
}

/// Opens an HDF5 file for reading without HDF5's file lock. Our files are published by an
/// atomic rename after they are closed, so no reader ever sees one being written and the lock
/// protects nothing; and it fails spuriously ("unable to lock file, errno = 11") when another
/// thread spawns a child process while a file is open, since libhdf5 does not open files
/// close-on-exec and the child's inherited descriptor keeps holding the lock.
pub(crate) fn open_unlocked(path: &Path) -> hdf5::Result<hdf5::File> {
    hdf5::File::with_options()
        .with_fapl(|p| p.file_locking(false))
        .open(path)
}

/// Creates (truncates) an HDF5 file without HDF5's file lock (see [`open_unlocked`]), with
/// the user block the checksum goes into (`crate::seal`); the caller writes a temporary name
/// unique to its process and renames it when done.
pub(crate) fn create_unlocked(path: &Path) -> hdf5::Result<hdf5::File> {
    hdf5::File::with_options()
        .with_fapl(|p| p.file_locking(false))
        .with_fcpl(|p| p.userblock(crate::seal::USER_BLOCK))
        .create(path)
}

/// Opens `path` as a robomimic-layout file: an existing, regular, readable HDF5 file with a
/// `data` group. Returns the file and that group.
pub(crate) fn open_data(path: &Path) -> Msg<(hdf5::File, hdf5::Group)> {
    match std::fs::metadata(path) {
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            return Err("file does not exist".into())
        }
        Err(e) => return Err(format!("cannot stat file: {e}")),
        Ok(m) if !m.is_file() => return Err("not a regular file".into()),
        Ok(_) => {}
    }
    let file = open_unlocked(path).map_err(|e| format!("not a readable HDF5 file ({e})"))?;
    if !file.link_exists("data") {
        let members = file.member_names().unwrap_or_default();
        return Err(format!(
            "no `data` group, so not a robomimic-layout dataset (top-level members: [{}])",
            members.join(", ")
        ));
    }
    let data = h5("opening group `data`", file.group("data"))?;
    Ok((file, data))
}

/// `N` of a `demo_<N>` name.
pub(crate) fn demo_index(name: &str) -> Option<u64> {
    let digits = name.strip_prefix("demo_")?;
    if digits.is_empty() || !digits.bytes().all(|b| b.is_ascii_digit()) {
        return None;
    }
    digits.parse().ok()
}

/// The members of `data`, all of which must be `demo_<N>`, in numeric order (`demo_2`
/// before `demo_10`).
pub(crate) fn demo_names(data: &hdf5::Group) -> Msg<Vec<String>> {
    let mut names = Vec::new();
    for name in h5("listing `data`", data.member_names())? {
        match demo_index(&name) {
            Some(i) => names.push((i, name)),
            None => {
                return Err(format!(
                    "unexpected member `data/{name}` (expected groups named demo_<N>)"
                ))
            }
        }
    }
    names.sort();
    Ok(names.into_iter().map(|(_, n)| n).collect())
}

/// The JSON string attribute `name` of group `data` parsed as `T`, or `None` when there is
/// none; `expected` says what it should have been ("valid JSON", "a layout").
pub(crate) fn read_json_attr<T: DeserializeOwned>(
    data: &hdf5::Group,
    name: &str,
    expected: &str,
) -> Msg<Option<T>> {
    read_string_attr(data, name)
        .map_err(|e| format!("`data` attribute `{name}`: {e}"))?
        .map(|s| {
            serde_json::from_str(&s)
                .map_err(|e| format!("`data` attribute `{name}` is not {expected}: {e}"))
        })
        .transpose()
}

/// The `mask/<key>` lists of demo names (robomimic filter keys such as `train`, `valid`);
/// empty when the file has no `mask` group.
pub(crate) fn read_masks(file: &hdf5::File) -> Msg<BTreeMap<String, Vec<String>>> {
    let mut masks = BTreeMap::new();
    if file.link_exists("mask") {
        let mg = h5("opening group `mask`", file.group("mask"))?;
        for key in h5("listing `mask`", mg.member_names())? {
            let ds = h5(&format!("opening `mask/{key}`"), mg.dataset(&key))?;
            let v = read_strings(&ds).map_err(|e| format!("`mask/{key}`: {e}"))?;
            masks.insert(key, v);
        }
    }
    Ok(masks)
}

/// All strings of a dataset or attribute, whatever HDF5 string type h5py/numpy chose
/// (variable-length UTF-8 or ASCII, fixed-length up to 1024 bytes).
pub(crate) fn read_strings(c: &hdf5::Container) -> Msg<Vec<String>> {
    let desc = c
        .dtype()
        .and_then(|t| t.to_descriptor())
        .map_err(|e| e.to_string())?;
    const W: usize = 1024;
    let out = match desc {
        TypeDescriptor::VarLenUnicode => c
            .read_raw::<VarLenUnicode>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::VarLenAscii => c
            .read_raw::<VarLenAscii>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::FixedAscii(n) if n <= W => c
            .read_raw::<FixedAscii<W>>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        TypeDescriptor::FixedUnicode(n) if n <= W => c
            .read_raw::<FixedUnicode<W>>()
            .map(|v| v.iter().map(|s| s.as_str().to_string()).collect()),
        other => return Err(format!("expected strings, found {other}")),
    };
    out.map_err(|e| e.to_string())
}

/// The scalar string attribute `name` of `loc`, or `None` when there is none.
pub(crate) fn read_string_attr(loc: &hdf5::Location, name: &str) -> Msg<Option<String>> {
    let names = loc.attr_names().map_err(|e| e.to_string())?;
    if !names.iter().any(|n| n == name) {
        return Ok(None);
    }
    let attr = loc.attr(name).map_err(|e| e.to_string())?;
    let mut v = read_strings(&attr)?;
    if v.len() != 1 {
        return Err(format!("expected one string, found {}", v.len()));
    }
    Ok(v.pop())
}

/// A dataset's shape as (rows, width): `(T,)` is width 1, `(T, w)` width `w`, other ranks
/// `None`.
pub(crate) fn rows_width(shape: &[usize]) -> Option<(usize, usize)> {
    match shape {
        [t] => Some((*t, 1)),
        [t, w] => Some((*t, *w)),
        _ => None,
    }
}

/// The layout's fields from observation group `g` (path `at`, for messages) as `t` flat rows
/// in layout order, converted by HDF5 to `T` from whatever float type is stored. Every field
/// must be a `(t,)` or `(t, len)` dataset.
pub(crate) fn read_obs_rows<T: hdf5::H5Type + Copy + Default>(
    g: &hdf5::Group,
    at: &str,
    layout: &ObsLayout,
    t: usize,
) -> Msg<Vec<Vec<T>>> {
    // Every field's shape is checked against the layout before the rows are allocated, so
    // a layout that disagrees with the file cannot size an allocation.
    let mut datasets = Vec::with_capacity(layout.fields.len());
    for f in &layout.fields {
        let here = format!("{at}/{}", f.name);
        if !g.link_exists(&f.name) {
            return Err(format!(
                "`{here}` is missing (the layout has field `{}`)",
                f.name
            ));
        }
        let ds = h5(&format!("opening `{here}`"), g.dataset(&f.name))?;
        let shape = ds.shape();
        match rows_width(&shape) {
            Some((n, w)) if n == t && w == f.len => {}
            _ => {
                return Err(format!(
                    "`{here}` has shape {shape:?}, expected [{t}, {}] ({t} steps, field width {})",
                    f.len, f.len
                ))
            }
        }
        datasets.push((f, here, ds));
    }
    let mut rows = vec![vec![T::default(); layout.dim()]; t];
    for (f, here, ds) in datasets {
        let flat = h5(&format!("reading `{here}`"), ds.read_raw::<T>())?;
        if f.len > 0 {
            for (row, chunk) in rows.iter_mut().zip(flat.chunks_exact(f.len)) {
                row[f.start..f.start + f.len].copy_from_slice(chunk);
            }
        }
    }
    Ok(rows)
}

// ---------------------------------------------------------------------------------------
// writing

/// A `(rows, cols)` dataset `name` of `g` holding `flat` (row-major).
pub(crate) fn write_2d<T: hdf5::H5Type>(
    g: &hdf5::Group,
    name: &str,
    flat: &[T],
    rows: usize,
    cols: usize,
) -> hdf5::Result<()> {
    let ds = g.new_dataset::<T>().shape((rows, cols)).create(name)?;
    if !flat.is_empty() {
        ds.write_raw(flat)?;
    }
    Ok(())
}

/// A `(len,)` dataset `name` of `g` holding `v`.
pub(crate) fn write_1d<T: hdf5::H5Type>(g: &hdf5::Group, name: &str, v: &[T]) -> hdf5::Result<()> {
    let ds = g.new_dataset::<T>().shape(v.len()).create(name)?;
    if !v.is_empty() {
        ds.write_raw(v)?;
    }
    Ok(())
}

/// A scalar int64 attribute.
pub(crate) fn write_i64_attr(loc: &hdf5::Location, name: &str, v: i64) -> hdf5::Result<()> {
    loc.new_attr::<i64>()
        .shape(())
        .create(name)?
        .write_scalar(&v)
}

/// A scalar variable-length UTF-8 string attribute, as h5py writes a Python `str`.
pub(crate) fn write_string_attr(loc: &hdf5::Location, name: &str, s: &str) -> Msg<()> {
    let v: VarLenUnicode = s
        .parse()
        .map_err(|e| format!("string not storable in HDF5: {e}"))?;
    loc.new_attr::<VarLenUnicode>()
        .shape(())
        .create(name)
        .and_then(|a| a.write_scalar(&v))
        .map_err(|e| e.to_string())
}

/// Fixed-length ASCII strings sized to the longest (numpy `dtype='S'`, as robomimic writes
/// masks).
pub(crate) fn write_strings(g: &hdf5::Group, name: &str, items: &[String]) -> hdf5::Result<()> {
    let width = items.iter().map(String::len).max().unwrap_or(0).max(1);
    if width > MAX_NAME_LEN {
        return Err(format!("mask entry longer than {MAX_NAME_LEN} bytes").into());
    }
    let buf = items
        .iter()
        .map(|s| FixedAscii::<MAX_NAME_LEN>::from_ascii(s.as_bytes()))
        .collect::<Result<Vec<_>, _>>()
        .map_err(|e| hdf5::Error::from(format!("mask entry is not ASCII: {e}")))?;
    let ds = g
        .new_dataset_builder()
        .empty_as(TypeDescriptor::FixedAscii(width))
        .shape(items.len())
        .create(name)?;
    if !buf.is_empty() {
        ds.write_raw(&buf[..])?;
    }
    Ok(())
}

//! Observations: a flat state vector plus a layout that names its slices.
//!
//! Policies find proprioception (`eef_pos`, `eef_quat`, `gripper`) and task state
//! (`object`, ...) by name, without knowing which task produced them. Image observations
//! are a later extension (`images.<camera>` fields), not a different type.

use serde::{Deserialize, Serialize};

use crate::error::CoreError;

/// Most scalars an observation may hold (low-dimensional state only; a layout read from a
/// file that claims more is rejected before anything is allocated from it).
pub const MAX_OBS_DIM: usize = 1 << 16;

/// One named slice of the flat state vector.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub struct ObsField {
    /// Field name, e.g. `eef_pos`.
    pub name: String,
    /// Offset of the first element in the flat vector.
    pub start: usize,
    /// Number of elements.
    pub len: usize,
}

/// Ordered list of named slices covering the flat observation vector.
#[derive(Debug, Clone, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct ObsLayout {
    /// Fields in storage order; contiguous and non-overlapping.
    pub fields: Vec<ObsField>,
}

impl ObsLayout {
    /// Builds a contiguous layout from `(name, len)` pairs.
    pub fn from_sizes(sizes: &[(&str, usize)]) -> Self {
        let mut start = 0;
        let fields = sizes
            .iter()
            .map(|&(name, len)| {
                let f = ObsField {
                    name: name.to_string(),
                    start,
                    len,
                };
                start += len;
                f
            })
            .collect();
        ObsLayout { fields }
    }

    /// Checks what a layout read from a file could get wrong before anything is sized from
    /// it: every field starts where the previous one ended (from 0, so no gaps and no
    /// overlaps), no offset overflows, names are unique, and the width is at most
    /// [`MAX_OBS_DIM`].
    pub fn validate(&self) -> Result<(), CoreError> {
        let bad = |value: String| CoreError::Invalid {
            what: "observation layout".into(),
            value,
            accepted: format!(
                "contiguous fields from offset 0 (each starting where the previous ends), \
                 unique names, at most {MAX_OBS_DIM} values in all"
            ),
        };
        let mut end = 0usize;
        for (i, f) in self.fields.iter().enumerate() {
            if f.start != end {
                return Err(bad(format!(
                    "field `{}` starts at {} but the fields before it end at {end}",
                    f.name, f.start
                )));
            }
            end = f
                .start
                .checked_add(f.len)
                .filter(|&e| e <= MAX_OBS_DIM)
                .ok_or_else(|| {
                    bad(format!(
                        "field `{}` ({} values from {}) runs past {MAX_OBS_DIM} values",
                        f.name, f.len, f.start
                    ))
                })?;
            if self.fields[..i].iter().any(|g| g.name == f.name) {
                return Err(bad(format!("field `{}` appears twice", f.name)));
            }
        }
        Ok(())
    }

    /// Total number of scalars.
    pub fn dim(&self) -> usize {
        self.fields
            .iter()
            .map(|f| f.start + f.len)
            .max()
            .unwrap_or(0)
    }

    /// Looks a field up by name.
    pub fn field(&self, name: &str) -> Result<&ObsField, CoreError> {
        self.fields
            .iter()
            .find(|f| f.name == name)
            .ok_or_else(|| CoreError::UnknownObsField {
                name: name.to_string(),
                known: self.fields.iter().map(|f| f.name.clone()).collect(),
            })
    }
}

/// A flat observation vector; interpret it with the env's [`ObsLayout`].
#[derive(Debug, Clone, PartialEq, Default, Serialize, Deserialize)]
pub struct Observation {
    /// All low-dimensional state, concatenated in layout order.
    pub state: Vec<f32>,
}

impl Observation {
    /// Wraps a flat vector.
    pub fn new(state: Vec<f32>) -> Self {
        Observation { state }
    }

    /// The slice named `name` under `layout`.
    pub fn get<'a>(&'a self, layout: &ObsLayout, name: &str) -> Result<&'a [f32], CoreError> {
        let f = layout.field(name)?;
        self.state
            .get(f.start..f.start + f.len)
            .ok_or(CoreError::ObsTooShort {
                field: f.name.clone(),
                needed: f.start + f.len,
                got: self.state.len(),
            })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_from_files_are_validated() {
        assert!(ObsLayout::from_sizes(&[("a", 3), ("b", 1)])
            .validate()
            .is_ok());
        assert!(ObsLayout::default().validate().is_ok());
        let f = |name: &str, start, len| ObsField {
            name: name.into(),
            start,
            len,
        };
        let cases = [
            (
                vec![f("a", 0, 3), f("b", 2, 2)],
                "starts at 2 but the fields before it end at 3",
            ),
            (vec![f("a", 1, 3)], "starts at 1"),
            (vec![f("a", 0, usize::MAX)], "runs past 65536"),
            (vec![f("a", 0, 70_000)], "runs past 65536"),
            (vec![f("a", 0, 1), f("a", 1, 1)], "appears twice"),
        ];
        for (fields, want) in cases {
            let e = ObsLayout { fields }.validate().unwrap_err().to_string();
            assert!(e.contains(want) && e.contains("contiguous fields"), "{e}");
        }
    }

    #[test]
    fn layout_lookup() {
        let l = ObsLayout::from_sizes(&[("eef_pos", 3), ("gripper", 1), ("object", 7)]);
        assert_eq!(l.dim(), 11);
        let o = Observation::new((0..11).map(|i| i as f32).collect());
        assert_eq!(o.get(&l, "gripper").unwrap(), &[3.0]);
        assert_eq!(o.get(&l, "object").unwrap().len(), 7);
        let err = o.get(&l, "nope").unwrap_err().to_string();
        assert!(err.contains("nope") && err.contains("eef_pos"), "{err}");
    }
}

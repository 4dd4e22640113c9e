//! Observation tokens for transformer policies over low-dimensional state: one token per
//! named field of the task's [`ObsLayout`] (`eef_pos`, `gripper`, `target_pos`, ...), so
//! each field gets its own input projection, the way image policies get one token per
//! feature-map cell. Values the layout does not cover become contiguous `rest<start>`
//! tokens, and overlapping fields keep the first one, so every value feeds exactly one
//! token. The split is fixed at training time and stored with the checkpoint.

use serde::{Deserialize, Serialize};

use segbench_core::ObsLayout;

use crate::common::error::{EngineError, Result};

/// One observation token: the field's name and its `start .. start + len` slice.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FieldToken {
    /// Field name (`rest<start>` for values outside every field).
    pub name: String,
    /// First value of the slice.
    pub start: usize,
    /// Values in the slice.
    pub len: usize,
}

/// The tokens of an `obs_dim`-wide observation under `layout`, in storage order.
pub fn field_tokens(layout: &ObsLayout, obs_dim: usize) -> Result<Vec<FieldToken>> {
    if obs_dim == 0 {
        return Err(EngineError::invalid(
            "observation width",
            0,
            "1 or more values",
        ));
    }
    let mut fields: Vec<&segbench_core::ObsField> = layout
        .fields
        .iter()
        .filter(|f| f.len > 0 && f.start + f.len <= obs_dim)
        .collect();
    fields.sort_by_key(|f| f.start);
    let mut owner = vec![false; obs_dim];
    let mut tokens = Vec::new();
    for f in fields {
        let span = f.start..f.start + f.len;
        if owner[span.clone()].iter().any(|&o| o) {
            continue;
        }
        owner[span].iter_mut().for_each(|o| *o = true);
        tokens.push(FieldToken {
            name: f.name.clone(),
            start: f.start,
            len: f.len,
        });
    }
    let mut i = 0;
    while i < obs_dim {
        if owner[i] {
            i += 1;
            continue;
        }
        let start = i;
        while i < obs_dim && !owner[i] {
            i += 1;
        }
        tokens.push(FieldToken {
            name: format!("rest{start}"),
            start,
            len: i - start,
        });
    }
    tokens.sort_by_key(|t| t.start);
    Ok(tokens)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_token_per_field_and_rest_runs() {
        let l = ObsLayout::from_sizes(&[("eef_pos", 3), ("gripper", 1), ("target", 3)]);
        let t = field_tokens(&l, 9).unwrap();
        let names: Vec<&str> = t.iter().map(|x| x.name.as_str()).collect();
        assert_eq!(names, ["eef_pos", "gripper", "target", "rest7"]);
        assert_eq!((t[3].start, t[3].len), (7, 2));
        // A field past the observation's end is dropped; its values become `rest`.
        let t = field_tokens(&l, 5).unwrap();
        assert_eq!(t.last().unwrap().name, "rest4");
        let bare = field_tokens(&ObsLayout::default(), 4).unwrap();
        assert_eq!(
            bare,
            [FieldToken {
                name: "rest0".into(),
                start: 0,
                len: 4
            }]
        );
        assert!(field_tokens(&l, 0).is_err());
    }
}

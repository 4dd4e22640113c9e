//! The byte encoding a checking child (`crate::contain`) hands its parse result to the
//! parent in, so the parent never runs libhdf5 on a file it has not seen parsed safely.
//!
//! Memory corruption inside libhdf5 does not always crash the process that suffers it: a
//! child can finish "cleanly" with a damaged heap (glibc's "corrupted size vs. prev_size"
//! abort once hit the parent that parsed the same bytes again). So the child parses once and
//! sends the finished value: floats as their exact bits, so the parent gets bit for bit what
//! an in-process read gives. Decoding is bounded by the bytes received (a length prefix
//! larger than what is left fails instead of allocating), and anything malformed is `None`.

use std::collections::BTreeMap;
use std::path::PathBuf;

use segbench_core::{Action, Observation, ACTION_DIM};

use crate::dataset::{Dataset, Demo};
use crate::error::DataError;
use crate::robomimic::{DatasetFormat, ImportReport};

/// A value a checking child can send.
pub(crate) trait Transfer: Sized {
    fn put(&self, w: &mut Vec<u8>);
    fn take(r: &mut Reader<'_>) -> Option<Self>;
}

/// A cursor over received bytes.
pub(crate) struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn bytes(&mut self, n: usize) -> Option<&'a [u8]> {
        if n > self.0.len() {
            return None;
        }
        let (head, tail) = self.0.split_at(n);
        self.0 = tail;
        Some(head)
    }
    fn u64(&mut self) -> Option<u64> {
        Some(u64::from_le_bytes(self.bytes(8)?.try_into().ok()?))
    }
    /// A count of items at least `min_size` bytes each, checked against what is left.
    fn count(&mut self, min_size: usize) -> Option<usize> {
        let n = usize::try_from(self.u64()?).ok()?;
        (n.checked_mul(min_size.max(1))? <= self.0.len()).then_some(n)
    }
}

fn put_u64(w: &mut Vec<u8>, v: u64) {
    w.extend_from_slice(&v.to_le_bytes());
}

impl Transfer for String {
    fn put(&self, w: &mut Vec<u8>) {
        put_u64(w, self.len() as u64);
        w.extend_from_slice(self.as_bytes());
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        let n = r.count(1)?;
        String::from_utf8(r.bytes(n)?.to_vec()).ok()
    }
}

impl Transfer for bool {
    fn put(&self, w: &mut Vec<u8>) {
        w.push(u8::from(*self));
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        match r.bytes(1)?[0] {
            0 => Some(false),
            1 => Some(true),
            _ => None,
        }
    }
}

impl Transfer for f32 {
    fn put(&self, w: &mut Vec<u8>) {
        w.extend_from_slice(&self.to_bits().to_le_bytes());
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(f32::from_bits(u32::from_le_bytes(
            r.bytes(4)?.try_into().ok()?,
        )))
    }
}

impl Transfer for f64 {
    fn put(&self, w: &mut Vec<u8>) {
        put_u64(w, self.to_bits());
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(f64::from_bits(r.u64()?))
    }
}

impl<T: Transfer> Transfer for Vec<T> {
    fn put(&self, w: &mut Vec<u8>) {
        put_u64(w, self.len() as u64);
        self.iter().for_each(|x| x.put(w));
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        let n = r.count(1)?;
        (0..n).map(|_| T::take(r)).collect()
    }
}

impl<T: Transfer> Transfer for Option<T> {
    fn put(&self, w: &mut Vec<u8>) {
        self.is_some().put(w);
        if let Some(x) = self {
            x.put(w);
        }
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(if bool::take(r)? {
            Some(T::take(r)?)
        } else {
            None
        })
    }
}

impl<A: Transfer, B: Transfer> Transfer for (A, B) {
    fn put(&self, w: &mut Vec<u8>) {
        self.0.put(w);
        self.1.put(w);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some((A::take(r)?, B::take(r)?))
    }
}

/// A serde type sent as its JSON text (small values without float-exactness needs: layouts,
/// `env_args`, reports).
fn put_json<T: serde::Serialize>(w: &mut Vec<u8>, v: &T) {
    serde_json::to_string(v).unwrap_or_default().put(w);
}

fn take_json<T: serde::de::DeserializeOwned>(r: &mut Reader<'_>) -> Option<T> {
    serde_json::from_str(&String::take(r)?).ok()
}

impl Transfer for Observation {
    fn put(&self, w: &mut Vec<u8>) {
        self.state.put(w);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(Observation {
            state: Vec::take(r)?,
        })
    }
}

impl Transfer for Action {
    fn put(&self, w: &mut Vec<u8>) {
        self.0.iter().for_each(|v| v.put(w));
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        let mut a = [0f32; ACTION_DIM];
        for v in &mut a {
            *v = f32::take(r)?;
        }
        Some(Action(a))
    }
}

impl Transfer for Demo {
    fn put(&self, w: &mut Vec<u8>) {
        self.obs.put(w);
        self.next_obs.put(w);
        self.actions.put(w);
        self.rewards.put(w);
        self.dones.put(w);
        self.states.put(w);
        self.model_file.put(w);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(Demo {
            obs: Vec::take(r)?,
            next_obs: Vec::take(r)?,
            actions: Vec::take(r)?,
            rewards: Vec::take(r)?,
            dones: Vec::take(r)?,
            states: Vec::take(r)?,
            model_file: <Option<String> as Transfer>::take(r)?,
        })
    }
}

impl Transfer for Dataset {
    fn put(&self, w: &mut Vec<u8>) {
        self.path.to_string_lossy().into_owned().put(w);
        put_json(w, &self.env_args);
        put_json(w, &self.layout);
        self.layout_inferred.put(w);
        self.demo_names.put(w);
        self.demos.put(w);
        let masks: Vec<(String, Vec<String>)> = self.masks.clone().into_iter().collect();
        masks.put(w);
        self.skipped_obs_keys.put(w);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        Some(Dataset {
            path: PathBuf::from(String::take(r)?),
            env_args: take_json(r)?,
            layout: take_json(r)?,
            layout_inferred: bool::take(r)?,
            demo_names: Vec::take(r)?,
            demos: Vec::take(r)?,
            masks: Vec::<(String, Vec<String>)>::take(r)?
                .into_iter()
                .collect::<BTreeMap<_, _>>(),
            skipped_obs_keys: Vec::take(r)?,
        })
    }
}

impl Transfer for ImportReport {
    fn put(&self, w: &mut Vec<u8>) {
        put_json(w, self);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        take_json(r)
    }
}

impl Transfer for DatasetFormat {
    fn put(&self, w: &mut Vec<u8>) {
        put_json(w, self);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        take_json(r)
    }
}

/// A reader's error, sent as its variant and text fields: an I/O error keeps its path and
/// message (as an `Other`-kind error); a core error other than `Invalid` arrives as a
/// `Trajectory` error with its message.
impl Transfer for DataError {
    fn put(&self, w: &mut Vec<u8>) {
        let fields: (u8, Vec<String>) = match self {
            DataError::Dataset { path, message } => (0, vec![path.clone(), message.clone()]),
            DataError::Import { path, message } => (1, vec![path.clone(), message.clone()]),
            DataError::UnknownEnvName { env_name, accepted } => {
                (2, vec![env_name.clone(), accepted.clone()])
            }
            DataError::Invalid {
                what,
                value,
                accepted,
            } => (3, vec![what.clone(), value.clone(), accepted.clone()]),
            DataError::Io { path, source } => (4, vec![path.clone(), source.to_string()]),
            DataError::Core(segbench_core::CoreError::Invalid {
                what,
                value,
                accepted,
            }) => (5, vec![what.clone(), value.clone(), accepted.clone()]),
            DataError::Core(segbench_core::CoreError::Trajectory(m)) => (6, vec![m.clone()]),
            DataError::Core(other) => (6, vec![other.to_string()]),
        };
        w.push(fields.0);
        fields.1.put(w);
    }
    fn take(r: &mut Reader<'_>) -> Option<Self> {
        let tag = r.bytes(1)?[0];
        let mut f = Vec::<String>::take(r)?.into_iter();
        let mut next = || f.next();
        Some(match tag {
            0 => DataError::Dataset {
                path: next()?,
                message: next()?,
            },
            1 => DataError::Import {
                path: next()?,
                message: next()?,
            },
            2 => DataError::UnknownEnvName {
                env_name: next()?,
                accepted: next()?,
            },
            3 => DataError::Invalid {
                what: next()?,
                value: next()?,
                accepted: next()?,
            },
            4 => DataError::Io {
                path: next()?,
                source: std::io::Error::other(next()?),
            },
            5 => DataError::Core(segbench_core::CoreError::Invalid {
                what: next()?,
                value: next()?,
                accepted: next()?,
            }),
            6 => DataError::Core(segbench_core::CoreError::Trajectory(next()?)),
            _ => return None,
        })
    }
}

/// Encodes a parse result.
pub(crate) fn encode<T: Transfer>(result: &Result<T, DataError>) -> Vec<u8> {
    let mut w = Vec::new();
    match result {
        Ok(v) => {
            w.push(0);
            v.put(&mut w);
        }
        Err(e) => {
            w.push(1);
            e.put(&mut w);
        }
    }
    w
}

/// Decodes what [`encode`] wrote; `None` for anything else (bytes left over included).
pub(crate) fn decode<T: Transfer>(bytes: &[u8]) -> Option<Result<T, DataError>> {
    let mut r = Reader(bytes);
    let out = match r.bytes(1)?[0] {
        0 => Ok(T::take(&mut r)?),
        1 => Err(DataError::take(&mut r)?),
        _ => return None,
    };
    r.0.is_empty().then_some(out)
}

#[cfg(test)]
mod tests {
    use super::*;
    use segbench_core::ObsLayout;

    #[test]
    fn values_and_errors_cross_bit_for_bit_and_damaged_bytes_do_not_decode() {
        let demo = Demo {
            obs: vec![Observation {
                state: vec![f32::NAN, -0.0, 1e-42, 3.25],
            }],
            next_obs: vec![Observation {
                state: vec![1.0; 4],
            }],
            actions: vec![Action([0.1; ACTION_DIM])],
            rewards: vec![f32::INFINITY],
            dones: vec![true],
            states: vec![vec![std::f64::consts::PI, f64::MIN_POSITIVE]],
            model_file: Some("<mujoco/>".into()),
        };
        let ds = Dataset {
            path: "/tmp/x.hdf5".into(),
            env_args: serde_json::json!({"env_name": "Lift", "env_kwargs": {"control_freq": 20}}),
            layout: ObsLayout::default(),
            layout_inferred: true,
            demo_names: vec!["demo_0".into()],
            demos: vec![demo],
            masks: BTreeMap::from([("train".to_string(), vec!["demo_0".to_string()])]),
            skipped_obs_keys: vec!["agentview_image".into()],
        };
        let bytes = encode::<Dataset>(&Ok(ds.clone()));
        let back = decode::<Dataset>(&bytes).unwrap().unwrap();
        let bits = |d: &Dataset| -> Vec<u32> {
            d.demos[0].obs[0]
                .state
                .iter()
                .map(|v| v.to_bits())
                .collect()
        };
        assert_eq!(bits(&back), bits(&ds));
        assert_eq!(back.demos[0].states, ds.demos[0].states);
        assert_eq!(
            (back.env_args.clone(), back.masks.clone()),
            (ds.env_args.clone(), ds.masks.clone())
        );
        for cut in [0, 1, bytes.len() / 2, bytes.len() - 1] {
            assert!(decode::<Dataset>(&bytes[..cut]).is_none(), "cut {cut}");
        }
        let mut longer = bytes.clone();
        longer.push(0);
        assert!(decode::<Dataset>(&longer).is_none());
        // A forged count far beyond the bytes fails without allocating.
        let mut forged = vec![0u8];
        forged.extend_from_slice(&u64::MAX.to_le_bytes());
        assert!(decode::<Dataset>(&forged).is_none());
        let e = DataError::dataset(std::path::Path::new("/d.hdf5"), "no `data` group");
        let back = decode::<Dataset>(&encode::<Dataset>(&Err(e))).unwrap();
        assert_eq!(
            back.unwrap_err().to_string(),
            "dataset `/d.hdf5`: no `data` group"
        );
    }
}

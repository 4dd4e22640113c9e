//! Internal action encoding: `[x, y, z, rot6d (6), gripper]`, 10 values per step.
//!
//! The boundary [`Action`] carries a unit quaternion, whose double cover (q and -q are the
//! same rotation) and unit-norm constraint are awkward targets for a diffusion model. Like
//! diffusion_policy on robomimic, the models predict the continuous 6-d representation
//! (first two columns of the rotation matrix) and we map back with Gram-Schmidt.

use segbench_core::rotation::{quat_to_rot6d, rot6d_to_quat};
use segbench_core::{Action, CoreError};

/// Values per encoded action.
pub const ENC_DIM: usize = 10;

/// Encodes one action.
pub fn encode(a: &Action) -> [f32; ENC_DIM] {
    let p = a.pos();
    let r = quat_to_rot6d(a.quat());
    [
        p[0],
        p[1],
        p[2],
        r[0],
        r[1],
        r[2],
        r[3],
        r[4],
        r[5],
        a.gripper(),
    ]
}

/// Decodes one encoded action (row of [`ENC_DIM`] values); the rotation is re-orthonormalised.
pub fn decode(v: &[f32]) -> Result<Action, CoreError> {
    if v.len() != ENC_DIM {
        return Err(CoreError::Trajectory(format!(
            "encoded action has {} values, expected {ENC_DIM}",
            v.len()
        )));
    }
    let r6 = [v[3], v[4], v[5], v[6], v[7], v[8]];
    let q = rot6d_to_quat(r6)?;
    Ok(Action::new([v[0], v[1], v[2]], q, v[9].clamp(0.0, 1.0)))
}

/// Encodes a sequence into a flat row-major buffer.
pub fn encode_all(actions: &[Action]) -> Vec<f32> {
    actions.iter().flat_map(encode).collect()
}

/// Decodes a flat row-major buffer of encoded actions.
pub fn decode_all(flat: &[f32]) -> Result<Vec<Action>, CoreError> {
    if !flat.len().is_multiple_of(ENC_DIM) {
        return Err(CoreError::Trajectory(format!(
            "encoded buffer of {} values is not a multiple of {ENC_DIM}",
            flat.len()
        )));
    }
    flat.chunks_exact(ENC_DIM).map(decode).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_preserves_pose() {
        let s = std::f32::consts::FRAC_1_SQRT_2;
        let a = Action::new([0.1, -0.2, 0.3], [0.0, 0.0, s, s], 1.0);
        let b = decode(&encode(&a)).unwrap();
        for i in 0..8 {
            assert!((a.0[i] - b.0[i]).abs() < 1e-5, "{a:?} vs {b:?}");
        }
        // q and -q encode identically.
        let neg = Action::new([0.1, -0.2, 0.3], [0.0, 0.0, -s, -s], 1.0);
        assert_eq!(encode(&a), encode(&neg));
        assert!(decode(&[0.0; 9]).is_err());
    }
}

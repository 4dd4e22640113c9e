//! The value checks policy configs share, each an [`EngineError::InvalidConfig`] naming the
//! field, its value and what is accepted, so every config reports a bad value the same way.

use std::fmt::Display;

use crate::common::error::{EngineError, Result};

/// Every `(field, value)` is at least 1 (sizes as `u64`, so step counts fit too).
pub fn at_least_one(fields: &[(&str, u64)]) -> Result<()> {
    match fields.iter().find(|(_, v)| *v == 0) {
        Some((name, _)) => Err(EngineError::invalid(*name, 0, "1 or more")),
        None => Ok(()),
    }
}

/// `n_head` (field `name`) is a positive divisor of the width `dim` (field `dim_name`).
pub fn head_divides(name: &str, n_head: usize, dim_name: &str, dim: usize) -> Result<()> {
    if n_head == 0 || !dim.is_multiple_of(n_head) {
        return Err(EngineError::invalid(
            name,
            n_head,
            format!("a positive divisor of {dim_name} ({dim})"),
        ));
    }
    Ok(())
}

/// A dropout probability: `0 <= p < 1`.
pub fn probability(name: &str, p: f64) -> Result<()> {
    if !(0.0..1.0).contains(&p) {
        return Err(EngineError::invalid(name, p, "0 <= p < 1"));
    }
    Ok(())
}

/// A finite number (`f32` or `f64`; the error shows it as given).
pub fn finite<T: Into<f64> + Copy + Display>(name: &str, v: T) -> Result<()> {
    if !v.into().is_finite() {
        return Err(EngineError::invalid(name, v, "a finite number"));
    }
    Ok(())
}

/// A finite number >= 0 (loss weights, thresholds; `f32` or `f64`).
pub fn non_negative<T: Into<f64> + Copy + Display>(name: &str, v: T) -> Result<()> {
    let x: f64 = v.into();
    if !(x.is_finite() && x >= 0.0) {
        return Err(EngineError::invalid(name, v, "a finite number >= 0"));
    }
    Ok(())
}

/// Actions executed per chunk: `1 ..= chunk_size`.
pub fn steps_per_chunk(name: &str, n: usize, chunk_size: usize) -> Result<()> {
    if n == 0 || n > chunk_size {
        return Err(EngineError::invalid(
            name,
            n,
            format!("1 ..= {chunk_size} (chunk_size)"),
        ));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn each_check_names_the_field_and_the_accepted_values() {
        let msg = |r: Result<()>| r.unwrap_err().to_string();
        assert!(at_least_one(&[("a", 1), ("b", 2)]).is_ok());
        assert!(msg(at_least_one(&[("a", 1), ("b", 0)])).contains('b'));
        assert!(head_divides("n_head", 4, "hidden_dim", 64).is_ok());
        assert!(
            msg(head_divides("n_head", 3, "hidden_dim", 64)).contains("divisor of hidden_dim (64)")
        );
        assert!(head_divides("n_head", 0, "hidden_dim", 64).is_err());
        assert!(probability("p", 0.0).is_ok());
        assert!(msg(probability("p", 1.0)).contains("0 <= p < 1"));
        assert!(finite("m", -2.0).is_ok());
        assert!(finite("m", f64::NAN).is_err());
        assert!(non_negative("w", 0.0).is_ok());
        assert!(msg(non_negative("w", -1.0)).contains(">= 0"));
        assert!(steps_per_chunk("n", 8, 8).is_ok());
        assert!(msg(steps_per_chunk("n", 9, 8)).contains("1 ..= 8"));
        assert!(steps_per_chunk("n", 0, 8).is_err());
    }
}

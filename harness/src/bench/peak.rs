//! The single-thread sgemm peak the arithmetic rows of `segbench bench policies` are set
//! against: one square f32 product through the same gemm kernels the networks use, timed in
//! the same run, so that "achieved GFLOP/s / peak" compares like with like on whatever CPU
//! and load the bench ran on.

use std::time::Instant;

use candle_core::{Device, Tensor};

use crate::error::HarnessError;

/// Side of the square product (2048: ~17 GFLOP, large enough that packing and call
/// overhead vanish; PyTorch's 2048 sgemm gave ~68 GFLOP/s on the AMD EPYC box).
pub const SGEMM_N: usize = 2048;

/// Median GFLOP/s of `reps` products of two `n x n` f32 matrices after one warm-up.
pub fn sgemm_gflops(n: usize, reps: usize) -> Result<f64, HarnessError> {
    let err = |e: candle_core::Error| HarnessError::Bench {
        what: "sgemm peak".into(),
        message: e.to_string(),
    };
    let dev = Device::Cpu;
    // Values do not change the time of a product; a ramp keeps them finite and non-zero.
    let a: Vec<f32> = (0..n * n)
        .map(|i| ((i % 97) as f32 - 48.0) / 97.0)
        .collect();
    let a = Tensor::from_vec(a, (n, n), &dev).map_err(err)?;
    let b = a.t().map_err(err)?.contiguous().map_err(err)?;
    let flops = 2.0 * (n as f64).powi(3);
    let mut rates = Vec::with_capacity(reps);
    for rep in 0..=reps {
        let t0 = Instant::now();
        let c = a.matmul(&b).map_err(err)?;
        // Read one value so the product is not dropped unused.
        let corner: f32 = c
            .get(0)
            .map_err(err)?
            .get(0)
            .map_err(err)?
            .to_scalar()
            .map_err(err)?;
        if !corner.is_finite() {
            return Err(HarnessError::Bench {
                what: "sgemm peak".into(),
                message: format!("non-finite product {corner}"),
            });
        }
        if rep > 0 {
            rates.push(flops / t0.elapsed().as_secs_f64() / 1e9);
        }
    }
    rates.sort_by(f64::total_cmp);
    Ok(rates[rates.len() / 2])
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_small_product_gives_a_positive_finite_rate() {
        let r = sgemm_gflops(64, 3).unwrap();
        assert!(r.is_finite() && r > 0.0, "{r}");
    }
}

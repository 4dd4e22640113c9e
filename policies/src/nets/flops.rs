//! A per-thread count of the floating-point operations the networks' products perform.
//!
//! `segbench bench` reports achieved GFLOP/s per control step against the machine's sgemm
//! peak (issue 22), which needs the arithmetic a step really did: it depends on the
//! policy's branch (SegDiff inverts only rows with a buffer), the chain length (CoA), the
//! batch and the network. The products (every `Linear` forward on the CPU, `2 rows in out`,
//! and the attention's two batched products, `4 B H T S d_h`) are counted where they run;
//! they are all but a few percent of a forward's arithmetic (the rest is element-wise). The
//! count is forward-only (the training backward's products are not counted) and costs one
//! thread-local add per product.

use std::cell::Cell;

thread_local! {
    static FLOPS: Cell<u64> = const { Cell::new(0) };
}

/// Adds `n` operations to this thread's count.
#[inline]
pub fn add(n: u64) {
    FLOPS.with(|c| c.set(c.get().wrapping_add(n)));
}

/// This thread's count so far (monotonic; take differences around the code measured).
pub fn total() -> u64 {
    FLOPS.with(Cell::get)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::common::params::ParamStore;
    use crate::nets::layers::{Attention, Ctx, Linear};
    use candle_core::{DType, Device, Tensor};

    #[test]
    fn linear_and_attention_forwards_count_their_products() {
        let dev = Device::Cpu;
        let mut store = ParamStore::new(&dev);
        let mut pb = store.builder(0);
        let lin = Linear::gpt(&mut pb.sub("l"), 8, 12).unwrap();
        let att = Attention::new_self(&mut pb.sub("a"), 8, 2, 0.0).unwrap();
        let x = Tensor::ones((3, 5, 8), DType::F32, &dev).unwrap();
        let before = total();
        lin.forward(&x).unwrap();
        assert_eq!(total() - before, 2 * 15 * 8 * 12);
        let before = total();
        att.forward(&x, None, None, &mut Ctx::Eval).unwrap();
        // qkv (8 -> 24) and out (8 -> 8) over 15 rows, plus 4 B H T S d_h = 4*3*2*5*5*4.
        assert_eq!(
            total() - before,
            2 * 15 * 8 * 24 + 2 * 15 * 8 * 8 + 4 * 3 * 2 * 5 * 5 * 4
        );
    }
}

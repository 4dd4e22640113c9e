//! The fused attention's tests: values and gradients against the composite path, exact
//! zeros for masked keys, refusals of a wrong geometry, and bit identity of the
//! constant-width (transposed-key) path with the run-time-width one.

use super::*;
use candle_core::{Device, Var, D};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

/// The composite reference: split heads, scaled scores + mask, softmax, merge.
fn reference(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize, mask: Option<&Tensor>) -> Tensor {
    let split = |x: &Tensor| {
        let (b, l, d) = x.dims3().unwrap();
        x.reshape((b, l, heads, d / heads))
            .unwrap()
            .transpose(1, 2)
            .unwrap()
            .contiguous()
            .unwrap()
    };
    let (b, t, d) = q.dims3().unwrap();
    let (qh, kh, vh) = (split(q), split(k), split(v));
    let scale = 1.0 / ((d / heads) as f64).sqrt();
    let mut att = (qh * scale)
        .unwrap()
        .matmul(&kh.t().unwrap().contiguous().unwrap())
        .unwrap();
    if let Some(m) = mask {
        att = att.broadcast_add(m).unwrap();
    }
    let p = candle_nn::ops::softmax(&att, D::Minus1).unwrap();
    p.matmul(&vh)
        .unwrap()
        .transpose(1, 2)
        .unwrap()
        .reshape((b, t, d))
        .unwrap()
}

fn max_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn var(rng: &mut ChaCha8Rng, dims: &[usize]) -> Var {
    Var::from_tensor(&crate::common::random::randn(rng, dims, &Device::Cpu).unwrap()).unwrap()
}

/// A mask with a masked entry in every row but the first, like DP's memory mask.
fn mask(t: usize, s: usize) -> Tensor {
    let v: Vec<f32> = (0..t * s)
        .map(|i| {
            if i % s > i / s {
                crate::nets::layers::MASK_VALUE
            } else {
                0.0
            }
        })
        .collect();
    Tensor::from_vec(v, (t, s), &Device::Cpu).unwrap()
}

#[test]
fn self_attention_matches_the_composite_path_in_value_and_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    // d 20 over 4 heads: 5 features per head, below the dot product's 8-wide chunks.
    for (b, t, d, heads, masked) in [
        (3, 7, 20, 4, true),
        (2, 10, 64, 4, false),
        (1, 1, 8, 2, true),
    ] {
        let x = var(&mut rng, &[b, t, 3 * d]);
        let m = masked.then(|| mask(t, t));
        let fused = self_attention(x.as_tensor(), heads, m.as_ref()).unwrap();
        let parts: Vec<Tensor> = (0..3)
            .map(|i| x.as_tensor().narrow(2, i * d, d).unwrap())
            .collect();
        let want = reference(&parts[0], &parts[1], &parts[2], heads, m.as_ref());
        assert!(
            max_diff(&fused, &want) < 1e-5,
            "value {}",
            max_diff(&fused, &want)
        );
        // A loss that weighs every output differently, so every gradient path is used.
        let w = crate::common::random::randn(&mut rng, &[b, t, d], &Device::Cpu).unwrap();
        let g_fused = (&fused * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g_want = (&want * &w).unwrap().sum_all().unwrap().backward().unwrap();
        let (gf, gw) = (
            g_fused.get(x.as_tensor()).unwrap(),
            g_want.get(x.as_tensor()).unwrap(),
        );
        assert!(
            max_diff(gf, gw) < 1e-4,
            "grad {} for {:?}",
            max_diff(gf, gw),
            (b, t, d)
        );
    }
}

#[test]
fn cross_attention_matches_the_composite_path_in_value_and_gradient() {
    let mut rng = ChaCha8Rng::seed_from_u64(4);
    for (b, t, s, d, heads, masked) in [(3, 10, 3, 32, 4, true), (2, 4, 9, 12, 3, false)] {
        let q = var(&mut rng, &[b, t, d]);
        let kv = var(&mut rng, &[b, s, 2 * d]);
        let m = masked.then(|| mask(t, s));
        let fused = cross_attention(q.as_tensor(), kv.as_tensor(), heads, m.as_ref()).unwrap();
        let k = kv.as_tensor().narrow(2, 0, d).unwrap();
        let v = kv.as_tensor().narrow(2, d, d).unwrap();
        let want = reference(q.as_tensor(), &k, &v, heads, m.as_ref());
        assert!(
            max_diff(&fused, &want) < 1e-5,
            "value {}",
            max_diff(&fused, &want)
        );
        let w = crate::common::random::randn(&mut rng, &[b, t, d], &Device::Cpu).unwrap();
        let g_fused = (&fused * &w)
            .unwrap()
            .sum_all()
            .unwrap()
            .backward()
            .unwrap();
        let g_want = (&want * &w).unwrap().sum_all().unwrap().backward().unwrap();
        for x in [&q, &kv] {
            let (gf, gw) = (
                g_fused.get(x.as_tensor()).unwrap(),
                g_want.get(x.as_tensor()).unwrap(),
            );
            assert!(max_diff(gf, gw) < 1e-4, "grad {}", max_diff(gf, gw));
        }
    }
}

/// The transposed-key scores give the per-key `dot` path's probabilities bit for bit,
/// at every dispatched head width, key counts on and off the eight-lane padding, with
/// and without a mask (so the forward and backward change no result).
#[test]
fn transposed_key_probabilities_are_bit_identical() {
    fn check<const HD: usize>(rng: &mut ChaCha8Rng) {
        use rand::Rng;
        for s in [1usize, 3, 8, 11, 16, 17] {
            for masked in [false, true] {
                let (batch, heads, t) = (2, 3, s);
                let d = heads * HD;
                let mut draw = |n: usize| -> Vec<f32> {
                    (0..n).map(|_| rng.random_range(-3.0f32..3.0)).collect()
                };
                let (qd, kd) = (draw(batch * t * d), draw(batch * s * d));
                let m: Vec<f32> = (0..t * s)
                    .map(|i| {
                        if masked && i % s > i / s {
                            crate::nets::layers::MASK_VALUE
                        } else {
                            0.0
                        }
                    })
                    .collect();
                let g = Geometry {
                    batch,
                    t,
                    s,
                    heads,
                    head_dim: HD,
                    scale: 1.0 / (HD as f32).sqrt(),
                    mask: masked.then(|| Arc::new(m)),
                };
                let packed = |data| Packed {
                    data,
                    stride: d,
                    offset: 0,
                };
                let (q, k) = (packed(&qd[..]), packed(&kd[..]));
                let mut keys = KeysT::new(s, HD);
                let mut rows = vec![0f32; t * keys.s_pad];
                let mut slow = vec![0f32; s];
                for b in 0..batch {
                    for h in 0..heads {
                        keys.load(&g, HD, k, b, h);
                        probabilities_rows::<HD>(&g, q, &keys, b, h, &mut rows);
                        for ti in 0..t {
                            let qt = q.head(b * t + ti, h, HD);
                            let fast = &rows[ti * keys.s_pad..(ti + 1) * keys.s_pad];
                            probabilities(&g, HD, qt, k, b, h, ti, &mut slow);
                            let bits =
                                |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                            assert_eq!(
                                bits(&fast[..s]),
                                bits(&slow),
                                "hd {HD} s {s} masked {masked}"
                            );
                            assert!(fast[s..].iter().all(|&x| x == 0.0));
                        }
                    }
                }
                // The whole forward and backward against the run-time-width path (the
                // per-key `dot` and memory-accumulator algorithm), bit for bit.
                let vd = draw(batch * s * d);
                let dout = draw(batch * t * d);
                let v = packed(&vd[..]);
                let bits = |x: &[f32]| x.iter().map(|v| v.to_bits()).collect::<Vec<_>>();
                assert_eq!(
                    bits(&forward_hd::<HD>(&g, q, k, v)),
                    bits(&forward_hd::<0>(&g, q, k, v)),
                    "forward, hd {HD} s {s} masked {masked}"
                );
                let (fast, slow) = (
                    backward_hd::<HD>(&g, q, k, v, &dout),
                    backward_hd::<0>(&g, q, k, v, &dout),
                );
                assert_eq!(bits(&fast.0), bits(&slow.0), "dq, hd {HD} s {s}");
                assert_eq!(bits(&fast.1), bits(&slow.1), "dk, hd {HD} s {s}");
                assert_eq!(bits(&fast.2), bits(&slow.2), "dv, hd {HD} s {s}");
            }
        }
    }
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    check::<8>(&mut rng);
    check::<16>(&mut rng);
    check::<32>(&mut rng);
    check::<64>(&mut rng);
}

#[test]
fn masked_keys_get_exactly_zero_weight() {
    // Query 0 may see key 0 only: its output is v_0 exactly, whatever the other keys hold.
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let x = var(&mut rng, &[1, 4, 3 * 8]);
    let y = self_attention(x.as_tensor(), 2, Some(&mask(4, 4))).unwrap();
    let v0 = x
        .as_tensor()
        .narrow(2, 16, 8)
        .unwrap()
        .get(0)
        .unwrap()
        .get(0)
        .unwrap();
    let y0 = y.get(0).unwrap().get(0).unwrap();
    assert_eq!(y0.to_vec1::<f32>().unwrap(), v0.to_vec1::<f32>().unwrap());
}

#[test]
fn bad_geometry_is_an_error_not_a_panic() {
    let dev = Device::Cpu;
    let x = Tensor::zeros((2, 5, 12), candle_core::DType::F32, &dev).unwrap();
    // 12 is not 3 * d for a d that 5 heads divide evenly: the op's shape check refuses.
    let op = SelfAttention(geometry(2, 5, 5, 5, 4, None).unwrap());
    assert!(x.apply_op1(op).is_err());
    let wrong_mask = Tensor::zeros((5, 4), candle_core::DType::F32, &dev).unwrap();
    assert!(!fusable(&x, 5, 5, 4, Some(&wrong_mask)));
    assert!(!fusable(&x, 100, 100, 4, None));
    assert!(!fusable(&x, 5, 5, 64, None));
    assert!(fusable(&x, 5, 5, 4, None));
}

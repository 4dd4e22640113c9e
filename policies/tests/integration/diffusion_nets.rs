//! Noise networks: shapes, seeded initialisation, gradients reaching every parameter,
//! attention masks, config parsing, and checkpoint round trips through real networks.

use candle_core::{Device, Tensor};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use segbench_policies::common::{load_checkpoint, randn, save_checkpoint, ParamStore};
use segbench_policies::nets::{
    MlpConfig, NetConfig, NetShape, NoiseModel, NoiseNet, TransformerConfig,
};

fn shape(cond_tokens: usize) -> NetShape {
    NetShape {
        horizon: 5,
        action_dim: 3,
        cond_dim: 4 * cond_tokens,
        cond_tokens,
    }
}

fn build(cfg: &NetConfig, shape: &NetShape, seed: u64) -> (ParamStore, NoiseNet) {
    let mut store = ParamStore::new(&Device::Cpu);
    let net = NoiseNet::new(cfg, shape, &mut store.builder(seed)).unwrap();
    (store, net)
}

fn inputs(shape: &NetShape, b: usize, seed: u64) -> (Tensor, Tensor, Tensor) {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let dev = Device::Cpu;
    let x = randn(&mut rng, &[b, shape.horizon, shape.action_dim], &dev).unwrap();
    let t = Tensor::from_vec((0..b).map(|i| (i * 7 % 100) as f32).collect(), b, &dev).unwrap();
    let c = randn(&mut rng, &[b, shape.cond_dim], &dev).unwrap();
    (x, t, c)
}

fn max_abs_diff(a: &Tensor, b: &Tensor) -> f32 {
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}

fn configs() -> Vec<NetConfig> {
    let quick = TransformerConfig::quick();
    vec![
        NetConfig::Mlp(MlpConfig {
            hidden: vec![32, 32],
            ..MlpConfig::default()
        }),
        NetConfig::Transformer(quick.clone()),
        NetConfig::Transformer(TransformerConfig {
            n_cond_layers: 1,
            causal_attn: false,
            ..quick
        }),
    ]
}

#[test]
fn shapes_determinism_and_gradients() {
    let sh = shape(2);
    for cfg in configs() {
        let (store, net) = build(&cfg, &sh, 11);
        let (x, t, c) = inputs(&sh, 3, 0);
        let y = net.forward(&x, &t, &c).unwrap();
        assert_eq!(y.dims(), &[3, 5, 3], "{}", cfg.kind());
        // Same seed, same weights and outputs; another seed, other weights.
        let (store2, net2) = build(&cfg, &sh, 11);
        assert_eq!(store.to_host().unwrap(), store2.to_host().unwrap());
        assert_eq!(max_abs_diff(&y, &net2.forward(&x, &t, &c).unwrap()), 0.0);
        let (store3, _) = build(&cfg, &sh, 12);
        assert_ne!(store.to_host().unwrap(), store3.to_host().unwrap());
        // Training mode (no dropout in these configs) matches inference, and every parameter
        // receives a gradient: the fused, non-differentiable kernels are not on this path.
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let yt = net.forward_train(&x, &t, &c, &mut rng).unwrap();
        assert!(
            max_abs_diff(&y, &yt) < 1e-4,
            "{}: {}",
            cfg.kind(),
            max_abs_diff(&y, &yt)
        );
        let grads = yt.sqr().unwrap().sum_all().unwrap().backward().unwrap();
        for (name, var) in store.iter() {
            let g = grads
                .get(var.as_tensor())
                .unwrap_or_else(|| panic!("{}: no gradient for {name}", cfg.kind()));
            let n = g
                .abs()
                .unwrap()
                .sum_all()
                .unwrap()
                .to_scalar::<f32>()
                .unwrap();
            assert!(n > 0.0, "{}: zero gradient for {name}", cfg.kind());
        }
        // Wrong input shapes are errors, not panics.
        assert!(net.forward(&x.narrow(1, 0, 4).unwrap(), &t, &c).is_err());
        assert!(net.forward(&x, &t.narrow(0, 0, 2).unwrap(), &c).is_err());
        assert!(net.forward(&x, &t, &c.narrow(1, 0, 7).unwrap()).is_err());
    }
}

#[test]
fn causal_and_memory_masks() {
    let sh = shape(3);
    let causal = NetConfig::Transformer(TransformerConfig::quick());
    let (_, net) = build(&causal, &sh, 3);
    let (x, t, c) = inputs(&sh, 2, 5);
    let y = net.forward(&x, &t, &c).unwrap();
    // Perturb action step 3: steps 0..3 must not change, step 3 must.
    let bump = Tensor::zeros((2, 5, 3), candle_core::DType::F32, &Device::Cpu)
        .unwrap()
        .slice_assign(
            &[0..2, 3..4, 0..3],
            &Tensor::ones((2, 1, 3), candle_core::DType::F32, &Device::Cpu).unwrap(),
        )
        .unwrap();
    let y2 = net.forward(&(&x + &bump).unwrap(), &t, &c).unwrap();
    assert!(max_abs_diff(&y.narrow(1, 0, 3).unwrap(), &y2.narrow(1, 0, 3).unwrap()) < 1e-6);
    assert!(max_abs_diff(&y.narrow(1, 3, 1).unwrap(), &y2.narrow(1, 3, 1).unwrap()) > 1e-4);
    // Perturb observation token 2 (memory token 3): steps 0 and 1 see memory tokens <= 2 only.
    let cbump = Tensor::cat(
        &[
            Tensor::zeros((2, 8), candle_core::DType::F32, &Device::Cpu).unwrap(),
            Tensor::ones((2, 4), candle_core::DType::F32, &Device::Cpu).unwrap(),
        ],
        1,
    )
    .unwrap();
    let y3 = net
        .forward(&x, &t, &(&c + (&cbump * 100.0).unwrap()).unwrap())
        .unwrap();
    assert!(max_abs_diff(&y.narrow(1, 0, 2).unwrap(), &y3.narrow(1, 0, 2).unwrap()) < 1e-6);
    let (unaffected, affected) = (
        max_abs_diff(&y.narrow(1, 0, 2).unwrap(), &y3.narrow(1, 0, 2).unwrap()),
        max_abs_diff(&y.narrow(1, 2, 1).unwrap(), &y3.narrow(1, 2, 1).unwrap()),
    );
    println!("memory mask: unaffected {unaffected:e}, affected {affected:e}");
    assert!(
        unaffected == 0.0 && affected > 1e-5,
        "{unaffected} {affected}"
    );
    // Without the causal option the first step sees everything.
    let open = NetConfig::Transformer(TransformerConfig {
        causal_attn: false,
        ..TransformerConfig::quick()
    });
    let (_, net) = build(&open, &sh, 3);
    let y = net.forward(&x, &t, &c).unwrap();
    let y2 = net.forward(&(&x + &bump).unwrap(), &t, &c).unwrap();
    assert!(max_abs_diff(&y.narrow(1, 0, 1).unwrap(), &y2.narrow(1, 0, 1).unwrap()) > 1e-4);
}

#[test]
fn unconditional_shapes_work() {
    let sh = NetShape {
        horizon: 4,
        action_dim: 2,
        cond_dim: 0,
        cond_tokens: 0,
    };
    for cfg in configs() {
        let (_, net) = build(&cfg, &sh, 0);
        let (x, t, c) = inputs(&sh, 2, 0);
        assert_eq!(net.forward(&x, &t, &c).unwrap().dims(), &[2, 4, 2]);
    }
    let bad = NetShape {
        cond_tokens: 3,
        ..shape(1)
    };
    let mut store = ParamStore::new(&Device::Cpu);
    let err = NoiseNet::new(&NetConfig::default(), &bad, &mut store.builder(0))
        .unwrap_err()
        .to_string();
    assert!(err.contains("cond_tokens"), "{err}");
}

#[test]
fn config_serde_and_validation() {
    let cfg: NetConfig = serde_json::from_str(r#"{"kind": "transformer", "n_layer": 2}"#).unwrap();
    match &cfg {
        NetConfig::Transformer(t) => {
            assert_eq!(t.n_layer, 2);
            assert_eq!(t.n_emb, 256);
            assert_eq!(t.ff_dim, 1024);
        }
        other => panic!("{other:?}"),
    }
    let back: NetConfig = serde_json::from_str(&serde_json::to_string(&cfg).unwrap()).unwrap();
    assert_eq!(back, cfg);
    let mlp: NetConfig = serde_json::from_str(r#"{"kind": "mlp", "activation": "silu"}"#).unwrap();
    assert_eq!(mlp.kind(), "mlp");
    assert!(serde_json::from_str::<NetConfig>(r#"{"kind": "mlp", "hiden": [3]}"#).is_err());
    assert!(serde_json::from_str::<NetConfig>(r#"{"kind": "unet"}"#).is_err());
    let bad = NetConfig::Transformer(TransformerConfig {
        n_emb: 64,
        n_head: 3,
        ..TransformerConfig::quick()
    });
    let e = bad.validate().unwrap_err().to_string();
    assert!(e.contains("n_head") && e.contains('3'), "{e}");
    let e = NetConfig::Mlp(MlpConfig {
        hidden: vec![],
        ..MlpConfig::default()
    })
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("mlp.hidden"), "{e}");
}

#[test]
fn checkpoint_round_trip_through_networks() {
    let sh = shape(1);
    let cfg = NetConfig::Transformer(TransformerConfig::quick());
    let (store, net) = build(&cfg, &sh, 1);
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("net.safetensors");
    save_checkpoint(&path, &store, &serde_json::json!({ "net": cfg })).unwrap();
    let (store2, net2) = build(&cfg, &sh, 2);
    let (x, t, c) = inputs(&sh, 2, 9);
    assert!(
        max_abs_diff(
            &net.forward(&x, &t, &c).unwrap(),
            &net2.forward(&x, &t, &c).unwrap()
        ) > 0.0
    );
    load_checkpoint(&path, &store2).unwrap();
    assert_eq!(
        max_abs_diff(
            &net.forward(&x, &t, &c).unwrap(),
            &net2.forward(&x, &t, &c).unwrap()
        ),
        0.0
    );
    // A deeper model does not fit: the error names the first missing tensor.
    let deeper = NetConfig::Transformer(TransformerConfig {
        n_layer: 3,
        ..TransformerConfig::quick()
    });
    let (store3, _) = build(&deeper, &sh, 0);
    let e = load_checkpoint(&path, &store3).unwrap_err().to_string();
    assert!(
        e.contains("decoder.layers.2") && e.contains("missing"),
        "{e}"
    );
}

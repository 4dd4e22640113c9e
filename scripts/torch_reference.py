#!/usr/bin/env python3
"""PyTorch reference of segbench's policy benchmark (`segbench bench policies`).

segbench writes a JSON spec of the networks it trained (configs, data shapes, token layout,
parameter counts) and the timing rules; this script rebuilds the same networks in PyTorch
on the CPU with the same thread count and times

- training: the same loss (DDPM epsilon MSE for SegDiff / DP, L1 + kl_weight * KL for ACT,
  masked action L1 over every MTP head + latent_weight * latent L1 for CoA),
  AdamW with the same hyperparameters, decay groups, warm-up + cosine schedule and, where
  the spec has it, the EMA update, at the same batch size;
- inference: one prediction of a control step with the same DDIM loops and step counts
  (SegDiff DTE: invert B buffers with IS steps, then sample [noise; inverted] = 2B rows
  with SS steps; DP: sample B rows with SS steps; ACT: one decoder pass with z = 0; CoA:
  encode, then generate the trained chain length with head 0 and latent feedback),
  at every batch size of the spec.

The networks are PyTorch's own building blocks as diffusion_policy and ACT use them
(nn.TransformerDecoder / nn.TransformerEncoder with norm_first, GELU, batch_first), laid
out so that their parameter counts equal segbench's; the script prints both and segbench
flags any difference. Data are random tensors of the right shapes (the cost does not depend
on the values). Results go to --out as JSON; `--check` only builds the networks and compares
parameter counts (exit 1 on a mismatch).

Usage (segbench runs this itself): python scripts/torch_reference.py --spec SPEC --out OUT
"""

import argparse
import json
import math
import os
import platform
import sys
import time

ENC_DIM = 10  # encoded action: position 3 + rot6d 6 + gripper 1 (segbench codec)


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--spec", required=True, help="spec JSON written by segbench")
    ap.add_argument("--out", help="results JSON to write (required unless --check)")
    ap.add_argument(
        "--check",
        action="store_true",
        help="build the networks, print parameter counts, time nothing",
    )
    a = ap.parse_args()
    if not a.check and not a.out:
        ap.error("--out is required unless --check is given")
    return a


def stats(wall_ms, cpu_ms):
    """Mean, nearest-rank p50 / p95 of wall times and mean CPU time (segbench's rules)."""
    s = sorted(wall_ms)

    def rank(p):
        i = min(max(math.ceil(p * len(s)), 1), len(s))
        return s[i - 1]

    return {
        "n": len(wall_ms),
        "mean_ms": sum(wall_ms) / len(wall_ms),
        "p50_ms": rank(0.5),
        "p95_ms": rank(0.95),
        "cpu_mean_ms": sum(cpu_ms) / len(cpu_ms),
    }


def main():
    args = parse_args()
    with open(args.spec) as fh:
        spec = json.load(fh)
    threads = int(spec["threads"])
    # Must be in the environment before torch initialises its OpenMP / MKL pools.
    os.environ.setdefault("OMP_NUM_THREADS", str(threads))
    os.environ.setdefault("MKL_NUM_THREADS", str(threads))
    import torch
    import torch.nn as nn
    import torch.nn.functional as F

    torch.set_num_threads(threads)
    try:
        torch.set_num_interop_threads(1)
    except RuntimeError:
        pass  # already set by an earlier parallel call; intra-op threads are what count
    torch.manual_seed(0)

    def sinusoidal(t, dim):
        # diffusion_policy's SinusoidalPosEmb (segbench nets::layers::sinusoidal_embedding).
        half = dim // 2
        scale = math.log(10000.0) / (half - 1)
        freqs = torch.exp(torch.arange(half, dtype=torch.float32) * -scale)
        a = t[:, None] * freqs[None, :]
        return torch.cat([a.sin(), a.cos()], dim=-1)

    def encoder_layer(d, heads, ff, p):
        return nn.TransformerEncoderLayer(
            d, heads, ff, p, activation="gelu", batch_first=True, norm_first=True
        )

    def decoder_layer(d, heads, ff, p):
        return nn.TransformerDecoderLayer(
            d, heads, ff, p, activation="gelu", batch_first=True, norm_first=True
        )

    class TransformerForDiffusion(nn.Module):
        """diffusion_policy's TransformerForDiffusion, obs_as_cond + time_as_cond."""

        def __init__(self, net, shape):
            super().__init__()
            d, heads, ff = net["n_emb"], net["n_head"], net["ff_dim"]
            self.T, self.D = shape["horizon"], shape["action_dim"]
            self.C, self.ct = shape["cond_dim"], shape["cond_tokens"]
            self.d = d
            s = 1 + self.ct
            self.input_emb = nn.Linear(self.D, d)
            self.pos_emb = nn.Parameter(torch.randn(1, self.T, d) * 0.02)
            self.cond_obs_emb = nn.Linear(self.C // self.ct, d) if self.C > 0 else None
            self.cond_pos_emb = nn.Parameter(torch.randn(1, s, d) * 0.02)
            self.drop = nn.Dropout(net["p_drop_emb"])
            if net["n_cond_layers"] > 0:
                self.encoder = nn.TransformerEncoder(
                    encoder_layer(d, heads, ff, net["p_drop_attn"]),
                    net["n_cond_layers"],
                    enable_nested_tensor=False,
                )
            else:
                self.encoder = nn.Sequential(nn.Linear(d, 4 * d), nn.Mish(), nn.Linear(4 * d, d))
            self.decoder = nn.TransformerDecoder(
                decoder_layer(d, heads, ff, net["p_drop_attn"]), net["n_layer"]
            )
            if net["causal_attn"]:
                i = torch.arange(self.T)[:, None]
                j_t = torch.arange(self.T)[None, :]
                j_s = torch.arange(s)[None, :]
                zero = torch.tensor(0.0)
                ninf = torch.tensor(float("-inf"))
                self.register_buffer("tgt_mask", torch.where(j_t <= i, zero, ninf))
                self.register_buffer("mem_mask", torch.where(j_s <= i + 1, zero, ninf))
            else:
                self.tgt_mask = None
                self.mem_mask = None
            self.ln_f = nn.LayerNorm(d)
            self.head = nn.Linear(d, self.D)

        def forward(self, x, t, cond):
            b = x.shape[0]
            mem = sinusoidal(t, self.d).unsqueeze(1)
            if self.cond_obs_emb is not None:
                c = self.cond_obs_emb(cond.reshape(b, self.ct, self.C // self.ct))
                mem = torch.cat([mem, c], dim=1)
            mem = self.encoder(self.drop(mem + self.cond_pos_emb))
            h = self.drop(self.input_emb(x) + self.pos_emb)
            h = self.decoder(h, mem, tgt_mask=self.tgt_mask, memory_mask=self.mem_mask)
            return self.head(self.ln_f(h))

    class ActNet(nn.Module):
        """segbench's ACT-style CVAE transformer (pre-norm, GELU)."""

        def __init__(self, net, tokens):
            super().__init__()
            d, heads, ff, p = net["hidden_dim"], net["n_head"], net["ff_dim"], net["dropout"]
            k = tokens["chunk_size"]
            self.k, self.d, self.latent = k, d, net["latent_dim"]
            self.obs_tokens = [(s, n) for (_, s, n) in tokens["obs_tokens"]]
            pdim = sum(n for (_, n) in tokens["proprio"])
            self.cls = nn.Parameter(torch.randn(1, 1, d) * 0.02)
            self.proprio_proj = nn.Linear(pdim, d)
            self.action_proj = nn.Linear(ENC_DIM, d)
            self.cvae_pos = nn.Parameter(torch.randn(1, 2 + k, d) * 0.02)
            self.cvae = nn.TransformerEncoder(
                encoder_layer(d, heads, ff, p), net["cvae_layers"], enable_nested_tensor=False
            )
            self.cvae_norm = nn.LayerNorm(d)
            self.latent_proj = nn.Linear(d, 2 * self.latent)
            self.latent_in = nn.Linear(self.latent, d)
            self.obs_proj = nn.ModuleList(nn.Linear(n, d) for (_, n) in self.obs_tokens)
            self.mem_pos = nn.Parameter(torch.randn(1, 1 + len(self.obs_tokens), d) * 0.02)
            self.encoder = nn.TransformerEncoder(
                encoder_layer(d, heads, ff, p), net["enc_layers"], enable_nested_tensor=False
            )
            self.enc_norm = nn.LayerNorm(d)
            self.queries = nn.Parameter(torch.randn(1, k, d) * 0.02)
            self.decoder = nn.TransformerDecoder(decoder_layer(d, heads, ff, p), net["dec_layers"])
            self.dec_norm = nn.LayerNorm(d)
            self.head = nn.Linear(d, ENC_DIM)

        def encode(self, proprio, actions):
            b = proprio.shape[0]
            x = torch.cat(
                [
                    self.cls.expand(b, 1, self.d),
                    self.proprio_proj(proprio).unsqueeze(1),
                    self.action_proj(actions),
                ],
                dim=1,
            )
            x = self.cvae_norm(self.cvae(x + self.cvae_pos))
            st = self.latent_proj(x[:, 0])
            return st[:, : self.latent], st[:, self.latent :]

        def decode(self, obs, z):
            b = obs.shape[0]
            mem = [self.latent_in(z).unsqueeze(1)]
            for proj, (s, n) in zip(self.obs_proj, self.obs_tokens):
                mem.append(proj(obs[:, s : s + n]).unsqueeze(1))
            m = self.enc_norm(self.encoder(torch.cat(mem, dim=1) + self.mem_pos))
            x = self.decoder(self.queries.expand(b, self.k, self.d), m)
            return self.head(self.dec_norm(x))

    class MtpHead(nn.Module):
        """segbench nets::blocks::DecoderBlock with extra_ff: a decoder layer, then a second
        pre-norm feed-forward sublayer (norm4, ff2)."""

        def __init__(self, d, heads, ff, p):
            super().__init__()
            self.layer = decoder_layer(d, heads, ff, p)
            self.norm4 = nn.LayerNorm(d)
            self.ff2 = nn.Sequential(nn.Linear(d, ff), nn.GELU(), nn.Dropout(p), nn.Linear(ff, d))
            self.drop = nn.Dropout(p)

        def forward(self, x, mem, mask):
            x = self.layer(x, mem, tgt_mask=mask)
            return x + self.drop(self.ff2(self.norm4(x)))

    class CoaNet(nn.Module):
        """segbench coa::net: observation-field tokens plus a proprio token embedded by the
        action embedding, a pre-norm encoder, a causal decoder over [SOS, E(a)...] with
        sinusoidal positions, multi-token-prediction heads, a shared LayerNorm and the
        action head."""

        def __init__(self, net, tokens):
            super().__init__()
            d, heads, ff, p = net["hidden_dim"], net["n_head"], net["ff_dim"], net["dropout"]
            self.d, self.n = d, tokens["chain_len"]
            self.fields = [(t["start"], t["len"]) for t in tokens["obs_tokens"]]
            self.obs_proj = nn.ModuleList(nn.Linear(n, d) for (_, n) in self.fields)
            self.action_embed = nn.Linear(ENC_DIM, d)
            self.mem_pos = nn.Parameter(torch.randn(1, len(self.fields) + 1, d) * 0.02)
            self.encoder = nn.TransformerEncoder(
                encoder_layer(d, heads, ff, p), net["enc_layers"], enable_nested_tensor=False
            )
            self.enc_norm = nn.LayerNorm(d)
            self.sos = nn.Parameter(torch.randn(1, 1, d) * 0.02)
            self.register_buffer(
                "query_pos", sinusoidal(torch.arange(self.n, dtype=torch.float32), d)[None]
            )
            self.dec = nn.ModuleList(decoder_layer(d, heads, ff, p) for _ in range(net["dec_layers"]))
            self.heads = nn.ModuleList(MtpHead(d, heads, ff, p) for _ in range(net["mtp_heads"]))
            self.out_norm = nn.LayerNorm(d)
            self.action_head = nn.Linear(d, ENC_DIM)
            self.register_buffer(
                "causal", torch.triu(torch.full((self.n, self.n), float("-inf")), diagonal=1)
            )

        def encode(self, obs, prop):
            mem = [proj(obs[:, s : s + n]).unsqueeze(1) for proj, (s, n) in zip(self.obs_proj, self.fields)]
            mem.append(self.action_embed(prop).unsqueeze(1))
            return self.enc_norm(self.encoder(torch.cat(mem, dim=1) + self.mem_pos))

        def decode(self, mem, inputs, n_heads):
            m = inputs.shape[1]
            mask = self.causal[:m, :m]
            x = inputs + self.query_pos[:, :m]
            for layer in self.dec:
                x = layer(x, mem, tgt_mask=mask)
            outs = [h(x, mem, mask) for h in self.heads[:n_heads]]
            return self.out_norm(torch.stack(outs, dim=2))

        def teacher_forced(self, mem, seq):
            b = seq.shape[0]
            inputs = torch.cat([self.sos.expand(b, 1, self.d), self.action_embed(seq[:, :-1])], dim=1)
            return self.decode(mem, inputs, len(self.heads))

        def chain(self, obs, prop):
            # Head 0, the latent fed back, the trained length (no stop rule), host copy of
            # each action as segbench's stop rule reads it.
            mem = self.encode(obs, prop)
            seq = self.sos.expand(obs.shape[0], 1, self.d)
            for step in range(self.n):
                z = self.decode(mem, seq, 1)[:, -1:, 0]
                self.action_head(z).tolist()
                if step + 1 < self.n:
                    seq = torch.cat([seq, z], dim=1)

    class Ddim:
        """segbench diffusion::ddim (diffusers DDIMScheduler / DDIMInverseScheduler)."""

        def __init__(self, cfg):
            k = cfg["num_train_timesteps"]
            if cfg["beta_schedule"] != "squaredcos_cap_v2":
                raise SystemExit(f"unsupported beta_schedule {cfg['beta_schedule']}")

            def abar(s):
                return math.cos((s + 0.008) / 1.008 * math.pi / 2) ** 2

            betas = torch.tensor(
                [min(1 - abar((i + 1) / k) / abar(i / k), 0.999) for i in range(k)],
                dtype=torch.float32,
            )
            self.ac = torch.cumprod(1.0 - betas, dim=0)
            self.acl = [float(a) for a in self.ac]
            self.k = k
            self.clip = cfg["clip_sample_range"] if cfg["clip_sample"] else None
            self.one = cfg["set_alpha_to_one"]
            self.offset = cfg["steps_offset"]

        def alpha_at(self, level):
            if level >= 0:
                return self.acl[level]
            return 1.0 if self.one else self.acl[0]

        def leading(self, steps):
            r = self.k // steps
            return r, [i * r + self.offset for i in range(steps)]

        def sample(self, eps_fn, x, steps):
            r, ts = self.leading(steps)
            b = x.shape[0]
            for t in reversed(ts):
                eps = eps_fn(x, torch.full((b,), float(t)))
                a, ap = self.acl[t], self.alpha_at(t - r)
                x0 = (x - eps * math.sqrt(1 - a)) / math.sqrt(a)
                if self.clip is not None:
                    x0 = x0.clamp(-self.clip, self.clip)
                x = x0 * math.sqrt(ap) + eps * math.sqrt(1 - ap)
            return x

        def invert(self, eps_fn, x, steps):
            r, ts = self.leading(steps)
            b = x.shape[0]
            for t in ts:
                eps = eps_fn(x, torch.full((b,), float(t)))
                a = self.alpha_at(min(t - r, self.k - 1))
                an = self.acl[t]
                x0 = (x - eps * math.sqrt(1 - a)) / math.sqrt(a)
                x = x0 * math.sqrt(an) + eps * math.sqrt(1 - an)
            return x

    def lr_factor(optim, total):
        # segbench common::optim::LrSchedule (diffusers get_scheduler shapes).
        warm, kind = optim["lr_warmup_steps"], optim["lr_schedule"]

        def f(step):
            if step < warm:
                return step / max(warm, 1)
            prog = (step - warm) / max(total - warm, 1)
            if kind == "constant":
                return 1.0
            if kind == "cosine":
                return max(0.0, 0.5 * (1 + math.cos(math.pi * prog)))
            return max(0.0, 1.0 - prog)

        return f

    notes = []

    def make_optimizer(model, optim, total):
        # Decay on matrices (Linear / attention projection weights), as segbench's
        # ParamStore marks them; biases, norms and embeddings without.
        decay = [p for p in model.parameters() if p.ndim == 2]
        plain = [p for p in model.parameters() if p.ndim != 2]
        groups = [
            {"params": decay, "weight_decay": optim["weight_decay"]},
            {"params": plain, "weight_decay": 0.0},
        ]
        kw = dict(lr=optim["lr"], betas=tuple(optim["betas"]), eps=optim["eps"])
        try:
            opt = torch.optim.AdamW(groups, fused=True, **kw)
            impl = "fused"
        except (RuntimeError, TypeError):
            opt = torch.optim.AdamW(groups, foreach=True, **kw)
            impl = "foreach"
        note = f"AdamW {impl}"
        if note not in notes:
            notes.append(note)
        sched = torch.optim.lr_scheduler.LambdaLR(opt, lr_factor(optim, total))
        return opt, sched

    def ema_decay(ema, n):
        step = max(0, n - ema["update_after_step"] - 1)
        if step == 0:
            return 0.0
        v = 1 - (1 + step / ema["inv_gamma"]) ** -ema["power"]
        return min(max(v, ema["min_value"]), ema["max_value"])

    warmup, min_iters = int(spec["warmup"]), int(spec["min_iters"])
    max_iters, budget = int(spec["max_iters"]), float(spec["budget_s"])
    train_warmup, train_steps = int(spec["train_warmup"]), int(spec["train_steps"])

    def time_calls(fn):
        """segbench's stopping rule: warm-up, then >= min_iters and (budget or max_iters)."""
        for _ in range(warmup):
            fn()
        wall, cpu = [], []
        start = time.perf_counter()
        while True:
            t0, c0 = time.perf_counter(), time.thread_time()
            fn()
            cpu.append((time.thread_time() - c0) * 1e3)
            wall.append((time.perf_counter() - t0) * 1e3)
            n = len(wall)
            if n >= min_iters and (time.perf_counter() - start >= budget or n >= max_iters):
                return stats(wall, cpu)

    def time_train(step_fn):
        for _ in range(train_warmup):
            step_fn()
        wall, cpu = [], []
        for _ in range(train_steps):
            t0, c0 = time.perf_counter(), time.thread_time()
            step_fn()
            cpu.append((time.thread_time() - c0) * 1e3)
            wall.append((time.perf_counter() - t0) * 1e3)
        return stats(wall, cpu), sum(wall) / 1e3

    def build(case):
        if case["policy"] == "act":
            return ActNet(case["net"], case["tokens"])
        if case["policy"] == "coa":
            return CoaNet(case["net"], case["tokens"])
        if case["net"]["kind"] != "transformer":
            raise SystemExit(f"{case['id']}: unsupported net kind {case['net']['kind']}")
        return TransformerForDiffusion(case["net"], case["shape"])

    results = []
    mismatch = False
    for case in spec["cases"]:
        cid = case["id"]
        model = build(case)
        n_params = sum(p.numel() for p in model.parameters())
        ok = n_params == case["param_count"]
        mismatch |= not ok
        print(
            f"torch_reference: {cid}: PyTorch {n_params} params, segbench {case['param_count']}"
            f" ({'match' if ok else 'MISMATCH'})",
            flush=True,
        )
        if args.check:
            continue
        bs = int(case["train_batch"])
        total = train_warmup + train_steps
        opt, sched = make_optimizer(model, case["optim"], total)
        params = [p for p in model.parameters()]
        pool = max(4 * bs, 256)
        max_grad_norm = case["optim"].get("max_grad_norm")

        def optimise(loss):
            # One optimisation step as segbench's Optimizer::backward_step: read the loss
            # (segbench reports it), backward, clip the global norm when set, AdamW, schedule.
            loss.item()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if max_grad_norm:
                torch.nn.utils.clip_grad_norm_(params, max_grad_norm)
            opt.step()
            sched.step()

        if case["policy"] == "act":
            tok = case["tokens"]
            d_obs, k = tok["obs_dim"], tok["chunk_size"]
            pdim = sum(n for (_, n) in tok["proprio"])
            obs_pool = torch.rand(pool, d_obs) * 2 - 1
            prop_pool = torch.rand(pool, pdim) * 2 - 1
            act_pool = torch.rand(pool, k, ENC_DIM) * 2 - 1
            kl_w = case["kl_weight"]

            def train_step():
                idx = torch.randint(0, pool, (bs,))
                obs, prop, act = obs_pool[idx], prop_pool[idx], act_pool[idx]
                mu, logvar = model.encode(prop, act)
                z = mu + (0.5 * logvar).exp() * torch.randn_like(mu)
                pred = model.decode(obs, z)
                l1 = (pred - act).abs().mean()
                kl = (-0.5 * (1 + logvar - mu.pow(2) - logvar.exp()).sum(-1)).mean()
                loss = l1 + kl_w * kl
                optimise(loss)

        elif case["policy"] == "coa":
            tok = case["tokens"]
            d_obs, n, heads = tok["obs_dim"], tok["chain_len"], case["net"]["mtp_heads"]
            obs_pool = torch.rand(pool, d_obs) * 2 - 1
            prop_pool = torch.rand(pool, ENC_DIM) * 2 - 1
            seq_pool = torch.rand(pool, n, ENC_DIM) * 2 - 1
            tgt_pool = torch.rand(pool, n, heads, ENC_DIM) * 2 - 1
            # Valid prefixes of random length, as padded segments give.
            lens = torch.randint(1, n + 1, (pool, 1, 1, 1))
            pos = torch.arange(n).view(1, n, 1, 1) + torch.arange(heads).view(1, 1, heads, 1)
            mask_pool = (pos < lens).float()
            lw = case["latent_weight"]
            d_model = case["net"]["hidden_dim"]

            def train_step():
                idx = torch.randint(0, pool, (bs,))
                obs, prop, seq = obs_pool[idx], prop_pool[idx], seq_pool[idx]
                tgt, mask = tgt_pool[idx], mask_pool[idx]
                x = model.teacher_forced(model.encode(obs, prop), seq)
                valid = mask.sum().clamp(min=1.0)
                l_act = ((model.action_head(x) - tgt).abs() * mask).sum() / (valid * ENC_DIM)
                l_lat = ((x - model.action_embed(tgt)).abs() * mask).sum() / (valid * d_model)
                loss = l_act + lw * l_lat
                optimise(loss)

        else:
            ddim = Ddim(case["diffusion"])
            sh = case["shape"]
            t_len, a_dim, c_dim = sh["horizon"], sh["action_dim"], sh["cond_dim"]
            x_pool = torch.rand(pool, t_len, a_dim) * 2 - 1
            c_pool = torch.rand(pool, c_dim) * 2 - 1
            ema_params = [p.detach().clone() for p in params] if case["use_ema"] else None
            n_update = [0]

            def train_step():
                idx = torch.randint(0, pool, (bs,))
                x0, cond = x_pool[idx], c_pool[idx]
                kk = torch.randint(0, ddim.k, (bs,))
                eps = torch.randn_like(x0)
                a = ddim.ac[kk].view(bs, 1, 1)
                xk = a.sqrt() * x0 + (1 - a).sqrt() * eps
                loss = F.mse_loss(model(xk, kk.float(), cond), eps)
                optimise(loss)
                if ema_params is not None:
                    decay = ema_decay(case["ema"], n_update[0])
                    n_update[0] += 1
                    with torch.no_grad():
                        torch._foreach_mul_(ema_params, decay)
                        torch._foreach_add_(ema_params, params, alpha=1 - decay)

        model.train()
        step_stats, secs = time_train(train_step)
        train = {
            "batch": bs,
            "step": step_stats,
            "samples_per_s": train_steps * bs / max(secs, 1e-12),
        }
        print(
            f"torch_reference: {cid}: train b{bs} {step_stats['mean_ms']:.1f} ms/step"
            f" ({train['samples_per_s']:.0f} samples/s)",
            flush=True,
        )

        model.eval()
        inference = []
        for w in case["workloads"]:
            for b in spec["batches"]:
                with torch.inference_mode():
                    if w["kind"] == "act_decode":
                        obs = torch.rand(b, case["tokens"]["obs_dim"]) * 2 - 1
                        z = torch.zeros(b, case["net"]["latent_dim"])

                        def predict():
                            model.decode(obs, z)

                    elif w["kind"] == "coa_chain":
                        obs = torch.rand(b, case["tokens"]["obs_dim"]) * 2 - 1
                        prop = torch.rand(b, ENC_DIM) * 2 - 1

                        def predict():
                            model.chain(obs, prop)

                    elif w["kind"] == "dp_sample":
                        cond = torch.rand(b, c_dim) * 2 - 1

                        def predict():
                            x = torch.randn(b, t_len, a_dim)
                            ddim.sample(lambda x, t: model(x, t, cond), x, w["sampling_steps"])

                    elif w["kind"] == "segdiff_dte":
                        cond = torch.rand(b, c_dim) * 2 - 1
                        cond2 = torch.cat([cond, cond])
                        buf = torch.rand(b, t_len, a_dim) * 2 - 1

                        def predict():
                            inv = ddim.invert(
                                lambda x, t: model(x, t, cond), buf, w["inversion_steps"]
                            )
                            x = torch.cat([torch.randn(b, t_len, a_dim), inv])
                            ddim.sample(lambda x, t: model(x, t, cond2), x, w["sampling_steps"])

                    else:
                        raise SystemExit(f"{cid}: unknown workload kind {w['kind']}")
                    st = time_calls(predict)
                inference.append({"workload": w["key"], "batch": b, "stats": st})
                print(
                    f"torch_reference: {cid} {w['key']} b{b}: {st['mean_ms']:.2f} ms"
                    f" mean over {st['n']}",
                    flush=True,
                )
        results.append(
            {"id": cid, "param_count": n_params, "train": train, "inference": inference}
        )

    if args.check:
        sys.exit(1 if mismatch else 0)
    out = {
        "torch_version": torch.__version__,
        "threads": torch.get_num_threads(),
        "python": platform.python_version(),
        "notes": notes,
        "cases": results,
    }
    tmp = args.out + ".tmp"
    with open(tmp, "w") as fh:
        json.dump(out, fh, indent=2)
    os.replace(tmp, args.out)


if __name__ == "__main__":
    main()

"""SA-MoE forward overhead vs one dense HF Llama forward over the same sequence.

Measures, interleaved in one process (median of repeats): the SA-MoE forward of two experts routed
in the ELLSA block pattern, the dense HF ``LlamaModel`` forward over the same T, and the authors'
"every expert on every token, then slice" reference. Same for a training step (forward + backward).
Then three rows of other families, each pair against the dense HF model of its second (majority)
expert: a Llama + Gemma pair (one SDPA call, two softmax scales folded into q), a Llama +
Mistral pair with a sliding window of T/4 (an explicit windowed mask), and a Llama + Gemma2 pair
(soft-capped logits: the eager fallback, against HF's eager Gemma2, which has no SDPA path).
Prints ``samoe_over_dense`` / ``reference_over_dense`` ratios; last line ``name: value``.

    python benchmarks/forward_overhead.py [--seq 1024] [--repeats 7] [--threads 2] [--no-rows]
"""

from __future__ import annotations

import argparse
import statistics
import time

import torch
import torch.nn.functional as F
from transformers import (
    Gemma2Config,
    Gemma2Model,
    GemmaConfig,
    GemmaModel,
    LlamaConfig,
    LlamaModel,
    MistralConfig,
    MistralModel,
)

from sa_moe.model import Expert, SAMoE
from sa_moe.model.attention import apply_rope


def ellsa_route(T: int) -> torch.Tensor:
    """One 1 s block: <bos> 5 <eos> | <boi> 64 <eoi> x2 | <bot> 8 <eot> | <boa> 30 <eoa>."""
    block = [0] * 7 + [1] * 66 * 2 + [0] * 10 + [1] * 32
    reps = T // len(block) + 1
    return torch.tensor((block * reps)[:T])[None]


def reference(experts, ids, route):
    """Every expert on every token; K/V of each token from its routed expert; slice outputs."""
    B, T = ids.shape
    pos = torch.arange(T)[None]
    hs = [e.embed_tokens(ids) for e in experts]
    rope = [e.rotary(hs[i], pos) for i, e in enumerate(experts)]
    sel = route[:, None, :, None]
    for li in range(len(experts[0].layers)):
        qs, ks, vs = [], [], []
        for i, e in enumerate(experts):
            layer = e.layers[li]
            at = layer.self_attn
            x = layer.input_layernorm(hs[i])
            q = at.q_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            k = at.k_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            v = at.v_proj(x).view(B, T, -1, at.head_dim).transpose(1, 2)
            cos, sin = (r[:, None] for r in rope[i])
            qs.append(apply_rope(q, cos, sin)), ks.append(apply_rope(k, cos, sin)), vs.append(v)
        k = torch.where(sel == 0, ks[0], ks[1])
        v = torch.where(sel == 0, vs[0], vs[1])
        new = []
        for i, e in enumerate(experts):
            layer = e.layers[li]
            a = F.scaled_dot_product_attention(qs[i], k, v, is_causal=True, enable_gqa=True)
            h = hs[i] + layer.self_attn.o_proj(a.transpose(1, 2).reshape(B, T, -1))
            new.append(h + layer.mlp(layer.post_attention_layernorm(h)))
        hs = new
    return [e.norm(hs[i])[route == i] for i, e in enumerate(experts)]


def timeit(fn, sink):
    t0 = time.perf_counter()
    out = fn()
    sink.append(time.perf_counter() - t0)
    return out


def family_rows(cfg: dict, ids: torch.Tensor, route: torch.Tensor, repeats: int) -> dict:
    """{row: (samoe ms, dense ms, train samoe ms, train dense ms)} for the other families."""
    T = ids.shape[1]
    speech = Expert.from_config("speech", LlamaConfig(**cfg, rope_theta=500000.0))
    gemma = dict(cfg, head_dim=cfg["hidden_size"] // cfg["num_attention_heads"])
    pairs = {
        "gemma_llama": (GemmaConfig(**gemma), GemmaModel),
        "windowed_mistral": (MistralConfig(**cfg, sliding_window=T // 4), MistralModel),
        "gemma2_softcap": (
            Gemma2Config(**gemma, sliding_window=T // 4, query_pre_attn_scalar=48),
            Gemma2Model,
        ),
    }
    rows = {}
    for row, (hf_cfg, dense_cls) in pairs.items():
        action = Expert.from_config("action", hf_cfg)
        model = SAMoE([speech, action])
        dense_cfg = hf_cfg.__class__(**hf_cfg.to_dict())
        dense_cfg._attn_implementation = action.architecture.attn_implementation
        dense = dense_cls(dense_cfg).float()
        runs = {
            "samoe": lambda m=model: m(ids, route, return_logits=False).hidden_states,
            "dense": lambda d=dense: [d(input_ids=ids).last_hidden_state],
        }
        fwd = {k: [] for k in runs}
        train = {k: [] for k in runs}
        with torch.no_grad():
            for fn in runs.values():
                fn()
            for _ in range(repeats):
                for k, fn in runs.items():
                    timeit(fn, fwd[k])
        for p in list(model.parameters()) + list(dense.parameters()):
            p.requires_grad_(True)
        for _ in range(repeats):
            for k, fn in runs.items():
                t0 = time.perf_counter()
                sum(o.float().pow(2).mean() for o in fn()).backward()
                train[k].append(time.perf_counter() - t0)
            model.zero_grad(set_to_none=True)
            dense.zero_grad(set_to_none=True)
        med = {k: statistics.median(v) * 1e3 for k, v in fwd.items()}
        medt = {k: statistics.median(v) * 1e3 for k, v in train.items()}
        rows[row] = (med["samoe"], med["dense"], medt["samoe"], medt["dense"])
    return rows


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--seq", type=int, default=1024)
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--no-rows", action="store_true", help="skip the other families' rows")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    cfg = dict(
        vocab_size=1024,
        hidden_size=512,
        num_hidden_layers=8,
        num_attention_heads=8,
        num_key_value_heads=4,
        intermediate_size=1408,
        max_position_embeddings=4096,
    )
    speech = Expert.from_config("speech", LlamaConfig(**cfg, rope_theta=500000.0))
    action = Expert.from_config("action", LlamaConfig(**cfg, rope_theta=1e6))
    model = SAMoE([speech, action])
    dense = LlamaModel(LlamaConfig(**cfg, attn_implementation="sdpa")).float()
    T = args.seq
    ids = torch.randint(0, 1024, (1, T))
    route = ellsa_route(T)
    print(
        f"config: hidden 512, 8 layers, 8 heads / 4 KV, mlp 1408, T={T}, batch 1, fp32, "
        f"threads={args.threads}; route: {int((route == 0).sum())} speech / "
        f"{int((route == 1).sum())} action tokens"
    )

    runs = {
        "samoe": lambda: model(ids, route, return_logits=False).hidden_states,
        "dense": lambda: [dense(input_ids=ids).last_hidden_state],
        "reference": lambda: reference(list(model.experts), ids, route),
    }
    fwd = {k: [] for k in runs}
    train = {k: [] for k in runs}
    with torch.no_grad():
        for fn in runs.values():
            fn()  # warm-up
        for _ in range(args.repeats):
            for k, fn in runs.items():
                timeit(fn, fwd[k])
    for p in list(model.parameters()) + list(dense.parameters()):
        p.requires_grad_(True)

    def step(fn):
        def run():
            outs = fn()
            sum(o.float().pow(2).mean() for o in outs).backward()

        return run

    for fn in runs.values():
        step(fn)()
    for _ in range(args.repeats):
        for k, fn in runs.items():
            timeit(step(fn), train[k])
        model.zero_grad(set_to_none=True)
        dense.zero_grad(set_to_none=True)

    med = {k: statistics.median(v) * 1e3 for k, v in fwd.items()}
    medt = {k: statistics.median(v) * 1e3 for k, v in train.items()}
    print("forward ms (median): " + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))
    print("train step ms (median): " + ", ".join(f"{k} {v:.1f}" for k, v in medt.items()))
    print(f"reference_over_dense: {med['reference'] / med['dense']:.3f}")
    print(f"train_reference_over_dense: {medt['reference'] / medt['dense']:.3f}")
    print(f"train_samoe_over_dense: {medt['samoe'] / medt['dense']:.3f}")
    if not args.no_rows:
        for row, (s, d, ts, td) in family_rows(cfg, ids, route, args.repeats).items():
            print(
                f"{row}: forward ms samoe {s:.1f} dense {d:.1f}; train step ms samoe {ts:.1f} "
                f"dense {td:.1f}"
            )
            print(f"{row}_over_dense: {s / d:.3f}")
            print(f"train_{row}_over_dense: {ts / td:.3f}")
    print(f"samoe_over_dense: {med['samoe'] / med['dense']:.3f}")


if __name__ == "__main__":
    main()

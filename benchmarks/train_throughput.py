"""Training throughput: SA-MoE (two experts, LoRA on q/k/v) vs one dense HF model, and stage 2.

One training step = forward + cross-entropy + backward + AdamW step, over ``--tokens`` tokens
(``--batch`` sequences). Measured side by side in one process (steps interleaved, median):

- ``samoe``: two experts of the size's speech LLM geometry (one Llama config, two seeds) routed in
  the ELLSA block pattern (``forward_overhead.ellsa_route``), LoRA (rank ``size.lora_rank``, q/k/v,
  dropout 0.05) on both, as stage 2;
- ``dense``: one HF ``LlamaForCausalLM`` of the same config, with the same LoRA, over the same
  tokens: the ratio is SA-MoE's routing + joint-attention overhead alone;
- ``stage2``: the real ``experiment=ellsa`` at ``--size`` (speech and action experts of their own
  widths) with the stage-2 recipe's LoRA and trainable kinds (``train=small_stage2``; ``tiny`` at
  size=tiny), the experts' kinds only. Token ids only: the speech front end (encoder + adapter,
  5 embeddings per block) is not run.

What trains in ``samoe``/``dense``: ``--trainable all`` (default, as the small recipes: base,
embeddings and LoRA) or ``lora`` (the paper's stage 2). Timing runs at each ``--threads`` count.
Peak memory: a fresh process per model (one thread) runs 3 steps while a thread samples its RSS
from ``/proc/self/statm`` every 2 ms; reported is the peak minus the RSS before the first step
(activations, gradients, AdamW state and allocator slack; not the weights, not the imports).
Last line: ``train_step_samoe_over_dense: X`` (time per step) at the thread count that
``threads=auto`` takes on this host (``sa_moe.runtime.threads``: 1 on up to 4 cores, as the trainer's
``train.threads=auto``), or the largest measured one when that count is not in ``--threads``.
At 1 thread the ratio is taken from process CPU time (``time.process_time``), which equals the
wall time on a quiet host and does not count the time a neighbour process holds the core: on a
shared 2-core host wall times (the 2-thread column most) swing with other processes' load.

    python benchmarks/train_throughput.py [--size tiny|small] [--tokens 2048] [--steps N]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import torch
from forward_overhead import ellsa_route
from omegaconf import OmegaConf
from transformers import AutoConfig

from sa_moe.builders import experiment
from sa_moe.conf import compose
from sa_moe.model import Expert, SAMoE, apply_lora, set_trainable
from sa_moe.model.lora import EXPERT_KINDS
from sa_moe.runtime.threads import streaming_threads

MODELS = ("samoe", "dense", "stage2")


@dataclass
class Bench:
    """One model ready to train: ``step()`` runs forward + backward + AdamW step, returns loss."""

    name: str
    step: Callable[[], float]
    params: int
    trainable: int
    what: str


def _inputs(tokens: int, batch: int, vocab: int) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """ids, route (ELLSA block pattern per row) and next-token labels, each [batch, tokens/batch]."""
    if tokens % batch:
        raise SystemExit(f"--tokens {tokens} is not a multiple of --batch {batch}")
    seq = tokens // batch
    g = torch.Generator().manual_seed(0)
    ids = torch.randint(0, vocab, (batch, seq), generator=g)
    route = ellsa_route(seq).expand(batch, seq).contiguous()
    labels = torch.cat([ids[:, 1:], torch.full((batch, 1), -100)], 1)
    return ids, route, labels


def _optimizer(module: torch.nn.Module) -> torch.optim.Optimizer:
    params = [p for p in module.parameters() if p.requires_grad]
    return torch.optim.AdamW(params, lr=1e-4, betas=(0.9, 0.95), weight_decay=0.0)


def _count(module: torch.nn.Module) -> tuple[int, int]:
    ps = {id(p): p for p in module.parameters()}.values()
    return sum(p.numel() for p in ps), sum(p.numel() for p in ps if p.requires_grad)


def _train_all_or_lora(module: torch.nn.Module, trainable: str) -> None:
    for name, p in module.named_parameters():
        p.requires_grad_(trainable == "all" or "lora_" in name)


def build(name: str, size: str, tokens: int, batch: int, trainable: str) -> Bench:
    """The model ``name`` (one of ``MODELS``) with its optimiser and fixed inputs."""
    cfg = compose(["experiment=ellsa", f"size={size}"])
    rank = int(cfg.size.lora_rank)
    lora = dict(r=rank, alpha=rank, dropout=0.05)
    if name in ("samoe", "dense"):
        hf = OmegaConf.to_container(cfg.size.models.speech_llm, resolve=True)
        model_type, seed = hf.pop("model_type"), int(hf.pop("seed"))
        hf_cfg = AutoConfig.for_model(model_type, **hf)
        ids, route, labels = _inputs(tokens, batch, hf_cfg.vocab_size)
        if name == "samoe":
            experts = [
                apply_lora(Expert.from_config(n, hf_cfg, seed=seed + i), **lora)
                for i, n in enumerate(("speech", "action"))
            ]
            model = SAMoE(experts).train()
            _train_all_or_lora(model, trainable)
            opt = _optimizer(model)

            def run() -> torch.Tensor:
                return model(ids, route, labels=labels).loss

            what = f"2 x {model_type} {hf_cfg.hidden_size}, LoRA r={rank} q/k/v"
        else:
            expert = apply_lora(Expert.from_config("dense", hf_cfg, seed=seed), **lora)
            model = expert.hf_model.train()
            _train_all_or_lora(model, trainable)
            opt = _optimizer(model)

            def run() -> torch.Tensor:
                return model(input_ids=ids, labels=ids).loss  # HF shifts the labels itself

            what = f"HF {type(model).__name__} {hf_cfg.hidden_size}, LoRA r={rank} q/k/v"
        note = f"trains {trainable}"
    else:
        recipe = "small_stage2" if size == "small" else "tiny"
        system = experiment(
            "ellsa",
            size=size,
            overrides=[f"train={recipe}"],
            parts=("model", "tokenizers", "encoders", "modalities", "layout"),
        )
        for e in system.experts.values():
            node = system.cfg.experts[e.name].lora
            apply_lora(
                e,
                r=int(node.rank),
                alpha=float(node.alpha),
                dropout=float(node.dropout),
                target_modules=list(node.target_modules),
            )
        kinds = [k for k in system.cfg.train.trainable if k in EXPERT_KINDS]
        model = system.model.train()
        set_trainable(model, {e: kinds for e in model.names})
        opt = _optimizer(model)
        vocab = min(e.vocab_size for e in model.experts)
        ids, route, labels = _inputs(tokens, batch, vocab)

        def run() -> torch.Tensor:
            return model(ids, route, labels=labels).loss

        widths = "/".join(str(e.hidden_size) for e in model.experts)
        what = f"ellsa size={size} ({widths}), train={recipe}"
        note = "trains " + ",".join(kinds) + " (front end not run)"

    def step() -> float:
        opt.zero_grad(set_to_none=True)
        loss = run()
        loss.backward()
        opt.step()
        return float(loss.detach())

    total, train = _count(model)
    return Bench(name, step, total, train, f"{what}; {note}")


def _rss() -> int:
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * os.sysconf("SC_PAGE_SIZE")


def peak_memory(name: str, size: str, tokens: int, batch: int, trainable: str) -> dict:
    """In this (fresh) process: build ``name``, run 3 steps, return the RSS growth in bytes."""
    torch.set_num_threads(1)
    bench = build(name, size, tokens, batch, trainable)
    before, peak, done = _rss(), [0], threading.Event()

    def sample() -> None:
        while not done.is_set():
            peak[0] = max(peak[0], _rss())
            time.sleep(0.002)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    for _ in range(3):
        bench.step()
    done.set()
    sampler.join()
    return {"name": name, "before": before, "peak": max(peak[0], _rss()) - before}


def _memory_in_child(name: str, args: argparse.Namespace) -> dict:
    cmd = [sys.executable, __file__, "--memory-of", name, *_common(args)]
    out = subprocess.run(cmd, capture_output=True, text=True, check=False)
    if out.returncode != 0:
        raise SystemExit(f"memory run of {name!r} failed:\n{out.stderr[-2000:]}")
    return json.loads(out.stdout.strip().splitlines()[-1])


def _common(args: argparse.Namespace) -> list[str]:
    return [
        f"--size={args.size}",
        f"--tokens={args.tokens}",
        f"--batch={args.batch}",
        f"--trainable={args.trainable}",
    ]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--size", choices=("tiny", "small"), default="small")
    ap.add_argument("--tokens", type=int, default=2048, help="tokens per step (all sequences)")
    ap.add_argument("--batch", type=int, default=2, help="sequences per step")
    ap.add_argument("--steps", type=int, default=5, help="timed steps per model and thread count")
    ap.add_argument("--threads", default="1,2", help="comma-separated torch thread counts")
    ap.add_argument("--trainable", choices=("all", "lora"), default="all")
    ap.add_argument("--no-memory", action="store_true", help="skip the per-model memory runs")
    ap.add_argument("--memory-of", choices=MODELS, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.memory_of:
        print(
            json.dumps(
                peak_memory(args.memory_of, args.size, args.tokens, args.batch, args.trainable)
            )
        )
        return
    threads = sorted({int(t) for t in args.threads.split(",")})

    t0 = time.perf_counter()
    benches = {n: build(n, args.size, args.tokens, args.batch, args.trainable) for n in MODELS}
    build_s = time.perf_counter() - t0
    seq = args.tokens // args.batch
    route = ellsa_route(seq)
    print(
        f"size={args.size}, {args.tokens} tokens per step ({args.batch} x {seq}), fp32, "
        f"route per row: {int((route == 0).sum())} speech / {int((route == 1).sum())} action "
        f"tokens; {args.steps} timed steps after 1 warm-up, interleaved; build {build_s:.1f} s"
    )
    for b in benches.values():
        print(f"  {b.name:7s} {b.what}")

    wall: dict[tuple[str, int], list[float]] = {}
    cpu: dict[tuple[str, int], list[float]] = {}
    for n in threads:
        torch.set_num_threads(n)
        for b in benches.values():
            b.step()  # warm-up at this thread count
        for _ in range(args.steps):
            for b in benches.values():
                t, c = time.perf_counter(), time.process_time()
                b.step()
                wall.setdefault((b.name, n), []).append(time.perf_counter() - t)
                cpu.setdefault((b.name, n), []).append(time.process_time() - c)
    memory = {} if args.no_memory else {n: _memory_in_child(n, args) for n in MODELS}

    def med(table: dict[tuple[str, int], list[float]], name: str, n: int) -> float:
        return statistics.median(table[(name, n)])

    cols = [f"ms/step @{n}t" for n in threads] + [f"tokens/s @{n}t" for n in threads]
    cols += ["cpu ms/step @1t"] if 1 in threads else []
    cols += ["peak mem MB"]
    print()
    print("| model | params (trainable) | " + " | ".join(cols) + " |")
    print("|" + "---|" * (2 + len(cols)))
    for b in benches.values():
        row = [f"{med(wall, b.name, n) * 1e3:.0f}" for n in threads]
        row += [f"{args.tokens / med(wall, b.name, n):.0f}" for n in threads]
        row += [f"{med(cpu, b.name, 1) * 1e3:.0f}"] if 1 in threads else []
        row += [f"{memory[b.name]['peak'] / 2**20:.0f}" if memory else "-"]
        print(
            f"| {b.name} | {b.params / 1e6:.2f}M ({b.trainable / 1e6:.2f}M) | "
            + " | ".join(row)
            + " |"
        )
    print()
    for n in threads:
        r = med(wall, "samoe", n) / med(wall, "dense", n)
        print(f"threads={n}: samoe/dense time per step (wall) {r:.3f}")
    if 1 in threads:
        r = med(cpu, "samoe", 1) / med(cpu, "dense", 1)
        print(f"threads=1: samoe/dense time per step (process CPU time) {r:.3f}")
    if memory:
        print(f"peak memory samoe/dense: {memory['samoe']['peak'] / memory['dense']['peak']:.3f}")
    # the basis of the last line: threads=auto's count; at 1 thread CPU time (= wall time on a
    # quiet host, without the time a neighbour holds the core)
    auto = streaming_threads("auto")
    if auto == 1 and 1 in threads:
        table, n, why = cpu, 1, "threads=1 (threads=auto on this host), process CPU time"
    elif auto in threads:
        table, n, why = wall, auto, f"threads={auto} (threads=auto on this host), wall time"
    else:
        table, n, why = wall, threads[-1], f"threads={threads[-1]} (the most measured), wall time"
    print(f"stage2 (size={args.size}) time per step: {med(table, 'stage2', n):.2f} s")
    print(f"(stage2 and the last line at {why})")
    print(f"train_step_samoe_over_dense: {med(table, 'samoe', n) / med(table, 'dense', n):.3f}")


if __name__ == "__main__":
    main()

"""Tokenizer throughput and compression on CPU (one thread).

FAST: fitted on scripted TabletopEnv trajectories (all 40 tasks, 10 Hz, sliding 10-step windows,
quantile-normalised), evaluated on held-out initial states: tokens per chunk, compression ratio
(DCT coefficients per token), round-trip error and encode+decode chunks/s; the same on smooth
synthetic chunks for comparison. VQ: encode images/s at 64 and 128 px for our VQ-VAE (default
config) and for Emu3's VQ-VAE at its full-size config (random weights; speed only).

    .venv/bin/python benchmarks/codec_speed.py [--quick]
"""

from __future__ import annotations

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import torch  # noqa: E402

from sa_moe.plugins.action import FastActionTokenizer, QuantileNormalizer, action_chunks  # noqa: E402

T = 10


def tabletop_trajectories(seeds: range) -> list[np.ndarray]:
    """Scripted tabletop actions at 10 Hz (the recipe the shipped FAST tokenizer was fitted on)."""
    from sa_moe.assets.regenerate import tabletop_action_trajectories

    return tabletop_action_trajectories(seeds, action_repeat=2)


def smooth_chunks(n: int, seed: int, D: int = 7) -> np.ndarray:
    rng = np.random.default_rng(seed)
    t = np.linspace(0.0, 1.0, T)[None, :, None]
    a, b = rng.uniform(-0.5, 0.5, (n, 1, D)), rng.uniform(-0.4, 0.4, (n, 1, D))
    f, p = rng.uniform(0.1, 1.0, (n, 1, D)), rng.uniform(0, 2 * np.pi, (n, 1, D))
    return a + b * np.sin(2 * np.pi * f * t + p)


def fast_row(name: str, train: np.ndarray, test: np.ndarray, scale: float) -> dict:
    tok = FastActionTokenizer.fit(train, scale=scale, vocab_size=1024)
    t0 = time.perf_counter()
    ids = [tok.encode(c) for c in test]
    dec = [tok.decode(i, T, test.shape[2]) for i in ids]
    dt = time.perf_counter() - t0
    lens = np.array([len(i) for i in ids])
    err = np.abs(np.stack(dec) - test)
    return {
        "name": name,
        "train": len(train),
        "test": len(test),
        "vocab": tok.vocab_size,
        "tokens": lens.mean(),
        "ratio": T * test.shape[2] / lens.mean(),
        "max_err": err.max(),
        "rmse": float(np.sqrt((err**2).mean())),
        "cps": len(test) / dt,
    }


def vq_rate(tok, size: int, batch: int, reps: int) -> float:
    x = np.random.default_rng(0).integers(0, 256, (batch, size, size, 3), dtype=np.uint8)
    tok.encode(x[:1])  # warm-up
    t0 = time.perf_counter()
    for _ in range(reps):
        tok.encode(x)
    return batch * reps / (time.perf_counter() - t0)


def main() -> None:
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true", help="fewer episodes and repetitions")
    a = p.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)

    n_seeds = 4 if a.quick else 10
    t0 = time.perf_counter()
    train_traj = tabletop_trajectories(range(0, n_seeds))
    test_traj = tabletop_trajectories(range(40, 40 + max(2, n_seeds // 3)))
    print(
        f"recorded {len(train_traj)} + {len(test_traj)} scripted tabletop episodes "
        f"({sum(map(len, train_traj + test_traj))} actions at 10 Hz) in "
        f"{time.perf_counter() - t0:.1f}s"
    )
    norm = QuantileNormalizer.fit(np.concatenate(train_traj), gripper_dim=6)
    train = np.concatenate([action_chunks(norm.normalize(t), T) for t in train_traj])
    test = np.concatenate([action_chunks(norm.normalize(t), T) for t in test_traj])
    rows = [
        fast_row("tabletop scale 10", train, test, 10),
        fast_row("tabletop scale 50", train, test, 50),
        fast_row("smooth synthetic scale 10", smooth_chunks(4000, 0), smooth_chunks(1000, 1), 10),
    ]
    print(
        f"\nFAST (T={T}, D=7, vocab 1024)  train/test chunks  vocab  tokens/chunk  "
        "coeffs/token  max|err|  rmse  enc+dec chunks/s"
    )
    for r in rows:
        print(
            f"  {r['name']:<27} {r['train']:>6}/{r['test']:<6} {r['vocab']:>5} "
            f"{r['tokens']:>12.1f} {r['ratio']:>13.2f} {r['max_err']:>9.4f} {r['rmse']:>6.4f} "
            f"{r['cps']:>10.0f}"
        )

    from sa_moe.plugins.vision import Emu3ImageTokenizer, VQImageTokenizer

    ours = VQImageTokenizer.from_config()
    reps = 2 if a.quick else 5
    print("\nVQ encode, images/s (CPU, 1 thread)")
    ours64 = vq_rate(ours, 64, 32, reps)
    ours128 = vq_rate(ours, 128, 16, reps)
    print(
        f"  ours (codebook 256, 32 ch)  64px -> 8x8: {ours64:8.1f}   128px -> 16x16: {ours128:8.1f}"
    )
    emu3 = Emu3ImageTokenizer.from_config()  # full-size Emu3 VQ config, random weights
    e64 = vq_rate(emu3, 64, 1, 1)
    e128 = vq_rate(emu3, 128, 1, 1)
    print(f"  Emu3 VQ-VAE (full config)   64px -> 8x8: {e64:8.2f}   128px -> 16x16: {e128:8.2f}")
    print(f"  ratio ours/Emu3 at 128px: {ours128 / e128:.0f}x")
    print(f"fast_tabletop_coeffs_per_token: {rows[0]['ratio']:.2f}")


if __name__ == "__main__":
    main()

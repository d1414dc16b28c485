"""Train our VQ-VAE on rendered tabletop frames and report reconstruction error.

``python -m sa_moe.plugins.vision.train_vqvae --size 64 --steps 1500 --out runs/vq64`` renders
frames (scripted ``TabletopEnv`` episodes by default), trains, prints the report (held-out MSE against the per-pixel mean-image baseline) and
saves the tokenizer with the report in its ``config.json``. ``train_vqvae`` is the same as a
function for the CLI or tests.
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import asdict, dataclass

import numpy as np
import torch

from sa_moe.plugins.vision.vqvae import VQImageTokenizer, VQVAEConfig, images_to_pixels


@dataclass
class VQTrainReport:
    """Reconstruction error in [0, 1] pixel units (mean over pixels and channels)."""

    image_size: int
    steps: int
    seconds: float
    train_frames: int
    eval_frames: int
    eval_mse: float
    baseline_mse: float  # predicting the per-pixel mean training image for every frame
    codebook_usage: float  # fraction of codes used on the eval frames

    def __str__(self) -> str:
        return (
            f"VQ-VAE {self.image_size}px, {self.steps} steps in {self.seconds:.1f}s on "
            f"{self.train_frames} frames: eval MSE {self.eval_mse:.5f} vs mean-image baseline "
            f"{self.baseline_mse:.5f} ({self.baseline_mse / max(self.eval_mse, 1e-12):.1f}x "
            f"better), codebook usage {self.codebook_usage:.0%}"
        )


def mean_image_baseline_mse(train: np.ndarray, eval_frames: np.ndarray) -> float:
    """MSE of predicting the per-pixel mean of train [N, H, W, 3] for every eval frame."""
    mean = train.astype(np.float64).mean(0) / 255.0
    return float(((eval_frames.astype(np.float64) / 255.0 - mean) ** 2).mean())


def reconstruction_mse(tok: VQImageTokenizer, frames: np.ndarray, batch: int = 64) -> float:
    """MSE of encode -> decode on uint8 frames [N, H, W, 3], in [0, 1] pixel units."""
    total = 0.0
    for i in range(0, len(frames), batch):
        x = frames[i : i + batch]
        rec = tok.reconstruct(x).astype(np.float64) / 255.0
        total += float(((rec - x.astype(np.float64) / 255.0) ** 2).sum())
    return total / frames.size


def train_vqvae(
    train: np.ndarray,
    eval_frames: np.ndarray,
    config: VQVAEConfig | None = None,
    *,
    steps: int = 1500,
    batch_size: int = 32,
    lr: float = 2e-3,
    seed: int = 0,
    log_every: int = 0,
) -> tuple[VQImageTokenizer, VQTrainReport]:
    """Train on uint8 frames train [N, H, W, 3]; evaluate on eval_frames [M, H, W, 3].

    Adam with cosine decay; the codebook is initialised from encoder outputs of the first batch.
    """
    if train.ndim != 4 or train.dtype != np.uint8 or eval_frames.shape[1:] != train.shape[1:]:
        raise ValueError(
            f"train_vqvae: need uint8 frames [N, H, W, 3] with matching eval frames, got "
            f"{train.shape} {train.dtype} and {eval_frames.shape}"
        )
    torch.manual_seed(seed)
    rng = np.random.default_rng(seed)
    tok = VQImageTokenizer.from_config(config or VQVAEConfig())
    model = tok.model
    data = torch.from_numpy(train)
    t0 = time.perf_counter()
    with torch.no_grad():
        first = images_to_pixels(data[rng.choice(len(data), min(len(data), 256), replace=False)])
        z = model.encoder(first).permute(0, 2, 3, 1).reshape(-1, model.config.code_dim)
        pick = z[torch.randperm(z.shape[0])[: model.config.codebook_size]]
        k = pick.shape[0]
        model.quantizer.embed[:k] = pick
        model.quantizer.embed_sum[:k] = pick
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(steps, 1))
    model.train()
    for step in range(steps):
        idx = torch.from_numpy(rng.integers(0, len(data), batch_size))
        x = images_to_pixels(data[idx])
        if rng.random() < 0.5:  # horizontal flips: cheap augmentation
            x = x.flip(-1)
        _, loss, _ = model(x)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        if log_every and (step + 1) % log_every == 0:
            print(f"step {step + 1}/{steps} loss {loss.item():.5f}")
    model.eval()
    seconds = time.perf_counter() - t0
    used = torch.unique(tok.encode(eval_frames)).numel()
    report = VQTrainReport(
        image_size=int(train.shape[1]),
        steps=steps,
        seconds=seconds,
        train_frames=len(train),
        eval_frames=len(eval_frames),
        eval_mse=reconstruction_mse(tok, eval_frames),
        baseline_mse=mean_image_baseline_mse(train, eval_frames),
        codebook_usage=used / tok.codebook_size,
    )
    return tok, report


def main(argv: list[str] | None = None) -> VQTrainReport:
    """CLI: render frames, train, report, save."""
    from sa_moe.plugins.vision.frames import render_tabletop_frames, tabletop_env_frames

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--size", type=int, default=64, help="frame size in pixels (64 or 128)")
    p.add_argument(
        "--source",
        choices=("tabletop", "procedural"),
        default="tabletop",
        help="TabletopEnv scripted episodes, or random procedural scenes",
    )
    p.add_argument("--frames", type=int, default=2000, help="training frames to render")
    p.add_argument("--eval-frames", type=int, default=200)
    p.add_argument("--steps", type=int, default=1500)
    p.add_argument("--batch-size", type=int, default=32)
    p.add_argument("--lr", type=float, default=2e-3)
    p.add_argument("--codebook-size", type=int, default=256)
    p.add_argument("--channels", type=int, default=32)
    p.add_argument("--threads", type=int, default=1, help="torch CPU threads")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--out", default=None, help="directory to save the trained tokenizer")
    a = p.parse_args(argv)
    torch.set_num_threads(a.threads)
    if a.source == "tabletop":
        # held out: other initial states (seeds 25..) of the same tasks
        train = tabletop_env_frames(a.frames, a.size, seed=a.seed)
        held_out = tabletop_env_frames(a.eval_frames, a.size, seed=a.seed + 25)
    else:
        train = render_tabletop_frames(a.frames, a.size, seed=a.seed)
        held_out = render_tabletop_frames(a.eval_frames, a.size, seed=a.seed + 10_000)
    cfg = VQVAEConfig(codebook_size=a.codebook_size, channels=a.channels)
    tok, report = train_vqvae(
        train,
        held_out,
        cfg,
        steps=a.steps,
        batch_size=a.batch_size,
        lr=a.lr,
        seed=a.seed,
        log_every=max(a.steps // 10, 1),
    )
    print(report)
    if a.out:
        tok.save_pretrained(a.out, extra={"train_report": asdict(report)})
        print(json.dumps({"saved": a.out}))
    return report


if __name__ == "__main__":
    main()

"""Regenerate the shipped default tokenizers and QA table (seeded, deterministic on CPU).

``python -m sa_moe.assets.regenerate --what qa|vqvae|fast|text|units|all`` writes

- ``sa_moe/assets/corpus/qa.tsv``: the spoken-QA table of ``sa_moe.tasks.qa_corpus`` (``all``
  writes it before the text tokenizer, which is trained on it);
- ``sa_moe/assets/tokenizer/``: the byte-level BPE text tokenizer trained on ``sa_moe/assets/corpus``
  (the installed corpus, also under ``--out``);
- ``sa_moe/assets/vqvae_tabletop64/``: our ``VQImageTokenizer`` (codebook 256, 32 channels, 64 px ->
  8x8 = 64 ids per image) trained on frames of both ``TabletopEnv`` cameras (``agentview`` and
  ``robot0_eye_in_hand``) of scripted episodes; evaluated on held-out initial states against the
  mean-image baseline. Same as ``python -m sa_moe.plugins.vision.train_vqvae`` with the arguments
  in ``VQVAE_ARGS``.
- ``sa_moe/assets/fast_tabletop/``: a ``FastActionTokenizer`` (scale 10, vocab up to 1024) with its
  ``QuantileNormalizer`` (q01/q99, gripper dim 6 binarised), fitted on sliding 10-step chunks
  [10, 7] of scripted ``TabletopEnv`` trajectories at 10 Hz (``action_repeat=2`` of the 20 Hz
  control: the 1 s block layout's 10 actions per block), seeds 0..39 of every task; evaluated on
  seeds 40..49.
- ``sa_moe/assets/speech_units/``: the speech output's 512 units at 25 Hz, k-means over 4-frame
  log-mel vectors of espeak-ng renders of the training answers by the model's voice
  (``sa_moe.plugins.speech_out.units.build_default_units``); evaluated on validation answers.

- ``sa_moe/assets/checkpoints/ellsa-tiny/`` (``--what checkpoint``, not part of ``all``: it trains):
  the shipped trained default, the export of ``sa-moe pipeline`` with
  ``sa_moe.assets.trained.SHIPPED_RUN``, with its test-split metrics.

Each folder gets a ``README.md`` with the command and the measured numbers.
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np

from sa_moe.assets import CORPUS, FAST, TEXT_TOKENIZER, VQVAE, assets_root

VQVAE_DIRNAME = VQVAE
FAST_DIRNAME = FAST
SEED = 0
# python -m sa_moe.plugins.vision.train_vqvae <VQVAE_ARGS> --out DIR
VQVAE_ARGS = (
    "--size 64 --source tabletop --frames 6000 --eval-frames 400 --steps 2000 "
    "--batch-size 32 --lr 2e-3 --codebook-size 256 --channels 32 --threads 1 --seed 0"
)
FAST_HORIZON = 10  # actions per 1 s block at 10 Hz
FAST_ACTION_REPEAT = 2  # 20 Hz control -> 10 Hz actions
FAST_SCALE = 10.0
FAST_VOCAB = 1024
FAST_TRAIN_SEEDS = range(0, 40)
FAST_EVAL_SEEDS = range(40, 50)
GRIPPER_DIM = 6


def data_dir() -> Path:
    """The package's ``sa_moe/assets`` folder (where the shipped defaults live)."""
    return assets_root()


def default_vqvae_dir() -> Path:
    """``sa_moe/assets/vqvae_tabletop64``: the shipped default image tokenizer."""
    return data_dir() / VQVAE_DIRNAME


def default_fast_dir() -> Path:
    """``sa_moe/assets/fast_tabletop``: the shipped default action tokenizer."""
    return data_dir() / FAST_DIRNAME


# -- VQ-VAE ----------------------------------------------------------------------------------
CAMERAS = ("agentview", "robot0_eye_in_hand")
FRESH_SEED = 41  # an initial state neither default was trained on


def every_task_frames(
    seed: int = FRESH_SEED, *, size: int = 64, max_steps: int = 12, every: int = 2
) -> dict[str, np.ndarray]:
    """Frames of both cameras from the start of a scripted episode of every TabletopEnv task.

    Records ``max_steps`` control steps at 10 Hz from initial state ``seed`` and keeps every
    ``every``-th observation: {camera: uint8 [40 * ceil(max_steps / 2 / every), size, size, 3]}.
    """
    from sa_moe.plugins.envs.tabletop import SUITES, TabletopEnv
    from sa_moe.plugins.envs.tabletop.suites import tasks_in_definition_order

    out: dict[str, list[np.ndarray]] = {c: [] for c in CAMERAS}
    for suite in SUITES:
        for task in tasks_in_definition_order(suite):
            env = TabletopEnv(suite, task, image_size=size, cameras=CAMERAS)
            try:
                ep = env.record(seed=seed, action_repeat=FAST_ACTION_REPEAT, max_steps=max_steps)
            finally:
                env.close()
            for c in CAMERAS:
                out[c].append(ep.frames[c][::every])
    return {c: np.concatenate(v) for c, v in out.items()}


def vqvae_camera_eval(tok, frames: dict[str, np.ndarray]) -> dict[str, dict[str, float]]:
    """Per camera (and pooled): reconstruction MSE and the MSE of those frames' own mean image."""
    from sa_moe.plugins.vision.train_vqvae import mean_image_baseline_mse, reconstruction_mse

    sets = {**frames, "both": np.concatenate(list(frames.values()))}
    return {
        name: {
            "frames": len(f),
            "mse": reconstruction_mse(tok, f),
            "mean_image_mse": mean_image_baseline_mse(f, f),
        }
        for name, f in sets.items()
    }


def build_vqvae(out: str | Path | None = None) -> dict:
    """Train the default VQ-VAE into out (default ``default_vqvae_dir()``); returns its report."""
    from sa_moe.plugins.vision.train_vqvae import main as train_main

    d = Path(out) if out is not None else default_vqvae_dir()
    report = asdict(train_main([*VQVAE_ARGS.split(), "--out", str(d)]))
    write_vqvae_readme(d)
    return report


def write_vqvae_readme(d: Path) -> None:
    """Evaluate the tokenizer saved in d on every task's fresh frames and write d/README.md."""
    from sa_moe.plugins.vision import VQImageTokenizer

    report = json.loads((d / "config.json").read_text())["train_report"]
    cams = vqvae_camera_eval(VQImageTokenizer.from_pretrained(d), every_task_frames())
    rows = "\n".join(
        f"| {name} ({r['frames']} frames) | {r['mse']:.5f} | {r['mean_image_mse']:.5f} | "
        f"{r['mean_image_mse'] / r['mse']:.1f}x |"
        for name, r in cams.items()
    )
    size_kb = (d / "model.safetensors").stat().st_size / 1024
    ratio = report["baseline_mse"] / report["eval_mse"]
    (d / "README.md").write_text(
        f"""# vqvae_tabletop64: the embedded default image tokenizer

`VQImageTokenizer` (sa_moe.plugins.vision.vqvae), codebook 256, code dim 32, 32 channels,
3 stride-2 downsamplings: a 64x64 RGB frame -> 8x8 = 64 ids in [0, 256). Load it with
`VQImageTokenizer.default()` (registered as tokenizer `default_vqvae`).

Trained on {report["train_frames"]} frames of scripted `TabletopEnv` episodes: every suite and
task, both cameras (`agentview_image` and `robot0_eye_in_hand_image`), 10 Hz, initial states
from seed 0 on; {report["steps"]} Adam steps of batch 32 on one CPU thread
({report["seconds"]:.0f} s). Held out: {report["eval_frames"]} frames of initial states from
seed 25 on.

| held-out frames | MSE ([0, 1] pixels) |
|---|---|
| VQ-VAE encode -> decode | {report["eval_mse"]:.5f} |
| mean training image (baseline) | {report["baseline_mse"]:.5f} |

{ratio:.1f}x below the baseline; codebook usage on the held-out frames
{report["codebook_usage"]:.0%}. `model.safetensors` is {size_kb:.0f} KiB; `config.json` holds
the sizes and this training report.

Every one of the 40 tasks, initial state {FRESH_SEED} (seen by neither default), the first
frames of each scripted episode; baseline: the mean image of those very frames (an oracle, harder
to beat than the training mean):

| camera | VQ-VAE MSE | own-mean-image MSE | ratio |
|---|---|---|---|
{rows}

Reproduce (deterministic on CPU, seeded; the weights come out bit-identical):

    python -m sa_moe.assets.regenerate --what vqvae

which runs

    python -m sa_moe.plugins.vision.train_vqvae {VQVAE_ARGS} --out sa_moe/assets/{VQVAE_DIRNAME}
"""
    )


# -- FAST ------------------------------------------------------------------------------------
def tabletop_action_trajectories(
    seeds: Sequence[int], action_repeat: int = FAST_ACTION_REPEAT
) -> list[np.ndarray]:
    """Scripted-expert actions of every TabletopEnv suite and task for the given initial states.

    Returns float64 arrays [L, 7] at ``20 / action_repeat`` Hz (episodes shorter than the FAST
    horizon are dropped).
    """
    from sa_moe.plugins.envs.tabletop import SUITES, TabletopEnv
    from sa_moe.plugins.envs.tabletop.suites import tasks_in_definition_order

    out = []
    for suite in SUITES:
        for task in tasks_in_definition_order(suite):
            env = TabletopEnv(suite, task, image_size=None)
            try:
                for s in seeds:
                    ep = env.record(seed=int(s), action_repeat=action_repeat)
                    if ep.steps >= FAST_HORIZON:
                        out.append(np.asarray(ep.actions, dtype=np.float64))
            finally:
                env.close()
    return out


def tabletop_chunks(trajectories: Sequence[np.ndarray], normalizer) -> np.ndarray:
    """Normalised sliding 10-step windows (stride 1) of trajectories: [N, 10, 7]."""
    from sa_moe.plugins.action import action_chunks

    return np.concatenate(
        [action_chunks(normalizer.normalize(t), FAST_HORIZON, stride=1) for t in trajectories]
    )


@dataclass
class FastDefaultReport:
    """Held-out numbers of the default FAST tokenizer (errors in normalised units unless raw)."""

    train_episodes: int
    eval_episodes: int
    train_chunks: int
    eval_chunks: int
    vocab_size: int
    alphabet_size: int
    min_token: int
    max_token: int
    tokens_per_chunk_mean: float
    tokens_per_chunk_max: int
    max_abs_err: float
    rmse: float
    rounding_bound: float  # 0.5 * sqrt(T) / scale
    raw_max_abs_err_arm: float  # dims 0..5 after unnormalize
    gripper_sign_agreement: float  # binarised gripper vs the sign of the recorded command
    seconds: float


def build_fast(out: str | Path | None = None) -> FastDefaultReport:
    """Fit the default FAST tokenizer into out (default ``default_fast_dir()``); returns its report."""
    from sa_moe.plugins.action import FastActionTokenizer, QuantileNormalizer, action_chunks

    t0 = time.perf_counter()
    d = Path(out) if out is not None else default_fast_dir()
    train_traj = tabletop_action_trajectories(FAST_TRAIN_SEEDS)
    eval_traj = tabletop_action_trajectories(FAST_EVAL_SEEDS)
    norm = QuantileNormalizer.fit(
        np.concatenate(train_traj), gripper_dim=GRIPPER_DIM, binarize_gripper=True
    )
    train = tabletop_chunks(train_traj, norm)
    test = tabletop_chunks(eval_traj, norm)
    tok = FastActionTokenizer.fit(train, scale=FAST_SCALE, vocab_size=FAST_VOCAB, normalizer=norm)
    ids = [tok.encode(c) for c in test]
    dec = np.stack([tok.decode(i, FAST_HORIZON, test.shape[2], strict=True) for i in ids])
    err = np.abs(dec - test)
    raw_test = np.concatenate([action_chunks(t, FAST_HORIZON) for t in eval_traj])  # [N, 10, 7]
    raw_dec = norm.unnormalize(dec)
    raw_clipped = np.clip(raw_test, norm.q01, norm.q99)  # normalise clips to the quantiles
    arm = slice(0, GRIPPER_DIM)
    grip = np.where(raw_test[..., GRIPPER_DIM] > 0, 1.0, -1.0)
    lens = np.array([len(i) for i in ids])
    report = FastDefaultReport(
        train_episodes=len(train_traj),
        eval_episodes=len(eval_traj),
        train_chunks=len(train),
        eval_chunks=len(test),
        vocab_size=tok.vocab_size,
        alphabet_size=tok.alphabet_size,
        min_token=tok.min_token,
        max_token=tok.max_token,
        tokens_per_chunk_mean=float(lens.mean()),
        tokens_per_chunk_max=int(lens.max()),
        max_abs_err=float(err.max()),
        rmse=float(np.sqrt((err**2).mean())),
        rounding_bound=0.5 * np.sqrt(FAST_HORIZON) / FAST_SCALE,
        raw_max_abs_err_arm=float(np.abs(raw_dec[..., arm] - raw_clipped[..., arm]).max()),
        gripper_sign_agreement=float((raw_dec[..., GRIPPER_DIM] == grip).mean()),
        seconds=time.perf_counter() - t0,
    )
    tok.save_pretrained(d)
    (d / "fit_report.json").write_text(json.dumps(asdict(report), indent=2))
    r = report
    vocab_note = (
        "filled"
        if r.vocab_size == FAST_VOCAB
        else f"BPE found too few repeated pairs for {FAST_VOCAB}"
    )
    (d / "README.md").write_text(
        f"""# fast_tabletop: the embedded default action tokenizer

`FastActionTokenizer` (sa_moe.plugins.action.fast, DCT + BPE) with its `QuantileNormalizer`
(q01/q99 per dimension, gripper dim {GRIPPER_DIM} binarised to +-1 on unnormalize), for chunks
T={FAST_HORIZON}, D=7: 1 s of 10 Hz actions, one block of the 1 s layout. Scale {FAST_SCALE:g},
requested vocab {FAST_VOCAB}. Load it with `FastActionTokenizer.default()` (registered as
tokenizer `default_fast`).

Fitted on {r.train_chunks} sliding 10-step windows (stride 1) of {r.train_episodes} scripted
`TabletopEnv` episodes: every suite and task, initial states
{FAST_TRAIN_SEEDS.start}..{FAST_TRAIN_SEEDS.stop - 1}, `record(action_repeat=2)` (the 20 Hz
control held for 2 steps: 10 Hz actions, as in benchmarks/codec_speed.py). Held out:
{r.eval_chunks} windows of {r.eval_episodes} episodes with initial states
{FAST_EVAL_SEEDS.start}..{FAST_EVAL_SEEDS.stop - 1}.

| | value |
|---|---|
| achieved vocab size ({vocab_note}) | {r.vocab_size} |
| base alphabet (coefficients {r.min_token}..{r.max_token}) | {r.alphabet_size} |
| tokens per chunk, held out: mean / max | {r.tokens_per_chunk_mean:.2f} / {r.tokens_per_chunk_max} |
| DCT coefficients per token (70 / mean) | {70 / r.tokens_per_chunk_mean:.2f} |
| round trip, normalised units: max abs err / RMSE | {r.max_abs_err:.4f} / {r.rmse:.4f} |
| rounding bound 0.5 * sqrt(T) / scale | {r.rounding_bound:.4f} |
| raw arm dims 0..5 (vs the q01/q99-clipped command): max abs err | {r.raw_max_abs_err_arm:.4f} |
| binarised gripper == sign of the recorded command | {r.gripper_sign_agreement:.2%} |

`fit_report.json` holds the same numbers. Reproduce (deterministic, seeded, about 35 s):

    python -m sa_moe.assets.regenerate --what fast
"""
    )
    return report


def main(argv: list[str] | None = None) -> None:
    """CLI: regenerate the shipped default tokenizers and the QA table."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument(
        "--what",
        choices=("qa", "text", "vqvae", "fast", "units", "all", "checkpoint"),
        default="all",
        help="all: the tokenizers and the QA table; checkpoint (not in all: it trains, about an "
        "hour on 2 cores): the shipped trained default, sa_moe/assets/trained.py",
    )
    p.add_argument(
        "--work",
        default="runs/regenerate/ellsa-tiny",
        help="--what checkpoint: the pipeline's run directory (resumable)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="parent folder to write into instead of sa_moe/assets (gets corpus/qa.tsv, "
        "tokenizer/, vqvae_tabletop64/, fast_tabletop/ and speech_units/; the text tokenizer is "
        "still trained on the installed corpus)",
    )
    a = p.parse_args(argv)
    root = Path(a.out) if a.out else data_dir()
    if a.what in ("qa", "all"):
        from sa_moe.tasks.qa_corpus import write_tsv

        (root / CORPUS).mkdir(parents=True, exist_ok=True)
        print(f"wrote {write_tsv(root / CORPUS / 'qa.tsv')}")
    if a.what in ("text", "all"):
        from sa_moe.plugins.text.tokenizer import train_default_text_tokenizer

        tok = train_default_text_tokenizer(root / TEXT_TOKENIZER)
        print(f"wrote {root / TEXT_TOKENIZER} (vocab {tok.vocab_size})")
    if a.what in ("fast", "all"):
        r = build_fast(root / FAST_DIRNAME)
        print(json.dumps({"fast": asdict(r)}, indent=2))
    if a.what in ("vqvae", "all"):
        build_vqvae(root / VQVAE_DIRNAME)  # train_vqvae prints its report and the folder
    if a.what in ("units", "all"):
        from sa_moe.plugins.speech_out.units import UNITS_ASSET, build_default_units

        r = build_default_units(root / UNITS_ASSET)
        print(json.dumps({"units": asdict(r)}, indent=2))
    if a.what == "checkpoint":
        from sa_moe.assets.trained import build_shipped

        print(f"wrote {build_shipped(root, Path(a.work))}")


if __name__ == "__main__":
    main()

"""Streaming speech encoder vs re-encoding the whole utterance every block, and TTS speed.

The released ELLSA code re-encodes the whole utterance at every block; ours carries the encoder
state, so block k costs only block k's frames. Per encoder (Mamba and causal Transformer), this
times the front end + encoder for one 1 s block at block 10 and block 30 of a stream of real
synthesized speech, streaming (fbank push + encoder.step) vs re-encoding blocks 1..k, and prints
the ratio. Then espeak-ng synthesis speed in seconds of speech per second.

    python benchmarks/speech_encoder.py [--preset small|tiny|paper] [--device cpu|cuda]
"""

from __future__ import annotations

import argparse
import statistics
import time

import numpy as np
import torch

from sa_moe.plugins.speech.audio import chunk_blocks
from sa_moe.plugins.speech.features import LogMelFbank, StreamingFbank
from sa_moe.plugins.speech.mamba import build_mamba_encoder
from sa_moe.plugins.speech.transformer import build_causal_transformer_encoder
from sa_moe.plugins.speech.tts import EspeakSynthesizer

SENTENCES = [
    "Pick up the black bowl between the plate and the ramekin and place it on the plate.",
    "Open the top drawer of the cabinet and put the bowl inside.",
    "What is the capital of France, and how many people live there?",
    "Turn on the stove and put the moka pot on it.",
    "Stop what you are doing and put the cream cheese in the basket instead.",
    "Tell me a short story about a robot that learns to listen while it works.",
]
BLOCKS = (10, 30)


def sync(device: str) -> None:
    if device == "cuda":
        torch.cuda.synchronize()


def speech_stream(synth: EspeakSynthesizer, seconds: int) -> np.ndarray:
    """At least `seconds` of real synthesized speech (sentences by different speakers)."""
    parts, total, i = [], 0, 0
    while total < seconds * 16000:
        a = synth.synthesize(SENTENCES[i % len(SENTENCES)], seed=i)
        parts.append(a)
        total += a.size
        i += 1
    return np.concatenate(parts)[: seconds * 16000]


@torch.no_grad()
def time_streaming(encoder, fbank, blocks: torch.Tensor, device: str, repeats: int) -> list[float]:
    """Median seconds per block index over `repeats` full streaming passes."""
    per_block: list[list[float]] = [[] for _ in range(len(blocks))]
    for _ in range(repeats):
        stream, state = StreamingFbank(fbank), encoder.init_state(1)
        for k, block in enumerate(blocks):
            sync(device)
            t = time.perf_counter()
            feats = stream.push(block[None])
            out, state = encoder.step(feats, state)
            sync(device)
            per_block[k].append(time.perf_counter() - t)
            assert out.shape[1] == 25
    return [statistics.median(ts) for ts in per_block]


@torch.no_grad()
def time_reencode(encoder, fbank, blocks: torch.Tensor, k: int, device: str, repeats: int) -> float:
    """Median seconds to encode blocks 1..k from scratch (the released code's way, at block k)."""
    audio = blocks[:k].reshape(1, -1)
    ts = []
    for _ in range(repeats):
        sync(device)
        t = time.perf_counter()
        out = encoder(fbank(audio))
        sync(device)
        ts.append(time.perf_counter() - t)
        assert out.shape[1] == 25 * k
    return statistics.median(ts)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", default="small", choices=["tiny", "small", "paper"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    torch.set_num_threads(1)
    torch.manual_seed(0)
    device = args.device

    synth = EspeakSynthesizer(cache=False)
    audio = speech_stream(synth, max(BLOCKS))
    blocks = chunk_blocks(audio, 1.0).to(device)
    fbank = LogMelFbank().to(device)
    tr_preset = {"tiny": "tiny", "small": "small", "paper": "large"}[args.preset]
    encoders = {
        f"mamba_streaming[{args.preset}]": build_mamba_encoder(args.preset),
        f"causal_transformer[{tr_preset}]": build_causal_transformer_encoder(
            tr_preset, chunk_size=25
        ),
    }
    print(
        f"device={device} threads={torch.get_num_threads()} stream={blocks.shape[0]} s of espeak speech"
    )
    print(f"{'encoder':34s} {'block':>5s} {'stream ms':>10s} {'re-encode ms':>13s} {'ratio':>7s}")
    ratios: dict[str, float] = {}
    for name, enc in encoders.items():
        enc = enc.to(device).eval()
        n_params = sum(p.numel() for p in enc.parameters()) / 1e6
        time_reencode(enc, fbank, blocks, 2, device, 1)  # warm-up
        stream = time_streaming(enc, fbank, blocks, device, args.repeats)
        for k in BLOCKS:
            re = time_reencode(enc, fbank, blocks, k, device, args.repeats)
            ratio = re / stream[k - 1]
            ratios[f"{name.split('[')[0]}_block{k}"] = ratio
            print(f"{name:34s} {k:5d} {stream[k - 1] * 1e3:10.2f} {re * 1e3:13.2f} {ratio:6.1f}x")
        print(f"  ({n_params:.1f} M parameters; streaming per-block median over all blocks: "
              f"{statistics.median(stream) * 1e3:.2f} ms)")  # fmt: skip

    texts = [s for s in SENTENCES for _ in range(3)]
    t = time.perf_counter()
    speech = sum(synth.synthesize(text, seed=i).size for i, text in enumerate(texts)) / 16000
    wall = time.perf_counter() - t
    print(
        f"espeak synthesis: {speech:.1f} s of speech in {wall:.2f} s -> {speech / wall:.0f} s of speech per second"
    )
    for key, value in ratios.items():
        print(f"{key}_reencode_over_stream: {value:.1f}")
    print(f"mamba_stream_speedup_at_block30: {ratios['mamba_streaming_block30']:.1f}")


if __name__ == "__main__":
    main()

"""The speech front end: log-mel features + streaming encoder + frame-concat MLP adapter.

(Not an "expert": in sa-moe that word means an ``Expert`` LLM only.) ELLSA's speech expert is an LLM (Llama-3.1-8B-Instruct) fed by a streaming speech encoder through
a 2-layer MLP adapter. `SpeechFrontEnd` owns the audio side and, optionally, the core's `Expert`
(the LLM) whose embedding space the adapter maps into, with the speech boundary tokens added to
its vocabulary. It exposes what the sequence builder and the duplex runtime need:

- `block_embeddings(audio_chunk)` -> `[n_emb, hidden]`: the embeddings of one time block of a
  live stream (stateful: conv, SSM / KV and fbank state carry over; `reset()` starts over);
- `utterance_embeddings(audio)` -> `[n_blocks * n_emb, hidden]`: the same numbers for a whole
  recording at once (training), the last partial block padded with silence as a live stream
  would deliver it.

Block arithmetic (`SpeechBlockSpec`): 1 s = 16000 samples = 100 fbank frames = 25 encoder frames
= 5 embeddings of 5 concatenated frames; 0.48 s = 7680 = 48 = 12 = 2 embeddings of 6 frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from sa_moe.errors import SaMoeError
from sa_moe.plugins.speech.adapter import FrameConcatAdapter, StreamingFrameConcat
from sa_moe.plugins.speech.audio import SAMPLE_RATE, AudioError, check_audio, chunk_blocks
from sa_moe.plugins.speech.features import LogMelFbank, StreamingFbank

SPEECH_BOUNDARY_TOKENS: tuple[str, str] = ("<|speech_start|>", "<|speech_end|>")
"""The paper's `<bos>`/`<eos>` around a block's speech embeddings (names of `sa_moe.sequence.tokens`)."""


class SpeechLayoutError(SaMoeError, ValueError):
    """A block duration / embedding budget that the 100 Hz -> 25 Hz pipeline cannot produce exactly."""


@dataclass(frozen=True)
class SpeechBlockSpec:
    """How one time block of audio maps to speech embeddings."""

    block_seconds: float = 1.0
    embeddings_per_block: int = 5
    sample_rate: int = SAMPLE_RATE
    hop_length: int = 160  # fbank hop (10 ms)
    subsampling: int = 4  # encoder frame = 4 fbank frames (25 Hz)

    def __post_init__(self) -> None:
        samples = Fraction(str(self.block_seconds)) * self.sample_rate
        frame_samples = self.hop_length * self.subsampling
        if samples.denominator != 1 or samples % frame_samples:
            raise SpeechLayoutError(
                f"a {self.block_seconds} s block is {float(samples) / frame_samples:g} encoder frames at "
                f"{self.sample_rate / frame_samples:g} Hz; the block must be a whole number of encoder "
                f"frames: use a multiple of {frame_samples / self.sample_rate:g} s (e.g. 1.0 or 0.48)"
            )
        enc = int(samples) // frame_samples
        if self.embeddings_per_block < 1 or enc % self.embeddings_per_block:
            raise SpeechLayoutError(
                f"{enc} encoder frames per {self.block_seconds} s block cannot be split into "
                f"{self.embeddings_per_block} embeddings of equal size; use a divisor of {enc}"
            )

    @property
    def block_samples(self) -> int:
        """Samples per block (16000 for 1 s, 7680 for 0.48 s)."""
        return int(Fraction(str(self.block_seconds)) * self.sample_rate)

    @property
    def feature_frames(self) -> int:
        """Fbank frames per block (100 / 48)."""
        return self.block_samples // self.hop_length

    @property
    def encoder_frames(self) -> int:
        """Encoder frames per block (25 / 12)."""
        return self.feature_frames // self.subsampling

    @property
    def segment(self) -> int:
        """Encoder frames concatenated into one embedding (5 / 6)."""
        return self.encoder_frames // self.embeddings_per_block


ONE_SECOND = SpeechBlockSpec(1.0, 5)
"""The paper's 1 s layout: 5 speech embeddings per block."""
HALF_SECOND = SpeechBlockSpec(0.48, 2)
"""The paper's 0.48 s layout: 2 speech embeddings per block."""


class SpeechFrontEnd(nn.Module):
    """Audio -> speech-expert embeddings: fbank -> streaming encoder -> concat + MLP adapter.

    Args:
        encoder: a streaming speech encoder (`forward`, `init_state`, `step`, `output_dim`), e.g.
            `MambaStreamingEncoder` or `CausalTransformerEncoder`.
        block: the block arithmetic (`ONE_SECOND`, `HALF_SECOND` or a `SpeechBlockSpec`).
        expert: the LLM (`sa_moe.model.Expert`) the embeddings feed; its hidden size is the
            adapter's output size and it receives the speech boundary tokens.
        hidden_size: the adapter's output size when no `expert` is given.
        adapter_hidden: the adapter's inner width (default: the output size).
        freeze_encoder: training stages 1-2 keep the encoder frozen (the adapter trains).
    """

    def __init__(
        self,
        encoder: nn.Module,
        *,
        block: SpeechBlockSpec = ONE_SECOND,
        expert: nn.Module | None = None,
        hidden_size: int | None = None,
        adapter_hidden: int | None = None,
        freeze_encoder: bool = True,
        fbank: LogMelFbank | None = None,
    ) -> None:
        super().__init__()
        if expert is not None:
            if hidden_size is not None and hidden_size != expert.hidden_size:
                raise ValueError(
                    f"hidden_size={hidden_size} but expert {expert.name!r} has hidden size "
                    f"{expert.hidden_size}; leave hidden_size out when an expert is given"
                )
            hidden_size = expert.hidden_size
        if hidden_size is None:
            raise ValueError(
                "SpeechFrontEnd needs an expert or a hidden_size for the adapter's output"
            )
        chunk = getattr(getattr(encoder, "config", None), "chunk_size", None)
        if chunk is not None and block.encoder_frames % chunk:
            raise SpeechLayoutError(
                f"encoder attention chunk_size {chunk} does not divide the {block.encoder_frames} "
                f"encoder frames of a {block.block_seconds} s block, so a block's frames would wait "
                f"for the next block; set chunk_size to a divisor of {block.encoder_frames}"
            )
        if getattr(encoder, "subsampling", block.subsampling) != block.subsampling:
            raise SpeechLayoutError(
                f"encoder subsamples by {encoder.subsampling}, the block spec assumes {block.subsampling}"
            )
        self.block = block
        self.encoder = encoder
        self.fbank = fbank or LogMelFbank()
        self.adapter = FrameConcatAdapter(
            encoder.output_dim, block.segment, adapter_hidden or hidden_size, hidden_size
        )
        # referenced, not owned: the LLM's parameters belong to the SAMoE model that joins it, so
        # SpeechFrontEnd.parameters() (encoder + adapter) never duplicates them
        self._expert = (expert,)
        self.boundary_ids: dict[str, int] = {}
        if expert is not None:
            self.boundary_ids = expert.add_special_tokens(list(SPEECH_BOUNDARY_TOKENS))
        self._encoder_frozen = False
        self.freeze_encoder(freeze_encoder)
        self._stream: dict[str, Any] | None = None

    @property
    def expert(self) -> nn.Module | None:
        """The LLM expert the embeddings feed (not a submodule: SAMoE owns its parameters)."""
        return self._expert[0]

    @property
    def hidden_size(self) -> int:
        """Width of the produced embeddings (the LLM's hidden size)."""
        return self.adapter.output_dim

    @property
    def encoder_frozen(self) -> bool:
        """Whether the encoder is frozen (stages 1-2)."""
        return self._encoder_frozen

    def freeze_encoder(self, frozen: bool = True) -> None:
        """Freeze (no grad, eval mode) or unfreeze the encoder; the adapter stays trainable."""
        self._encoder_frozen = frozen
        self.encoder.requires_grad_(not frozen)
        if frozen:
            self.encoder.eval()

    def train(self, mode: bool = True) -> SpeechFrontEnd:
        """Like `nn.Module.train`, but a frozen encoder stays in eval mode."""
        super().train(mode)
        if self._encoder_frozen:
            self.encoder.eval()
        return self

    def _encode(self, feats: torch.Tensor, state: Any | None) -> tuple[torch.Tensor, Any]:
        with torch.set_grad_enabled(torch.is_grad_enabled() and not self._encoder_frozen):
            if state is None:
                return self.encoder(feats), None
            return self.encoder.step(feats, state)

    # ---- streaming ---------------------------------------------------------------------------
    def reset(self, batch_size: int = 1) -> None:
        """Start new streams (drops all carried fbank, encoder and concatenation state)."""
        fbank = StreamingFbank(self.fbank)
        self._stream = {
            "batch": batch_size,
            "fbank": fbank,
            "encoder": self.encoder.init_state(batch_size),
            "concat": StreamingFrameConcat(self.block.segment),
            "blocks": 0,
        }

    @property
    def blocks_seen(self) -> int:
        """Blocks consumed since the last `reset()`."""
        return 0 if self._stream is None else self._stream["blocks"]

    def _check_block(self, audio: torch.Tensor | np.ndarray) -> torch.Tensor:
        x = torch.as_tensor(np.asarray(audio) if isinstance(audio, np.ndarray) else audio)
        shape = tuple(x.shape)
        x = x[None] if x.ndim == 1 else x
        n = self.block.block_samples
        if x.ndim != 2 or x.shape[-1] != n:
            raise AudioError(
                f"a speech block must be [{n}] or [batch, {n}] samples ({self.block.block_seconds} s at "
                f"{self.block.sample_rate} Hz), got shape {shape}; cut the stream with "
                f"chunk_blocks(audio, {self.block.block_seconds}) (it pads the last block with zeros)"
            )
        for i, row in enumerate(x):
            check_audio(
                row, self.block.sample_rate, allow_silence=True, name=f"speech block (stream {i})"
            )
        return x.to(self.fbank.mel_filters.device, torch.float32)

    def block_embeddings(self, audio_chunk: torch.Tensor | np.ndarray) -> torch.Tensor:
        """Embeddings of the next block of the stream.

        Args:
            audio_chunk: `[block_samples]` (one stream) or `[B, block_samples]`, float in [-1, 1].

        Returns:
            `[embeddings_per_block, hidden]` (or `[B, embeddings_per_block, hidden]`): exactly the
            rows `utterance_embeddings` gives for this block of the whole stream.
        """
        squeeze = torch.as_tensor(audio_chunk).ndim == 1
        x = self._check_block(audio_chunk)
        if self._stream is None:
            self.reset(x.shape[0])
        st = self._stream
        if st["batch"] != x.shape[0]:
            raise ValueError(
                f"the stream was started with batch size {st['batch']}, this block has {x.shape[0]}; "
                "call reset(batch_size) first"
            )
        feats = st["fbank"].push(x)
        frames, st["encoder"] = self._encode(feats, st["encoder"])
        frames = st["concat"].push(frames)
        emb = self.adapter(frames)
        if emb.shape[1] != self.block.embeddings_per_block:  # the block arithmetic guarantees it
            raise RuntimeError(
                f"block {st['blocks']} produced {emb.shape[1]} embeddings instead of "
                f"{self.block.embeddings_per_block} ({feats.shape[1]} fbank frames)"
            )
        st["blocks"] += 1
        return emb[0] if squeeze else emb

    # ---- whole utterances --------------------------------------------------------------------
    def utterance_embeddings(
        self, audio: torch.Tensor | np.ndarray, *, check: bool = True
    ) -> torch.Tensor:
        """Embeddings of whole recordings, as if streamed block by block.

        Args:
            audio: `[samples]` or `[B, samples]` (rows right-padded with zeros to one length).
            check: run the audio checks (NaN/inf, range, silence) on each row.

        Returns:
            `[n_blocks * embeddings_per_block, hidden]` (or with a leading `B`), where
            `n_blocks = ceil(samples / block_samples)`: the last partial block is padded with
            silence, as a live stream delivers it.
        """
        if isinstance(audio, str | Path):
            raise AudioError(
                f"audio is the path {str(audio)!r}, not a waveform; read it first with "
                "sa_moe.plugins.speech.audio.read_wav(path)"
            )
        if not isinstance(audio, torch.Tensor):
            audio = np.asarray(audio)
        kind = (
            ("c" if audio.is_complex() else "f" if audio.is_floating_point() else "i")
            if isinstance(audio, torch.Tensor)
            else audio.dtype.kind
        )
        if kind not in "fiu":
            raise AudioError(
                f"audio has dtype {audio.dtype}; pass a real float waveform [samples] or "
                "[B, samples] in [-1, 1] (read a file with sa_moe.plugins.speech.audio.read_wav)"
            )
        x = torch.as_tensor(
            np.asarray(audio) if isinstance(audio, np.ndarray) else audio, dtype=torch.float32
        )
        squeeze = x.ndim == 1
        x = x[None] if squeeze else x
        if x.ndim != 2:
            raise AudioError(f"audio must be [samples] or [B, samples], got shape {tuple(x.shape)}")
        if not squeeze and x.shape[1] < self.block.sample_rate // 100 < x.shape[0]:
            # many rows of under 10 ms: a [samples, channels] recording, not a batch
            raise AudioError(
                f"audio of shape {tuple(x.shape)} reads as {x.shape[0]} utterances of "
                f"{x.shape[1]} samples; a [samples, channels] recording must be mixed down to "
                "mono [samples] first (e.g. audio.mean(axis=1))"
            )
        if check:
            for i, row in enumerate(x):
                check_audio(row, self.block.sample_rate, name=f"utterance {i}")
        blocks = torch.stack([chunk_blocks(row, self.block.block_seconds).reshape(-1) for row in x])
        feats = self.fbank(blocks.to(self.fbank.mel_filters.device))
        frames, _ = self._encode(feats, None)
        emb = self.adapter(frames)
        return emb[0] if squeeze else emb

    def num_embeddings(self, num_samples: int) -> int:
        """Speech embeddings an utterance of `num_samples` gets (`ceil(blocks) * per_block`)."""
        return -(-num_samples // self.block.block_samples) * self.block.embeddings_per_block


def build_speech_frontend(
    encoder: nn.Module,
    *,
    block_seconds: float = 1.0,
    embeddings_per_block: int = 5,
    expert: nn.Module | None = None,
    hidden_size: int | None = None,
    adapter_hidden: int | None = None,
    freeze_encoder: bool = True,
) -> SpeechFrontEnd:
    """Build a `SpeechFrontEnd` for a block layout (1 s: 5 embeddings; 0.48 s: 2)."""
    return SpeechFrontEnd(
        encoder,
        block=SpeechBlockSpec(block_seconds, embeddings_per_block),
        expert=expert,
        hidden_size=hidden_size,
        adapter_hidden=adapter_hidden,
        freeze_encoder=freeze_encoder,
    )

"""The speech modality: the user's 16 kHz audio channel in, encoder embeddings out.

Pipeline: ``fbank`` (log-mel, 100 Hz) -> ``encoder`` (streaming: Mamba or causal Transformer,
state carried across blocks) -> ``adapter`` (frame concatenation + MLP into the speech expert's
width). The front end (``SpeechFrontEnd``, the ``speech_frontend`` encoder plugin) holds the
streaming state; ``reset(batch)`` starts new streams.
"""

from __future__ import annotations

import copy
from collections.abc import Sequence
from typing import Any

import numpy as np
import torch

from sa_moe.errors import StreamError
from sa_moe.modality import AUDIO, Modality, ModalityError, Pipeline, Step, StreamSource
from sa_moe.modality.base import Frozen, fingerprint
from sa_moe.sequence.layout import Segment
from sa_moe.sequence.modality import SPEECH


class SpeechModality(Modality):
    """Speech in: ``frontend.block_embeddings`` per block, ``utterance_embeddings`` to re-encode.

    frontend: ``sa_moe.plugins.speech.frontend.SpeechFrontEnd``.
    """

    spec = SPEECH

    def __init__(self, frontend: Any) -> None:
        if frontend is None:
            raise ModalityError(
                "speech modality: no front end; add `/encoder@encoders.speech_frontend: "
                "speech_frontend` and modalities.speech._refs_.frontend"
            )
        self.frontend = frontend

    @property
    def pipeline(self) -> Pipeline:
        f = self.frontend
        return Pipeline(
            (
                Step("fbank", None, None, f"{f.block.sample_rate} Hz -> log-mel 100 Hz"),
                Step("encoder", None, None, type(f.encoder).__name__),
                Step(
                    "adapter",
                    None,
                    None,
                    f"{f.block.embeddings_per_block} per block -> {f.hidden_size}",
                ),
            )
        )

    def source(self, segment: Segment) -> StreamSource | None:
        return StreamSource(AUDIO)

    def reset(self, batch_size: int) -> None:
        self.frontend.reset(batch_size)

    def get_streaming_state(self) -> Any:
        return copy.deepcopy(self.frontend._stream)

    def set_streaming_state(self, state: Any) -> None:
        self.frontend._stream = copy.deepcopy(state)

    def encode(self, segment: Segment, raw: Any, *, block: int) -> list[torch.Tensor]:
        audio = torch.as_tensor(np.asarray(raw), dtype=torch.float32)
        if audio.ndim != 2:
            raise StreamError(
                f"block {block}: audio must be [B, samples], got shape {tuple(audio.shape)}"
            )
        return list(self.frontend.block_embeddings(audio))

    def reencode(self, segment: Segment, raws: Sequence[Any]) -> list[list[torch.Tensor]]:
        """The authors' way: the whole utterance so far re-encoded, then cut per block."""
        audio = torch.cat([torch.as_tensor(np.asarray(r), dtype=torch.float32) for r in raws], 1)
        whole = self.frontend.utterance_embeddings(audio, check=False)
        n = self.frontend.block.embeddings_per_block
        return [
            [whole[i, k * n : (k + 1) * n] for i in range(whole.shape[0])] for k in range(len(raws))
        ]

    # ---- the tokenized cache --------------------------------------------------------------
    def cache_fingerprint(self, segment: Segment) -> dict[str, str]:
        """The fbank settings and block arithmetic; the encoder's weights when it is frozen (its
        outputs are cached then; otherwise only fbank frames are)."""
        f = self.frontend
        out = {"fbank": fingerprint(repr(f.fbank.config), repr(f.block))}
        if f.encoder_frozen:
            out["encoder"] = fingerprint(type(f.encoder).__name__, f.encoder)
        return out

    def frozen(self, segment: Segment, raws: Sequence[Any]) -> list[Frozen] | None:
        """One stream's blocks ``[block_samples]`` -> per block ``{"fbank": [frames, n_mels]}``
        plus ``{"encoder": [encoder_frames, dim]}`` when the encoder is frozen: the numbers
        ``block_embeddings`` computes on its way (streamed; the live stream is left as it was)."""
        f = self.frontend
        live = f._stream
        out: list[Frozen] = []
        try:
            f.reset(1)
            st = f._stream
            assert st is not None
            with torch.no_grad():
                for raw in raws:
                    x = f._check_block(torch.as_tensor(np.asarray(raw), dtype=torch.float32))
                    feats = st["fbank"].push(x)
                    parts = {"fbank": feats[0].cpu().numpy()}
                    if f.encoder_frozen:
                        frames, st["encoder"] = f._encode(feats, st["encoder"])
                        parts["encoder"] = frames[0].float().cpu().numpy()
                    out.append(parts)
        finally:
            f._stream = live
        return out

    def from_frozen(self, segment: Segment, parts: Frozen, *, block: int) -> torch.Tensor:
        """Cached features of the next block -> ``[embeddings_per_block, hidden]`` (the
        encoder's step on fbank frames when it trains, the frame concatenation and the adapter,
        which run with autograd as the caller sets it)."""
        f = self.frontend
        if f._stream is None:
            f.reset(1)
        st = f._stream
        device = f.fbank.mel_filters.device
        if "encoder" in parts:
            frames = torch.as_tensor(parts["encoder"], device=device)[None]
        else:
            feats = torch.as_tensor(parts["fbank"], device=device)[None]
            frames, st["encoder"] = f._encode(feats, st["encoder"])
        dtype = next(f.adapter.parameters()).dtype  # cached frames are float32 on disk
        emb = f.adapter(st["concat"].push(frames.to(dtype)))
        st["blocks"] += 1
        return emb[0]

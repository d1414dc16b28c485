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

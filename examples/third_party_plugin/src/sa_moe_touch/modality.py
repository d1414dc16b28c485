"""The touch modality: the gripper's force/torque series in, encoder embeddings to the touch expert.

Everything sa-moe needs to stream it is here, with no change in sa-moe:

- its spec: embeddings between ``<|touch_start|>`` and ``<|touch_end|>``, processed by the expert
  of role ``touch``;
- its stream: the observation ``key`` (config: ``robot0_gripper_force_torque``, float32
  ``[substeps, 6]`` per control step, N and N m), read as a *series*: the loop hands it every
  reading of the block's control steps, concatenated;
- its rate: taken from the env (``Env.observation_rates[key]``) when the env is built, and given
  to the encoder, which cuts a block's readings into its windows;
- its pipeline: ``fit`` (pad the block to its readings with zeros = no contact at the stream's
  start, keep the latest ones if there are more) -> ``scale`` (N / 20, N m / 2) -> ``windows``
  (mean, std, peak, change per window) -> ``mlp`` (into the touch expert's width).
"""

from __future__ import annotations

import warnings
from typing import Any

import numpy as np
import torch

from sa_moe.errors import StreamError
from sa_moe.modality import Modality, ModalityError, Pipeline, Step, StreamSource
from sa_moe.sequence.layout import Segment
from sa_moe.sequence.modality import ModalitySpec

TOUCH_START = "<|touch_start|>"
TOUCH_END = "<|touch_end|>"


class TouchModality(Modality):
    """Force/torque readings -> ``encoder`` embeddings, block by block.

    encoder: ``ForceTorqueEncoder`` (built from ``encoders.touch``); key: the observation key.
    """

    spec = ModalitySpec(
        "touch", "embeddings", TOUCH_START, TOUCH_END, unit="embeddings", role="touch"
    )

    def __init__(self, encoder: Any, key: str = "robot0_gripper_force_torque") -> None:
        if encoder is None:
            raise ModalityError("touch modality: no encoder; set modalities.touch._refs_.encoder")
        self.encoder = encoder
        self.key = key
        self._warned = False

    def bind_env(self, env: Any) -> None:
        rates = env.observation_rates
        if self.key not in rates:
            raise ModalityError(
                f"touch modality reads {self.key!r}, which env {env.name!r} does not provide as "
                f"a series (its observation_rates: {dict(rates)}); use an env with a "
                "force/torque sensor or set modalities.touch.key"
            )
        self.encoder.set_rate(float(rates[self.key]))

    @property
    def pipeline(self) -> Pipeline:
        e = self.encoder
        return Pipeline(
            (
                Step(
                    "fit",
                    None,
                    None,
                    f"{e.samples_per_block} readings per block at {e.rate_hz:g} Hz",
                ),
                Step(
                    "scale", None, None, f"N / {e.scale[0].item():g}, N m / {e.scale[-1].item():g}"
                ),
                Step("windows", None, None, f"{e.embeddings_per_block} x mean/std/peak/change"),
                Step("mlp", None, None, f"-> {e.out_dim}"),
            )
        )

    def source(self, segment: Segment) -> StreamSource | None:
        return StreamSource(self.key, series=True)

    def encode(self, segment: Segment, raw: Any, *, block: int) -> list[torch.Tensor]:
        x = np.asarray(raw, dtype=np.float32)
        if x.ndim != 3 or x.shape[-1] != self.encoder.channels:
            raise StreamError(
                f"block {block}: {self.key!r} must be [B, readings, {self.encoder.channels}], got "
                f"{tuple(x.shape)}"
            )
        n = self.encoder.samples_per_block
        if x.shape[1] != n and block > 0 and not self._warned:
            # block 0 has only the reset's reading; later a short block means the episode
            # stopped mid-block, a long one an env faster than it declared: say so, once
            warnings.warn(
                f"touch: block {block} has {x.shape[1]} readings of {self.key!r}, not {n} "
                f"({self.encoder.rate_hz:g} Hz x {self.encoder.block_seconds:g} s); missing "
                "ones are zeros, extra ones (the oldest) are dropped",
                stacklevel=2,
            )
            self._warned = True
        fitted = np.zeros((x.shape[0], n, x.shape[2]), dtype=np.float32)
        keep = min(n, x.shape[1])
        if keep:
            fitted[:, n - keep :] = x[:, x.shape[1] - keep :]
        return list(self.encoder(torch.from_numpy(fitted)))

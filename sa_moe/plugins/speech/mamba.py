"""The paper's streaming speech encoder: causal conv subsampling + a `transformers` Mamba stack.

`transformers.MambaModel` is the backbone (its weights, its whole-utterance forward). Its cache,
however, only continues a sequence one token at a time after the prefill: in transformers 5.x a
multi-token chunk after the first restarts the selective scan from a zero state (see the TODO in
`mamba_scan_forward` of `modeling_mamba.py`). A speech block is 25 (or 12) frames, so the
streaming path here owns the continuation: each mixer runs its own torch path (in_proj -> causal
depthwise conv -> x_proj/dt_proj -> selective scan -> gate -> out_proj) starting from the carried
conv state (last `conv_kernel - 1` conv inputs) and SSM state (`[B, d_inner, d_state]`), with the
same arithmetic as the transformers torch path, so streaming equals the whole-utterance
`MambaModel(inputs_embeds=...)` to float rounding (tested to 1e-5).
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
import torch.nn.functional as F
from torch import nn
from transformers import MambaConfig, MambaModel

from sa_moe.plugins.speech.encoder import CausalConvSubsampling, SubsamplingState


@dataclass
class MambaEncoderConfig:
    """Size of the streaming Mamba encoder (`tiny` for tests, `paper`: 32 blocks x 2048)."""

    n_mels: int = 80
    hidden_size: int = 256
    num_layers: int = 4
    state_size: int = 16
    expand: int = 2
    conv_kernel: int = 4
    subsampling_channels: int = 64

    @classmethod
    def preset(cls, name: str, **overrides: int) -> MambaEncoderConfig:
        """`tiny` (32 x 2, tests), `small` (256 x 4, CPU benchmarks) or `paper` (2048 x 32)."""
        presets = {
            "tiny": dict(hidden_size=32, num_layers=2, state_size=8, subsampling_channels=8),
            "small": dict(hidden_size=256, num_layers=4, subsampling_channels=64),
            "paper": dict(hidden_size=2048, num_layers=32, subsampling_channels=256),
        }
        if name not in presets:
            raise ValueError(f"unknown Mamba encoder preset {name!r}; available: {sorted(presets)}")
        return cls(**{**presets[name], **overrides})


@dataclass
class MambaEncoderState:
    """Streaming state: subsampling buffers and, per Mamba layer, conv and SSM states."""

    subsampling: SubsamplingState
    conv: list[torch.Tensor]  # per layer [B, d_inner, conv_kernel - 1]
    ssm: list[torch.Tensor]  # per layer [B, d_inner, state_size]
    frames: int = 0  # encoder frames emitted so far


def mamba_mixer_chunk(
    mixer: nn.Module, hidden: torch.Tensor, conv_state: torch.Tensor, ssm_state: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Run a transformers `MambaMixer` on a chunk `[B, T, D]` continuing from the given states.

    `conv_state` `[B, d_inner, k - 1]` holds the last conv inputs, `ssm_state`
    `[B, d_inner, N]` the recurrent state (zeros for a fresh stream). Returns the mixer output
    `[B, T, D]` and the new states. Mirrors the torch path of `MambaMixer.forward`.
    """
    dtype = hidden.dtype
    projected = mixer.in_proj(hidden).transpose(1, 2)  # [B, 2 d_inner, T]
    x, gate = projected.chunk(2, dim=1)
    seq_len = x.shape[-1]

    # causal depthwise conv over [carried inputs, chunk]
    x_full = torch.cat([conv_state.to(x.dtype), x], dim=-1)
    new_conv_state = x_full[:, :, x_full.shape[-1] - conv_state.shape[-1] :]
    weight = mixer.conv1d.weight  # [d_inner, 1, k]
    x = F.conv1d(x_full, weight, mixer.conv1d.bias, groups=x.shape[1])[:, :, -seq_len:]
    x = mixer.act(x)  # [B, d_inner, T]

    time_step, B, C = torch.split(
        mixer.x_proj(x.transpose(1, 2)),
        [mixer.time_step_rank, mixer.ssm_state_size, mixer.ssm_state_size],
        dim=-1,
    )
    dt = mixer.dt_proj.weight @ time_step.transpose(1, 2)  # [B, d_inner, T]
    dt = F.softplus(dt + mixer.dt_proj.bias.float()[..., None])
    A = -torch.exp(mixer.A_log.float())  # [d_inner, N]
    dA = torch.exp(A[None, :, None, :] * dt[:, :, :, None])  # [B, d_inner, T, N]
    dBu = dt[:, :, :, None] * B[:, None, :, :].float() * x[:, :, :, None].float()

    state = ssm_state.float()
    outs = []
    for t in range(seq_len):
        state = dA[:, :, t] * state + dBu[:, :, t]
        outs.append(torch.matmul(state.to(dtype), C[:, t, :].unsqueeze(-1))[:, :, 0])
    y = torch.stack(outs, dim=-1) if outs else x.new_zeros(x.shape)
    y = y + x * mixer.D[None, :, None]
    y = y * F.silu(gate)
    return mixer.out_proj(y.transpose(1, 2).to(dtype)), new_conv_state, state.to(ssm_state.dtype)


class MambaStreamingEncoder(nn.Module):
    """Streaming Mamba speech encoder: `[B, T, 80]` log-mel at 100 Hz -> `[B, T // 4, D]` at 25 Hz.

    `forward` encodes whole utterances with `transformers.MambaModel(inputs_embeds=...)`;
    `step(feats, state)` encodes one chunk of a stream, keeping conv and SSM state, so block k
    costs block k's frames only. Registered as encoder `mamba_streaming`.
    """

    subsampling = 4

    def __init__(self, config: MambaEncoderConfig | None = None) -> None:
        super().__init__()
        self.config = cfg = config or MambaEncoderConfig()
        self.subsample = CausalConvSubsampling(
            cfg.n_mels, cfg.subsampling_channels, cfg.hidden_size
        )
        self.backbone = MambaModel(
            MambaConfig(
                vocab_size=1,  # inputs_embeds only; the token embedding is unused
                hidden_size=cfg.hidden_size,
                num_hidden_layers=cfg.num_layers,
                state_size=cfg.state_size,
                expand=cfg.expand,
                conv_kernel=cfg.conv_kernel,
                use_cache=False,
                use_associative_scan=False,
                pad_token_id=0,
                bos_token_id=0,
                eos_token_id=0,
            )
        )
        self.backbone.embeddings.requires_grad_(False)

    @property
    def output_dim(self) -> int:
        """Width of the encoder frames."""
        return self.config.hidden_size

    def forward(self, feats: torch.Tensor) -> torch.Tensor:
        """Whole utterances: log-mel `[B, T, n_mels]` -> encoder frames `[B, T // 4, D]`."""
        x, _ = self.subsample(feats)
        if x.shape[1] == 0:
            return x
        return self.backbone(inputs_embeds=x, use_cache=False).last_hidden_state

    def init_state(self, batch_size: int) -> MambaEncoderState:
        """Fresh state for `batch_size` streams (zero conv and SSM states)."""
        ref = self.subsample.proj.weight
        mixer = self.backbone.layers[0].mixer
        d_inner, k, n = mixer.intermediate_size, mixer.conv_kernel_size, mixer.ssm_state_size
        layers = len(self.backbone.layers)
        return MambaEncoderState(
            subsampling=SubsamplingState([None, None]),
            conv=[ref.new_zeros(batch_size, d_inner, k - 1) for _ in range(layers)],
            ssm=[ref.new_zeros(batch_size, d_inner, n, dtype=torch.float32) for _ in range(layers)],
        )

    def step(
        self, feats: torch.Tensor, state: MambaEncoderState
    ) -> tuple[torch.Tensor, MambaEncoderState]:
        """One chunk of log-mel `[B, t, n_mels]` -> newly complete encoder frames `[B, t', D]`.

        `state` is replaced, not mutated, so a caller may keep an old state to fork a stream.
        """
        if state.conv[0].shape[0] != feats.shape[0]:
            raise ValueError(
                f"state is for batch size {state.conv[0].shape[0]}, features have {feats.shape[0]}; "
                "call init_state(batch_size) for this stream"
            )
        x, sub = self.subsample(feats, state.subsampling)
        if x.shape[1] == 0:
            return x, MambaEncoderState(sub, state.conv, state.ssm, state.frames)
        conv, ssm = [], []
        for layer, c, s in zip(self.backbone.layers, state.conv, state.ssm, strict=True):
            residual = x.float() if layer.residual_in_fp32 else x
            out, c, s = mamba_mixer_chunk(
                layer.mixer, layer.norm(x.to(layer.norm.weight.dtype)), c, s
            )
            x = residual + out
            conv.append(c)
            ssm.append(s)
        x = self.backbone.norm_f(x)
        return x, MambaEncoderState(sub, conv, ssm, state.frames + x.shape[1])


def build_mamba_encoder(preset: str = "small", **overrides: int) -> MambaStreamingEncoder:
    """Build the `mamba_streaming` encoder from a preset (`tiny`/`small`/`paper`) plus overrides."""
    return MambaStreamingEncoder(MambaEncoderConfig.preset(preset, **overrides))

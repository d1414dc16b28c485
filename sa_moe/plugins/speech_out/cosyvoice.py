"""The paper-size slot: a CosyVoice2-style speech output, every part from a local directory.

Registered as speech output ``cosyvoice2``. ELLSA (FACTS.md): the speech expert's last-layer
states at the text positions -> ``Linear(4096 -> 2048) -> ReLU -> Linear(2048 -> 896) ->
LayerNorm`` -> CosyVoice2's LM (Qwen2 architecture) -> up to 25 speech tokens per 1 s block ->
flow matching (tokens -> mel) -> vocoder (mel -> 24 kHz). Here:

- ``lm_dir``: a Qwen2 ``save_pretrained`` directory whose vocabulary is the speech tokens plus two
  markers, ``<bou>`` (= ``vocab_size - 2``, fed after a chunk's conditioning) and ``<eoc>``
  (= ``vocab_size - 1``, predicted at a chunk's end); its width is the connector's output. Its KV
  cache is transformers' ``DynamicCache``, one per stream item, appended once per call;
- ``flow_dir`` and ``vocoder_dir``: ``config.json`` (``{"architecture": NAME, ...}``) and
  ``model.safetensors``; ``NAME`` is a class in ``FLOWS`` / ``VOCODERS``. Shipped are the small
  stand-ins ``token_flow`` (token embeddings upsampled ``token_mel_ratio`` x, a few Euler steps of a
  conditional flow-matching ODE from seeded noise, causal over ``context`` tokens) and
  ``frame_vocoder`` (each mel frame -> ``hop`` samples): they fix the interface and let the wiring
  be tested with random weights (``save_stand_ins``). The real CosyVoice2 flow and HiFT vocoder
  are PyTorch pickles of the ``cosyvoice`` package's classes: converting them into such a
  directory (an architecture entry wrapping those classes) is not done here.

Nothing is downloaded. The connector is trained in stage 3 (kind ``synthesizer_connector``; the
LM, flow and vocoder are ``synthesizer``).
"""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn

from .base import SpeechOutput, SpeechOutputError


class TokenFlow(nn.Module):
    """Stand-in flow: speech tokens ``[U]`` (after ``context`` earlier ones) -> mel
    ``[U * ratio, n_mels]`` by ``steps`` Euler steps of ``dx/dt = v(x, t, mu)`` from noise seeded
    by each frame's absolute index (so a frame's mel never depends on the chunking)."""

    def __init__(
        self,
        vocab: int,
        n_mels: int = 80,
        hidden: int = 64,
        token_mel_ratio: int = 2,
        context: int = 2,
        steps: int = 4,
    ) -> None:
        super().__init__()
        self.vocab, self.n_mels, self.ratio = vocab, n_mels, token_mel_ratio
        self.context, self.steps = context, steps
        self.embed = nn.Embedding(vocab + 1, hidden)  # row `vocab`: before the stream
        self.mu = nn.Linear((context + 1) * hidden, token_mel_ratio * n_mels)
        self.velocity = nn.Sequential(
            nn.Linear(2 * n_mels + 1, hidden), nn.SiLU(), nn.Linear(hidden, n_mels)
        )

    def forward(self, tokens: torch.Tensor, first_frame: int) -> torch.Tensor:
        """tokens ``[context + U]`` -> mel ``[U * ratio, n_mels]``; frames numbered from
        ``first_frame``."""
        u = tokens.shape[0] - self.context
        e = self.embed(tokens)
        win = torch.cat([e[j : j + u] for j in range(self.context + 1)], dim=-1)
        mu = self.mu(win).reshape(u * self.ratio, self.n_mels)
        x = torch.stack(
            [
                torch.randn(self.n_mels, generator=torch.Generator().manual_seed(first_frame + i))
                for i in range(u * self.ratio)
            ]
        )
        for k in range(self.steps):
            t = torch.full((x.shape[0], 1), k / self.steps)
            x = x + self.velocity(torch.cat([x, mu, t], dim=-1)) / self.steps
        return x


class FrameVocoder(nn.Module):
    """Stand-in vocoder: each mel frame ``[n_mels]`` -> ``hop`` samples (``tanh``-bounded)."""

    def __init__(self, n_mels: int = 80, hop: int = 480) -> None:
        super().__init__()
        self.hop = hop
        self.proj = nn.Linear(n_mels, hop)

    def forward(self, mel: torch.Tensor) -> torch.Tensor:
        """mel ``[T, n_mels]`` -> ``[T * hop]``."""
        return torch.tanh(self.proj(mel)).reshape(-1) * 0.5


FLOWS: dict[str, type[nn.Module]] = {"token_flow": TokenFlow}
VOCODERS: dict[str, type[nn.Module]] = {"frame_vocoder": FrameVocoder}
CONFIG, WEIGHTS = "config.json", "model.safetensors"


def save_part(module: nn.Module, directory: str | Path, architecture: str, **config: Any) -> Path:
    """Write ``module`` as a part directory (``config.json`` + ``model.safetensors``)."""
    from safetensors.torch import save_file

    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    (d / CONFIG).write_text(json.dumps({"architecture": architecture, **config}, indent=2))
    save_file({k: v.contiguous() for k, v in module.state_dict().items()}, str(d / WEIGHTS))
    return d


def load_part(directory: str | Path, table: dict[str, type[nn.Module]], what: str) -> nn.Module:
    """Build the part a directory describes (``config.json``) and load its weights."""
    from safetensors.torch import load_file

    d = Path(directory)
    if not (d / CONFIG).is_file() or not (d / WEIGHTS).is_file():
        raise SpeechOutputError(
            f"cosyvoice2: {what} directory {str(d)!r} needs {CONFIG} and {WEIGHTS}; write one "
            "with sa_moe.plugins.speech_out.cosyvoice.save_part (or save_stand_ins for tests)"
        )
    cfg = json.loads((d / CONFIG).read_text())
    arch = cfg.pop("architecture", None)
    if arch not in table:
        raise SpeechOutputError(
            f"cosyvoice2: {what} architecture {arch!r} in {d / CONFIG} is not one of "
            f"{sorted(table)}; add the class to cosyvoice.{what.upper()}S"
        )
    module = table[arch](**cfg)
    module.load_state_dict(load_file(str(d / WEIGHTS)))
    return module.eval()


def save_stand_ins(
    root: str | Path, *, speech_tokens: int = 64, lm_hidden: int = 32, seed: int = 0
) -> dict[str, Path]:
    """Tiny random-weight stand-ins of the three parts under ``root`` (``lm/``, ``flow/``,
    ``vocoder/``): a 2-layer Qwen2 of ``speech_tokens + 2`` ids, ``token_flow``,
    ``frame_vocoder``. Returns the directories."""
    from transformers import Qwen2Config, Qwen2ForCausalLM

    root = Path(root)
    torch.manual_seed(seed)
    cfg = Qwen2Config(
        vocab_size=speech_tokens + 2,
        hidden_size=lm_hidden,
        intermediate_size=2 * lm_hidden,
        num_hidden_layers=2,
        num_attention_heads=2,
        num_key_value_heads=1,
        max_position_embeddings=4096,
        tie_word_embeddings=False,
    )
    Qwen2ForCausalLM(cfg).save_pretrained(root / "lm")
    flow = TokenFlow(speech_tokens, hidden=32)
    save_part(flow, root / "flow", "token_flow", vocab=speech_tokens, hidden=32)
    save_part(FrameVocoder(), root / "vocoder", "frame_vocoder")
    return {"lm": root / "lm", "flow": root / "flow", "vocoder": root / "vocoder"}


@dataclass
class _Item:
    cache: Any = None
    position: int = 0
    queue: list[int] = field(default_factory=list)
    spoken: list[int] = field(default_factory=list)
    frames: int = 0  # mel frames made so far (the flow's noise index)
    chunks: list[list[int]] = field(default_factory=list)


class CosyVoice2Output(SpeechOutput):
    """Connector -> Qwen2 speech-token LM -> flow -> vocoder (see the module docstring).

    hidden_size: the speech expert's width (paper 4096); connector_hidden: 2048 in the paper;
    token_rate: speech tokens per second (25); sample_rate: the vocoder's (24 kHz);
    max_tokens_per_chunk: a chunk's tokens at most (the LM stops earlier at ``<eoc>``).
    """

    name = "cosyvoice2"

    def __init__(
        self,
        *,
        hidden_size: int,
        lm_dir: str | Path,
        flow_dir: str | Path,
        vocoder_dir: str | Path,
        connector_hidden: int = 2048,
        token_rate: float = 25.0,
        sample_rate: int = 24_000,
        max_tokens_per_chunk: int = 100,
        block_seconds: float = 1.0,
        dtype: str = "float32",
    ) -> None:
        super().__init__(sample_rate=sample_rate, unit_rate=token_rate, block_seconds=block_seconds)
        from transformers import Qwen2ForCausalLM

        for what, d in (("lm", lm_dir), ("flow", flow_dir), ("vocoder", vocoder_dir)):
            if not Path(d).is_dir():
                raise SpeechOutputError(
                    f"cosyvoice2: {what}_dir {str(d)!r} is not a directory; give a local "
                    "directory (nothing is downloaded)"
                )
        torch_dtype = getattr(torch, dtype)
        self.lm = Qwen2ForCausalLM.from_pretrained(str(lm_dir), dtype=torch_dtype).eval()
        width = int(self.lm.config.hidden_size)
        self.hidden_size = int(hidden_size)
        self.connector = nn.Sequential(
            nn.Linear(self.hidden_size, connector_hidden),
            nn.ReLU(),
            nn.Linear(connector_hidden, width),
            nn.LayerNorm(width),
        )
        vocab = int(self.lm.config.vocab_size)
        self.tokens, self.bou, self.eoc = vocab - 2, vocab - 2, vocab - 1
        self.flow = load_part(flow_dir, FLOWS, "flow")
        self.vocoder = load_part(vocoder_dir, VOCODERS, "vocoder")
        ratio, hop = int(self.flow.ratio), int(self.vocoder.hop)
        if ratio * hop != self.samples_per_unit:
            raise SpeechOutputError(
                f"cosyvoice2: a token makes {ratio} mel frames of {hop} samples = {ratio * hop}, "
                f"but {sample_rate} Hz / {token_rate:g} tokens/s = {self.samples_per_unit}; "
                "match the flow's token_mel_ratio and the vocoder's hop to the rates"
            )
        self.max_tokens_per_chunk = int(max_tokens_per_chunk)

    def parameter_kinds(self) -> dict[str, str]:
        """``connector.*``: ``synthesizer_connector``; the LM, flow, vocoder: ``synthesizer``."""
        return {
            n: "synthesizer_connector" if n.startswith("connector.") else "synthesizer"
            for n, _ in self.named_parameters()
        }

    def _new_item(self, item: int) -> _Item:
        from transformers import DynamicCache

        return _Item(cache=DynamicCache(), spoken=[self.tokens] * self.flow.context)

    def _lm_step(self, st: _Item, embeds: torch.Tensor) -> int:
        n = embeds.shape[1]
        pos = torch.arange(st.position, st.position + n)[None]
        out = self.lm(inputs_embeds=embeds, position_ids=pos, cache=st.cache, use_cache=True)
        st.position += n
        return int(out.logits[0, -1, : self.eoc + 1].argmax())

    def _enqueue(self, st: _Item, hidden: Any, text_ids: Any, words: str | None) -> int:
        if hidden is None or not len(hidden):
            raise SpeechOutputError(
                f"cosyvoice2: a block said {words!r} without hidden states; the slot speaks the "
                "speech expert's states (hidden [N, hidden_size])"
            )
        emb = self.lm.get_input_embeddings()
        h = torch.as_tensor(hidden).to(emb.weight.dtype)
        if h.ndim != 2 or h.shape[1] != self.hidden_size:
            raise SpeechOutputError(
                f"cosyvoice2: hidden has shape {tuple(h.shape)}; expected [N, {self.hidden_size}]"
            )
        x = torch.cat([self.connector(h), emb.weight[self.bou][None]])[None]
        units: list[int] = []
        nxt = self._lm_step(st, x)
        while nxt != self.eoc and nxt < self.tokens and len(units) < self.max_tokens_per_chunk:
            units.append(nxt)
            nxt = self._lm_step(st, emb.weight[nxt][None, None])
        st.chunks.append(units)
        st.queue.extend(units)
        return len(units)

    def _pending(self, st: _Item) -> int:
        return len(st.queue)

    def _speak(self, st: _Item, n: int) -> np.ndarray:
        units, st.queue = st.queue[:n], st.queue[n:]
        ctx = self.flow.context
        tokens = torch.as_tensor([*st.spoken[-ctx:], *units] if ctx else units, dtype=torch.long)
        mel = self.flow(tokens, st.frames)
        st.frames += mel.shape[0]
        st.spoken = [*st.spoken, *units][-ctx:] if ctx else []
        return self.vocoder(mel).float().numpy()

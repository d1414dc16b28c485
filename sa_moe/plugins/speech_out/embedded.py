"""The embedded default speech output: connector -> causal unit LM -> unit-to-mel -> Griffin-Lim.

Registered as speech output ``embedded_units``. Per block (one text chunk of up to 8 ids):

1. **connector** (the paper's, FACTS.md): ``Linear(hidden_size -> connector_hidden) -> ReLU ->
   Linear(-> d_model) -> LayerNorm``, applied to the speech expert's last-layer states at the
   chunk's ``N`` text positions ``[N, hidden_size]``; optionally followed by the unit LM's own
   embeddings of the chunk's text ids (``text_vocab``; a deviation from the paper, which feeds
   hidden states only: a small LM trained from scratch here learns the words far sooner from ids);
2. **unit LM** (``lm.CausalLM``, its own KV cache): the sequence over a whole stream is, per chunk,
   ``[conditioning vectors][<bou>] u_1 .. u_j`` and the LM predicts ``u_1 .. u_j`` and then
   ``<eoc>`` (end of chunk; not fed). Greedy by default; at most ``max_units_per_chunk`` units;
3. the units join the item's queue; each block speaks at most ``units_per_block`` of them
   (25 at 1 s), the rest is the backlog;
4. **unit-to-mel decoder** (``UnitDecoder``): the codebook centroid of each unit plus a learned
   correction from the unit and the ``decoder_context`` units spoken before it (causal, so a
   block's mel never waits for the next block); zero-initialised, so untrained it is the
   centroid lookup;
5. **vocoder**: streaming Griffin-Lim (``vocoder.py``), 16 kHz, ``n_iter`` iterations.

Unit targets for stage 3 come from espeak renders of the answers (``targets.py``). Streaming equals
``synthesize_offline`` (the same chunks run through an uncached LM, then the same per-block
decoding and vocoding): units and mel exactly, the waveform to float32 rounding (tested).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

from .base import SpeechOutput, SpeechOutputError
from .lm import CausalLM, LMCache, UnitLMConfig
from .units import UnitCodebook
from .vocoder import GriffinLimState, StreamingGriffinLim


class UnitDecoder(nn.Module):
    """Unit ids -> log-mel: ``centroid[u_t] + MLP(emb[u_{t-c}], .., emb[u_t])``, ``f`` frames each.

    ``forward(units [B, c + U])`` (the first ``c`` are context: earlier units, or ``pad_id`` =
    K before a stream's first) -> ``[B, U * f, n_mels]``."""

    def __init__(self, codebook: UnitCodebook, hidden: int = 256, context: int = 2) -> None:
        super().__init__()
        mel = codebook.mel_config
        self.frames, self.n_mels, self.context = mel.frames_per_unit, mel.n_mels, int(context)
        self.pad_id = codebook.size
        self.register_buffer("centroids", codebook.centroids.clone(), persistent=False)
        self.embed = nn.Embedding(codebook.size + 1, hidden)
        self.net = nn.Sequential(
            nn.Linear((self.context + 1) * hidden, hidden),
            nn.GELU(),
            nn.Linear(hidden, self.frames * self.n_mels),
        )
        nn.init.zeros_(self.net[-1].weight)
        nn.init.zeros_(self.net[-1].bias)

    def forward(self, units: torch.Tensor) -> torch.Tensor:
        b, n = units.shape
        u = n - self.context
        e = self.embed(units)  # [B, c + U, h]
        win = torch.cat([e[:, j : j + u] for j in range(self.context + 1)], dim=-1)
        base = self.centroids[units[:, self.context :].clamp(max=self.pad_id - 1)]
        out = base + self.net(win)  # [B, U, f * n_mels]
        return out.reshape(b, u * self.frames, self.n_mels)


@dataclass
class Chunk:
    """One block's text chunk for training or offline synthesis: the speech expert's states at
    its text positions ``hidden [N, hidden_size]``, the ids ``[N]`` and the target units ``[j]``."""

    hidden: torch.Tensor | None
    text_ids: Sequence[int] | None = None
    units: Sequence[int] | None = None


@dataclass
class _Item:
    cache: LMCache
    voc: GriffinLimState
    spoken: list[int]
    position: int = 0
    queue: list[int] = field(default_factory=list)
    chunks: list[list[int]] = field(default_factory=list)  # units generated per chunk
    generator: torch.Generator | None = None
    last_units: list[int] = field(default_factory=list)  # the last block spoken (inspection)
    last_mel: torch.Tensor | None = None


@dataclass
class OfflineSynthesis:
    """``synthesize_offline``'s result: units per chunk, units / mel ``[4 n, 80]`` / waveform per
    block (blocks continue after the last chunk until the backlog is spoken)."""

    chunk_units: list[list[int]]
    block_units: list[list[int]]
    block_mel: list[torch.Tensor]
    block_wave: list[np.ndarray]


class UnitSynthesizer(SpeechOutput):
    """The embedded default (see the module docstring). ``hidden_size``: the speech expert's
    width; ``codebook``: a ``UnitCodebook`` folder (default: the shipped one); ``lm``:
    ``UnitLMConfig`` fields; ``tokenizer``: the text tokenizer, to find ``text_ids`` for the
    session hook; ``weights``: a safetensors file of this module's parameters (a stage-3 result);
    ``seed``: the initial weights and, with ``temperature > 0``, the sampling.
    """

    name = "embedded_units"

    def __init__(
        self,
        *,
        hidden_size: int,
        codebook: str | Path | UnitCodebook | None = None,
        text_vocab: int | None = None,
        connector_hidden: int | None = None,
        lm: dict[str, Any] | None = None,
        decoder_hidden: int = 256,
        decoder_context: int = 2,
        max_units_per_chunk: int = 100,
        n_iter: int = 32,
        temperature: float = 0.0,
        seed: int = 0,
        block_seconds: float = 1.0,
        tokenizer: Any = None,
        weights: str | Path | None = None,
    ) -> None:
        cb = codebook if isinstance(codebook, UnitCodebook) else None
        if cb is None:
            cb = UnitCodebook.load(codebook) if codebook is not None else UnitCodebook.default()
        mel = cb.mel_config
        super().__init__(
            sample_rate=mel.sample_rate, unit_rate=mel.unit_rate, block_seconds=block_seconds
        )
        self.codebook = cb
        self.config = c = UnitLMConfig(**(lm or {}))
        self.hidden_size = int(hidden_size)
        hid = int(connector_hidden or max(c.d_model, self.hidden_size // 2))
        self.text_vocab = int(text_vocab) if text_vocab else None
        self.K = cb.size
        self.bou, self.eoc = self.K, self.K  # <bou>: input row K; <eoc>: output class K
        with torch.random.fork_rng(devices=[]):  # the initial weights: a function of `seed`
            torch.manual_seed(int(seed))
            self.connector = nn.Sequential(
                nn.Linear(self.hidden_size, hid),
                nn.ReLU(),
                nn.Linear(hid, c.d_model),
                nn.LayerNorm(c.d_model),
            )
            self.text_embed = nn.Embedding(self.text_vocab, c.d_model) if self.text_vocab else None
            self.unit_embed = nn.Embedding(self.K + 1, c.d_model)
            self.lm = CausalLM(c)
            self.head = nn.Linear(c.d_model, self.K + 1)
            self.decoder = UnitDecoder(cb, decoder_hidden, decoder_context)
        self.vocoder = StreamingGriffinLim(mel, n_iter=n_iter)
        self.codebook.mel  # noqa: B018 - the filters now, not in the first block's latency
        self.max_units_per_chunk = int(max_units_per_chunk)
        self.temperature, self.seed = float(temperature), int(seed)
        self.tokenizer = tokenizer
        if weights is not None:
            self.load_weights(weights)
        self.eval()

    # ---- weights ------------------------------------------------------------------------------
    def load_weights(self, path: str | Path) -> None:
        """Load a safetensors file of this module's parameters (keys as in ``state_dict()``, or
        prefixed ``speech_output.`` as the trainer names them)."""
        from safetensors.torch import load_file

        p = Path(path)
        if p.is_dir():
            p = p / "model.safetensors"
        if not p.is_file():
            raise SpeechOutputError(
                f"{self.name}: weights {str(path)!r} do not exist; give the model.safetensors of "
                "a stage-3 checkpoint (or its folder)"
            )
        state = {k.removeprefix("speech_output."): v for k, v in load_file(str(p)).items()}
        own = self.state_dict()
        state = {k: v for k, v in state.items() if k in own}
        missing = sorted(set(own) - set(state))
        if not state:
            raise SpeechOutputError(
                f"{self.name}: {p} holds no parameter of this speech output (expected keys like "
                f"{sorted(own)[:2]}); is it a stage-3 checkpoint?"
            )
        wrong = sorted(k for k, v in state.items() if v.shape != own[k].shape)
        if missing or wrong:
            what = f"misses {len(missing)} parameter(s), e.g. {missing[:3]}" if missing else ""
            if wrong:
                k = wrong[0]
                what += "; " if what else ""
                what += f"has {k} of shape {tuple(state[k].shape)}, not {tuple(own[k].shape)}"
            raise SpeechOutputError(
                f"{self.name}: {p} {what}; was it trained with other sizes (lm, "
                "connector_hidden, decoder_hidden, text_vocab)? Build it with those"
            )
        self.load_state_dict(state)

    def parameter_kinds(self) -> dict[str, str]:
        """``connector.*``: ``synthesizer_connector``; everything else ``synthesizer``."""
        return {
            n: "synthesizer_connector" if n.startswith("connector.") else "synthesizer"
            for n, _ in self.named_parameters()
        }

    # ---- conditioning and the LM --------------------------------------------------------------
    def text_ids_for(self, words: str) -> list[int] | None:
        if self.tokenizer is None or self.text_embed is None or not words:
            return None
        return [int(i) for i in self.tokenizer.encode(words)]

    def condition(
        self, hidden: torch.Tensor | None, text_ids: Sequence[int] | None
    ) -> torch.Tensor:
        """One chunk's LM inputs ``[n + m + 1, d_model]``: connector(hidden), text embeddings,
        ``<bou>``."""
        parts = []
        w = self.unit_embed.weight
        if hidden is not None and len(hidden):
            h = torch.as_tensor(hidden).to(w.device, w.dtype)
            if h.ndim != 2 or h.shape[1] != self.hidden_size:
                raise SpeechOutputError(
                    f"{self.name}: hidden has shape {tuple(h.shape)}; expected [N, "
                    f"{self.hidden_size}] (the speech expert's width: set hidden_size)"
                )
            parts.append(self.connector(h))
        if self.text_embed is not None and text_ids is not None and len(text_ids):
            ids = torch.as_tensor(list(text_ids), dtype=torch.long, device=w.device)
            if int(ids.max()) >= self.text_vocab or int(ids.min()) < 0:
                raise SpeechOutputError(
                    f"{self.name}: text id {int(ids.max())} is outside text_vocab "
                    f"{self.text_vocab}; set text_vocab to the speech expert's vocab_size"
                )
            parts.append(self.text_embed(ids))
        parts.append(self.unit_embed.weight[self.bou][None])
        return torch.cat(parts)

    def _pick(self, logits: torch.Tensor, gen: torch.Generator | None) -> int:
        if self.temperature > 0:
            p = F.softmax(logits.float() / self.temperature, dim=-1)
            return int(torch.multinomial(p, 1, generator=gen))
        return int(logits.argmax())

    def _generate(self, st: _Item, cond: torch.Tensor) -> list[int]:
        """Feed ``cond`` then generate units until ``<eoc>`` (streaming: the item's cache)."""
        units: list[int] = []
        x = cond[None]
        while True:
            pos = torch.arange(st.position, st.position + x.shape[1])[None]
            h = self.lm(x, pos, cache=st.cache)
            st.position += x.shape[1]
            nxt = self._pick(self.head(h[0, -1]), st.generator)
            if nxt == self.eoc or len(units) == self.max_units_per_chunk:
                return units
            units.append(nxt)
            x = self.unit_embed.weight[nxt][None, None]

    # ---- SpeechOutput --------------------------------------------------------------------------
    def _new_item(self, item: int) -> _Item:
        gen = None
        if self.temperature > 0:
            gen = torch.Generator().manual_seed(self.seed + item)
        pad = [self.decoder.pad_id] * self.decoder.context
        return _Item(LMCache(), self.vocoder.new_state(), pad, generator=gen)

    def _enqueue(self, st: _Item, hidden: Any, text_ids: Any, words: str | None) -> int:
        cond = self.condition(hidden, text_ids)
        if cond.shape[0] == 1:  # nothing but <bou>: the words gave neither states nor ids
            raise SpeechOutputError(
                f"{self.name}: a block said {words!r} but gave no hidden states and no text ids; "
                "pass hidden [N, hidden_size] (or text_ids with text_vocab set)"
            )
        units = self._generate(st, cond)
        st.chunks.append(units)
        st.queue.extend(units)
        return len(units)

    def _pending(self, st: _Item) -> int:
        return len(st.queue)

    def block_mel(self, context: Sequence[int], units: Sequence[int]) -> torch.Tensor:
        """Log-mel ``[len(units) * 4, n_mels]`` of ``units`` after ``context`` (the decoder's
        ``decoder_context`` previous units)."""
        dev = self.unit_embed.weight.device
        ids = torch.as_tensor([*context, *units], dtype=torch.long, device=dev)[None]
        return self.decoder(ids)[0]

    def _speak(self, st: _Item, n: int) -> np.ndarray:
        units, st.queue = st.queue[:n], st.queue[n:]
        mel = self.block_mel(st.spoken, units)
        st.spoken = [*st.spoken, *units][-self.decoder.context :] if self.decoder.context else []
        st.last_units, st.last_mel = units, mel
        return self.vocoder.push(st.voc, self.codebook.mel.magnitude(mel)).numpy()

    # ---- offline (the reference for streaming) ------------------------------------------------
    @torch.no_grad()
    def synthesize_offline(self, chunks: Sequence[Chunk | None]) -> OfflineSynthesis:
        """The same chunked synthesis without streaming state: each chunk's units from an
        uncached LM (the whole sequence re-run for every unit), then per block (one chunk or
        ``None`` per block, then blocks until the queue is empty) at most ``units_per_block``
        units, their mel and their Griffin-Lim audio. Greedy units (``temperature=0``) only."""
        seq: list[torch.Tensor] = []
        chunk_units: list[list[int]] = []
        for ch in chunks:
            if ch is None:
                continue
            seq.append(self.condition(ch.hidden, ch.text_ids))
            units: list[int] = []
            while True:
                x = torch.cat(seq)[None]
                h = self.lm(x, torch.arange(x.shape[1])[None])
                nxt = self._pick(self.head(h[0, -1]), None)
                if nxt == self.eoc or len(units) == self.max_units_per_chunk:
                    break
                units.append(nxt)
                seq.append(self.unit_embed.weight[nxt][None])
            chunk_units.append(units)
        out = OfflineSynthesis(chunk_units, [], [], [])
        queue: list[int] = []
        spoken = [self.decoder.pad_id] * self.decoder.context
        voc = self.vocoder.new_state()
        it = iter(chunk_units)
        k = 0
        while k < len(chunks) or queue:
            if k < len(chunks) and chunks[k] is not None:
                queue += next(it)
            take, queue = queue[: self.units_per_block], queue[self.units_per_block :]
            mel = (
                self.block_mel(spoken, take)
                if take
                else torch.zeros(0, self.codebook.mel_config.n_mels)
            )
            if self.decoder.context:
                spoken = [*spoken, *take][-self.decoder.context :]
            wave = (
                self.vocoder.push(voc, self.codebook.mel.magnitude(mel)).numpy()
                if take
                else np.zeros(0, dtype=np.float32)
            )
            out.block_units.append(take)
            out.block_mel.append(mel)
            out.block_wave.append(wave)
            k += 1
        return out

    # ---- training -----------------------------------------------------------------------------
    def unit_loss(self, episodes: Sequence[Sequence[Chunk]]) -> tuple[torch.Tensor, int]:
        """Teacher-forced cross-entropy of every chunk's units and ``<eoc>`` over a batch of
        streams (one list of chunks per stream, in block order); returns (summed loss, targets)."""
        per_stream, counts = self.unit_losses(episodes)
        return per_stream.sum(), int(sum(counts))

    def unit_losses(self, episodes: Sequence[Sequence[Chunk]]) -> tuple[torch.Tensor, list[int]]:
        """``unit_loss`` per stream: the summed cross-entropy ``[B]`` (with grad) and the targets
        of each stream."""
        dev = self.unit_embed.weight.device
        seqs, labels = [], []
        for chunks in episodes:
            rows, lab = [], []
            for ch in chunks:
                cond = self.condition(ch.hidden, ch.text_ids)
                units = [int(u) for u in (ch.units or ())]
                rows.append(cond)
                lab += [-100] * (cond.shape[0] - 1)
                if units:
                    rows.append(
                        self.unit_embed(torch.as_tensor(units, dtype=torch.long, device=dev))
                    )
                lab += [*units, self.eoc]  # <bou> predicts u_1, .., u_j predicts <eoc>
            seqs.append(torch.cat(rows))
            labels.append(torch.as_tensor(lab, dtype=torch.long, device=dev))
        t = max(s.shape[0] for s in seqs)
        d = self.config.d_model
        x = (
            torch.stack([F.pad(s, (0, 0, 0, t - s.shape[0])) for s in seqs])
            if seqs
            else torch.zeros(0, 0, d, device=dev)
        )
        y = torch.stack([F.pad(lb, (0, t - lb.shape[0]), value=-100) for lb in labels])
        valid = torch.stack([torch.arange(t, device=dev) < s.shape[0] for s in seqs])
        pos = torch.arange(t, device=dev)[None].expand(len(seqs), t)
        logits = self.head(self.lm(x, pos, valid))
        counts = (y != -100).sum(1).tolist()
        ce = F.cross_entropy(
            logits.reshape(-1, self.K + 1), y.reshape(-1), ignore_index=-100, reduction="none"
        )
        return ce.view(y.shape).sum(1), [int(c) for c in counts]

    def mel_loss(
        self, pairs: Sequence[tuple[Sequence[int], torch.Tensor]]
    ) -> tuple[torch.Tensor, int]:
        """L1 of the decoder's log-mel against the rendered log-mel, per ``(units [U], logmel
        [4 U, n_mels])`` of a whole answer (the stream's start as context); returns (summed
        loss, frames)."""
        dev = self.unit_embed.weight.device
        total, frames = torch.zeros((), device=dev), 0
        for units, target in pairs:
            if not len(units):
                continue
            mel = self.block_mel([self.decoder.pad_id] * self.decoder.context, list(units))
            total = total + (mel - target[: mel.shape[0]].to(dev)).abs().mean(1).sum()
            frames += mel.shape[0]
        return total, frames

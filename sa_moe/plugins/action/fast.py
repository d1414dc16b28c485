"""FAST action tokenizer (Pertsch et al. 2025) on ``scipy.fft`` and ``tokenizers``.

Our own implementation; no ``trust_remote_code``.

Encode a normalised chunk x [T, D]: ``c = round(dct(x, axis=0, norm="ortho") * scale)``, flatten
row-major (all D dims of frequency 0, then frequency 1, ...), one code point ``chr(c - min_token)``
per coefficient, then BPE over those code points. Decode inverts it.

Differences from the released processor, on purpose:
- The BPE works on code points (each coefficient is one base symbol of the initial alphabet), not
  on UTF-8 bytes, and decoding concatenates the code points of each id ourselves. A byte-level
  decode of an arbitrary id sequence can yield U+FFFD (code point 65533, an exploding
  coefficient); here every code point outside the fitted range ``[0, max_token - min_token]`` is
  rejected (strict) or clipped (relaxed), and actions are clipped to ``clip_range``, so no id
  sequence decodes to a non-finite or out-of-range action.
- Encoding clips coefficients to the fitted ``[min_token, max_token]`` on both sides (the released
  code clips only below; a code point above the alphabet would be silently dropped by BPE).
"""

from __future__ import annotations

import json
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import scipy.fft
from tokenizers import Tokenizer, models, trainers

from sa_moe.errors import SaMoeError
from sa_moe.plugins.action.normalize import NORMALIZER_FILE, QuantileNormalizer

CONFIG_FILE = "fast_config.json"
TOKENIZER_FILE = "tokenizer.json"
FORMAT = "sa_moe.fast/1"


class FastTokenizerError(SaMoeError, ValueError):
    """Bad input to the FAST tokenizer (shape, NaN, coefficient outside the fitted range...)."""


class FastRepairWarning(UserWarning):
    """A relaxed FAST decode repaired malformed ids (the message names the repair)."""


class FastDecodeError(FastTokenizerError):
    """A malformed id sequence in strict decoding."""


@dataclass(frozen=True)
class FastDecodeResult:
    """Outcome of ``FastActionTokenizer.try_decode``.

    actions: float64 [T, D] in ``clip_range``, or None when strict decoding rejected the ids.
    reason: why the ids were rejected (strict) or what was repaired (relaxed); None if clean.
    """

    actions: np.ndarray | None
    reason: str | None = None

    @property
    def ok(self) -> bool:
        """True when actions were produced."""
        return self.actions is not None


def action_chunks(trajectory: np.ndarray, horizon: int, stride: int = 1) -> np.ndarray:
    """Sliding windows of a trajectory [L, D] -> chunks [N, horizon, D] (N = (L - horizon)//stride + 1)."""
    traj = np.asarray(trajectory, dtype=np.float64)
    if traj.ndim != 2 or traj.shape[0] < horizon or horizon < 1 or stride < 1:
        raise FastTokenizerError(
            f"action_chunks: need a trajectory [L >= {horizon}, D] and horizon, stride >= 1; "
            f"got shape {traj.shape}, horizon={horizon}, stride={stride}"
        )
    starts = range(0, traj.shape[0] - horizon + 1, stride)
    return np.stack([traj[s : s + horizon] for s in starts])


class FastActionTokenizer:
    """DCT + BPE action tokenizer.

    ``fit(chunks [N, T, D], scale, vocab_size)`` trains it; ``encode(chunk [T, D]) -> list[int]``;
    ``decode(ids, time_horizon, action_dim) -> [T, D]``. Ids are in ``[0, vocab_size)``; map them
    into an expert's vocabulary with ``FastVocabMapping``.
    """

    def __init__(
        self,
        bpe: Tokenizer,
        *,
        scale: float,
        min_token: int,
        max_token: int,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        clip_range: tuple[float, float] = (-1.0, 1.0),
        normalizer: QuantileNormalizer | None = None,
    ) -> None:
        if not scale > 0:
            raise FastTokenizerError(f"FastActionTokenizer: scale must be > 0, got {scale}")
        if max_token < min_token:
            raise FastTokenizerError(
                f"FastActionTokenizer: max_token {max_token} < min_token {min_token}"
            )
        self.bpe = bpe
        self.scale = float(scale)
        self.min_token = int(min_token)
        self.max_token = int(max_token)
        self.time_horizon = time_horizon
        self.action_dim = action_dim
        self.clip_range = (float(clip_range[0]), float(clip_range[1]))
        self.normalizer = normalizer
        # id -> code points (coefficient - min_token); built once, decode only concatenates.
        vocab = bpe.get_vocab()
        self._codes: list[np.ndarray] = [np.zeros(0, dtype=np.int64)] * len(vocab)
        for token, idx in vocab.items():
            self._codes[idx] = np.fromiter((ord(ch) for ch in token), dtype=np.int64)

    # -- properties ---------------------------------------------------------------------------
    @property
    def vocab_size(self) -> int:
        """Number of FAST ids (the BPE vocabulary)."""
        return len(self._codes)

    @property
    def alphabet_size(self) -> int:
        """Number of base symbols: ``max_token - min_token + 1`` coefficient values."""
        return self.max_token - self.min_token + 1

    # -- fitting ------------------------------------------------------------------------------
    @classmethod
    def fit(
        cls,
        chunks: np.ndarray | Sequence[np.ndarray],
        *,
        scale: float = 10.0,
        vocab_size: int = 1024,
        min_frequency: int = 2,
        normalizer: QuantileNormalizer | None = None,
        clip_range: tuple[float, float] = (-1.0, 1.0),
    ) -> FastActionTokenizer:
        """Train on normalised chunks [N, T, D] (or a list of [T, D]); min/max_token from the data.

        vocab_size must be at least the alphabet (max_token - min_token + 1); if the data has too
        few repeated pairs the vocabulary ends up smaller (see ``vocab_size`` after fitting).
        """
        arrays = [np.asarray(c, dtype=np.float64) for c in chunks]
        if not arrays:
            raise FastTokenizerError("FastActionTokenizer.fit: got no chunks; pass [N, T, D]")
        dims = {a.shape[1] if a.ndim == 2 else None for a in arrays}
        if None in dims or len(dims) != 1:
            raise FastTokenizerError(
                "FastActionTokenizer.fit: every chunk must be [T, D] with the same D; got shapes "
                f"{sorted({a.shape for a in arrays})[:4]}"
            )
        if not all(np.all(np.isfinite(a)) for a in arrays):
            raise FastTokenizerError("FastActionTokenizer.fit: chunks contain NaN or inf")
        coeffs = [_coefficients(a, scale) for a in arrays]
        flat = np.concatenate(coeffs)
        min_token, max_token = int(flat.min()), int(flat.max())
        alphabet = max_token - min_token + 1
        if alphabet > vocab_size:
            raise FastTokenizerError(
                f"FastActionTokenizer.fit: the data spans {alphabet} coefficient values at "
                f"scale={scale} (min {min_token}, max {max_token}) but vocab_size={vocab_size}; "
                "raise vocab_size, lower scale, or normalise the actions to [-1, 1] first"
            )
        bpe = Tokenizer(models.BPE())
        trainer = trainers.BpeTrainer(
            vocab_size=vocab_size,
            min_frequency=min_frequency,
            initial_alphabet=[chr(i) for i in range(alphabet)],
            special_tokens=[],
            show_progress=False,
        )
        bpe.train_from_iterator((_to_text(c - min_token) for c in coeffs), trainer=trainer)
        horizons = {a.shape[0] for a in arrays}
        return cls(
            bpe,
            scale=scale,
            min_token=min_token,
            max_token=max_token,
            time_horizon=horizons.pop() if len(horizons) == 1 else None,
            action_dim=dims.pop(),
            clip_range=clip_range,
            normalizer=normalizer,
        )

    # -- encoding -----------------------------------------------------------------------------
    def coefficients(self, chunk: np.ndarray) -> np.ndarray:
        """Rounded, scaled DCT coefficients of chunk [T, D], flattened frequency-major: int [T*D]."""
        x = np.asarray(chunk, dtype=np.float64)
        if x.ndim != 2:
            raise FastTokenizerError(
                f"FastActionTokenizer.encode: expected one chunk [T, D], got shape {x.shape}; "
                "use encode_batch for [N, T, D]"
            )
        if self.action_dim is not None and x.shape[1] != self.action_dim:
            raise FastTokenizerError(
                f"FastActionTokenizer.encode: chunk has D={x.shape[1]} but the tokenizer was "
                f"fitted on D={self.action_dim}"
            )
        if not np.all(np.isfinite(x)):
            raise FastTokenizerError("FastActionTokenizer.encode: chunk contains NaN or inf")
        return _coefficients(x, self.scale)

    def encode(self, chunk: np.ndarray, *, clip: bool = True) -> list[int]:
        """Normalised chunk [T, D] -> FAST ids.

        Coefficients outside the fitted [min_token, max_token] are clipped (clip=True) or raise
        FastTokenizerError (clip=False).
        """
        c = self.coefficients(chunk)
        if not clip and (c.min() < self.min_token or c.max() > self.max_token):
            raise FastTokenizerError(
                f"FastActionTokenizer.encode: coefficient range [{c.min()}, {c.max()}] exceeds the "
                f"fitted [{self.min_token}, {self.max_token}] (scale {self.scale}); normalise the "
                "chunk to [-1, 1], pass clip=True, or refit on wider data"
            )
        codes = np.clip(c, self.min_token, self.max_token) - self.min_token
        return self.bpe.encode(_to_text(codes)).ids

    def encode_batch(self, chunks: np.ndarray | Sequence[np.ndarray]) -> list[list[int]]:
        """Chunks [N, T, D] -> N id lists."""
        return [self.encode(c) for c in chunks]

    # -- decoding -----------------------------------------------------------------------------
    def try_decode(
        self,
        ids: Sequence[int] | np.ndarray,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        *,
        strict: bool = True,
    ) -> FastDecodeResult:
        """FAST ids -> FastDecodeResult with actions [T, D] (in clip_range) or a reason.

        strict: any id outside [0, vocab_size), code point outside the fitted range, or a
        coefficient count other than T*D rejects the sequence. relaxed: bad ids are dropped, code
        points clipped, coefficients truncated or zero-padded (high frequencies), and the repair is
        named in ``reason``.
        """
        T, D = self._shape(time_horizon, action_dim)
        ids = np.asarray(ids).reshape(-1)
        if ids.size and not np.issubdtype(ids.dtype, np.integer):
            return FastDecodeResult(None, f"ids must be integers, got dtype {ids.dtype}")
        notes: list[str] = []
        bad = (ids < 0) | (ids >= self.vocab_size)
        if bad.any():
            msg = f"{int(bad.sum())} id(s) outside [0, {self.vocab_size}), e.g. {int(ids[bad][0])}"
            if strict:
                return FastDecodeResult(None, msg)
            notes.append("dropped " + msg)
            ids = ids[~bad]
        parts = [self._codes[i] for i in ids.tolist()]
        codes = np.concatenate(parts) if parts else np.zeros(0, dtype=np.int64)
        out_of_range = (codes < 0) | (codes >= self.alphabet_size)
        if out_of_range.any():
            msg = (
                f"{int(out_of_range.sum())} code point(s) outside the fitted range "
                f"[0, {self.alphabet_size - 1}], e.g. {int(codes[out_of_range][0])}"
            )
            if strict:
                return FastDecodeResult(None, msg)
            notes.append("clipped " + msg)
            codes = np.clip(codes, 0, self.alphabet_size - 1)
        if codes.size != T * D:
            msg = f"{codes.size} coefficients for a [{T}, {D}] chunk (need {T * D})"
            if strict:
                return FastDecodeResult(None, msg)
            notes.append(("truncated " if codes.size > T * D else "zero-padded ") + msg)
            coeff = np.zeros(T * D, dtype=np.float64)
            n = min(codes.size, T * D)
            coeff[:n] = codes[:n] + self.min_token
        else:
            coeff = (codes + self.min_token).astype(np.float64)
        actions = scipy.fft.idct(coeff.reshape(T, D) / self.scale, axis=0, norm="ortho")
        lo, hi = self.clip_range
        if actions.min() < lo or actions.max() > hi:
            notes.append(f"actions clipped to [{lo}, {hi}]")
            actions = np.clip(actions, lo, hi)
        return FastDecodeResult(actions, "; ".join(notes) or None)

    def decode(
        self,
        ids: Sequence[int] | np.ndarray,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        *,
        strict: bool = False,
        report: bool = True,
    ) -> np.ndarray:
        """FAST ids -> normalised actions [T, D] in clip_range (relaxed by default, as released).

        With strict=True a malformed sequence raises FastDecodeError instead of being repaired.
        A relaxed decode that had to repair the ids (dropped, clipped, padded or truncated) says
        so with a ``FastRepairWarning`` naming the repair (``report=False``: the caller names it
        itself, e.g. from ``try_decode``); nothing is repaired silently.
        """
        res = self.try_decode(ids, time_horizon, action_dim, strict=strict)
        if res.actions is None:
            raise FastDecodeError(
                f"FastActionTokenizer.decode: rejected ids: {res.reason}; constrain generation "
                "to the FAST id range, or decode with strict=False to pad/truncate"
            )
        # clipping the decoded values into clip_range is the documented output range, not a repair
        notes = (res.reason or "").split("; ")
        repairs = [r for r in notes if r and not r.startswith("actions clipped")]
        if repairs and report:
            warnings.warn(
                f"FAST decode repaired the ids: {'; '.join(repairs)}",
                FastRepairWarning,
                stacklevel=2,
            )
        return res.actions

    def decode_actions(
        self,
        ids: Sequence[int] | np.ndarray,
        time_horizon: int | None = None,
        action_dim: int | None = None,
        *,
        strict: bool = False,
    ) -> np.ndarray:
        """FAST ids -> raw actions [T, D] through the attached QuantileNormalizer."""
        if self.normalizer is None:
            raise FastTokenizerError(
                "FastActionTokenizer.decode_actions: no normalizer attached; fit one with "
                "QuantileNormalizer.fit(actions) and pass normalizer= to fit()"
            )
        return self.normalizer.unnormalize(
            self.decode(ids, time_horizon, action_dim, strict=strict)
        )

    def _shape(self, time_horizon: int | None, action_dim: int | None) -> tuple[int, int]:
        T = time_horizon if time_horizon is not None else self.time_horizon
        D = action_dim if action_dim is not None else self.action_dim
        if T is None or D is None or T < 1 or D < 1:
            raise FastTokenizerError(
                f"FastActionTokenizer.decode: need time_horizon and action_dim >= 1, got "
                f"{T} and {D}; pass them (the tokenizer was fitted on mixed shapes)"
            )
        return int(T), int(D)

    # -- persistence --------------------------------------------------------------------------
    def save_pretrained(self, directory: str | Path) -> Path:
        """Write ``tokenizer.json`` (BPE), ``fast_config.json`` and, if any, ``normalizer.json``."""
        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        self.bpe.save(str(d / TOKENIZER_FILE))
        config = {
            "format": FORMAT,
            "scale": self.scale,
            "min_token": self.min_token,
            "max_token": self.max_token,
            "time_horizon": self.time_horizon,
            "action_dim": self.action_dim,
            "clip_range": list(self.clip_range),
            "vocab_size": self.vocab_size,
        }
        (d / CONFIG_FILE).write_text(json.dumps(config, indent=2))
        if self.normalizer is not None:
            self.normalizer.save(d)
        elif (d / NORMALIZER_FILE).exists():
            (d / NORMALIZER_FILE).unlink()
        return d

    @classmethod
    def default(cls) -> FastActionTokenizer:
        """The shipped default: ``sa_moe/assets/fast_tabletop`` (T=10, D=7, scale 10, with its
        QuantileNormalizer), fitted on scripted 10 Hz TabletopEnv chunks; regenerate with
        ``python -m sa_moe.assets.regenerate --what fast``."""
        from sa_moe.assets import FAST, asset_dir

        return cls.from_pretrained(asset_dir(FAST, must_have=TOKENIZER_FILE))

    @classmethod
    def from_pretrained(cls, directory: str | Path) -> FastActionTokenizer:
        """Load what ``save_pretrained`` wrote."""
        d = Path(directory)
        if not (d / CONFIG_FILE).is_file() or not (d / TOKENIZER_FILE).is_file():
            raise FastTokenizerError(
                f"FastActionTokenizer.from_pretrained: {d} lacks {CONFIG_FILE} or "
                f"{TOKENIZER_FILE}; point it at a directory written by save_pretrained"
            )
        cfg = json.loads((d / CONFIG_FILE).read_text())
        if cfg.get("format") != FORMAT:
            raise FastTokenizerError(
                f"FastActionTokenizer.from_pretrained: {d / CONFIG_FILE} has format "
                f"{cfg.get('format')!r}, expected {FORMAT!r}"
            )
        normalizer = QuantileNormalizer.load(d) if (d / NORMALIZER_FILE).is_file() else None
        return cls(
            Tokenizer.from_file(str(d / TOKENIZER_FILE)),
            scale=cfg["scale"],
            min_token=cfg["min_token"],
            max_token=cfg["max_token"],
            time_horizon=cfg.get("time_horizon"),
            action_dim=cfg.get("action_dim"),
            clip_range=tuple(cfg.get("clip_range", (-1.0, 1.0))),
            normalizer=normalizer,
        )

    def __repr__(self) -> str:
        return (
            f"FastActionTokenizer(vocab_size={self.vocab_size}, scale={self.scale}, "
            f"min_token={self.min_token}, max_token={self.max_token}, "
            f"time_horizon={self.time_horizon}, action_dim={self.action_dim})"
        )


def _coefficients(x: np.ndarray, scale: float) -> np.ndarray:
    return np.around(scipy.fft.dct(x, axis=0, norm="ortho") * scale).astype(np.int64).reshape(-1)


def _to_text(codes: np.ndarray) -> str:
    return "".join(map(chr, codes.tolist()))

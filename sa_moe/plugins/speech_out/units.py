"""Discrete speech units at 25 Hz: a k-means codebook over log-mel frames of the model's voice.

A unit is ``frames_per_unit = 4`` consecutive output log-mel frames (``mel.py``: 40 ms, a vector
of ``4 * 80 = 320`` values); the codebook's ``K`` centroids are fitted by k-means (k-means++
seeding from a seeded generator, then Lloyd iterations, float64 in numpy: deterministic on CPU) on
espeak-ng renders of the training answers (``answer_texts``: the QA corpus's train answers,
"Action Cancelled." and the defective-instruction rejections), spoken by the model's one voice
(``render.MODEL_VOICE``). ``encode`` maps a waveform to unit ids, ``decode`` ids to the centroid
log-mel (the untrained unit-to-mel decoder). The shipped codebook is ``sa_moe/assets/speech_units``
(``python -m sa_moe.assets.regenerate --what units``; its README holds the measured quality).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import torch

from sa_moe.errors import SaMoeError

from .mel import MelConfig, SynthMel

UNITS_ASSET = "speech_units"  #: the shipped codebook's folder in ``sa_moe/assets``
CODEBOOK_FILE, CONFIG_FILE = "codebook.safetensors", "config.json"
DEFAULT_K = 512
FIT_SEED = 0
FIT_ITERS = 30


class UnitCodebookError(SaMoeError, ValueError):
    """A codebook file or request that does not fit (names the file or value and the fix)."""


def unit_frames(logmel: torch.Tensor, frames_per_unit: int) -> torch.Tensor:
    """Log-mel ``[T, n_mels]`` -> unit vectors ``[T // f, f * n_mels]`` (a tail < f is dropped)."""
    u = logmel.shape[0] // frames_per_unit
    return logmel[: u * frames_per_unit].reshape(u, frames_per_unit * logmel.shape[1])


def padded(wave: np.ndarray, samples_per_unit: int) -> np.ndarray:
    """``wave`` zero-padded to whole units (``ceil(S / samples_per_unit)`` units)."""
    n = -(-len(wave) // samples_per_unit) * samples_per_unit
    return np.pad(np.asarray(wave, dtype=np.float32), (0, n - len(wave)))


def fit_kmeans(x: np.ndarray, k: int, iters: int = FIT_ITERS, seed: int = FIT_SEED) -> np.ndarray:
    """k-means++ seeding then ``iters`` Lloyd steps over ``x`` ``[N, D]``; returns ``[k, D]``.

    float64 sums and float32 distances (torch, on the calling thread count) and a
    ``numpy.random.default_rng(seed)``: the same data gives the same centroids. An empty cluster
    is re-seeded at the point farthest from its centroid."""
    xt = torch.as_tensor(np.asarray(x, dtype=np.float64))
    n = xt.shape[0]
    if n < k:
        raise UnitCodebookError(
            f"k-means needs at least k={k} unit frames, got {n}; render more text or lower k"
        )
    rng = np.random.default_rng(seed)
    sq = (xt**2).sum(1)
    idx = [int(rng.integers(n))]
    d2 = (sq - 2 * xt @ xt[idx[0]] + sq[idx[0]]).clamp(min=0)
    for _ in range(1, k):  # k-means++
        p = (d2 / d2.sum()).numpy() if float(d2.sum()) > 0 else np.full(n, 1.0 / n)
        idx.append(int(rng.choice(n, p=p / p.sum())))
        d2 = torch.minimum(d2, (sq - 2 * xt @ xt[idx[-1]] + sq[idx[-1]]).clamp(min=0))
    cb = xt[idx].clone()
    for _ in range(iters):
        assign, dist = _nearest(xt, sq, cb)
        counts = torch.bincount(assign, minlength=k)
        sums = torch.zeros_like(cb).index_add_(0, assign, xt)
        empty = torch.nonzero(counts == 0).flatten().tolist()
        cb = torch.where(counts[:, None] > 0, sums / counts.clamp(min=1)[:, None], cb)
        far = torch.argsort(dist, descending=True, stable=True)[: len(empty)].tolist()
        for j, f in zip(empty, far, strict=False):
            cb[j] = xt[f]
    return cb.numpy()


def _nearest(
    x: torch.Tensor, sq: torch.Tensor, cb: torch.Tensor
) -> tuple[torch.Tensor, torch.Tensor]:
    c32 = cb.float()
    d = sq.float()[:, None] - 2.0 * x.float() @ c32.T + (c32**2).sum(1)[None]
    a = d.argmin(1)
    return a, d[torch.arange(len(x)), a].double()


@dataclass(frozen=True)
class UnitCodebookConfig:
    """What a codebook file says about itself."""

    size: int
    mel: dict
    seed: int = FIT_SEED
    iters: int = FIT_ITERS
    voice: dict | None = None


class UnitCodebook:
    """``K`` centroids ``[K, frames_per_unit * n_mels]`` of unit log-mel vectors.

    ``encode(wave [S]) -> LongTensor [ceil(S / 640)]``; ``decode(ids [U]) -> logmel [4 U, n_mels]``.
    """

    def __init__(self, centroids: torch.Tensor, mel: MelConfig | None = None, **meta) -> None:
        self.mel_config = mel or MelConfig()
        c = self.mel_config
        if centroids.ndim != 2 or centroids.shape[1] != c.frames_per_unit * c.n_mels:
            raise UnitCodebookError(
                f"centroids have shape {tuple(centroids.shape)}; a codebook for {c.frames_per_unit} "
                f"frames of {c.n_mels} mel bins is [K, {c.frames_per_unit * c.n_mels}]"
            )
        self.centroids = centroids.float().contiguous()  # [K, frames_per_unit * n_mels]
        self.meta = meta
        self._mel: SynthMel | None = None

    @property
    def size(self) -> int:
        """K."""
        return int(self.centroids.shape[0])

    @property
    def mel(self) -> SynthMel:
        if self._mel is None:
            self._mel = SynthMel(self.mel_config)
        return self._mel

    def unit_vectors(self, wave: np.ndarray) -> torch.Tensor:
        """``[U, 320]`` unit vectors of ``wave`` padded to whole units."""
        c = self.mel_config
        lm = self.mel.logmel(padded(wave, c.samples_per_unit))
        return unit_frames(lm, c.frames_per_unit)

    def nearest(self, vectors: torch.Tensor) -> torch.Tensor:
        """Unit vectors ``[U, D]`` -> ids ``[U]`` of the nearest centroids (float64 distances)."""
        x, cb = vectors.double(), self.centroids.double()
        d = (x**2).sum(1, keepdim=True) - 2 * x @ cb.T + (cb**2).sum(1)[None]
        return d.argmin(1)

    def encode(self, wave: np.ndarray) -> torch.Tensor:
        """A waveform at 16 kHz -> unit ids ``[ceil(S / samples_per_unit)]``."""
        return self.nearest(self.unit_vectors(wave))

    def decode(self, ids: torch.Tensor | Sequence[int]) -> torch.Tensor:
        """Unit ids ``[U]`` -> the centroids' log-mel ``[U * frames_per_unit, n_mels]``."""
        ids = torch.as_tensor(ids, dtype=torch.long)
        return self.centroids[ids].reshape(-1, self.mel_config.n_mels)

    # ---- files ------------------------------------------------------------------------------
    def save(self, directory: str | Path, **extra) -> Path:
        """``codebook.safetensors`` (float32 centroids) and ``config.json`` in ``directory``."""
        from safetensors.torch import save_file

        d = Path(directory)
        d.mkdir(parents=True, exist_ok=True)
        # float16 on disk (log-mel values in [-12, 5]: rounding below 0.004 nats), float32 loaded
        save_file({"centroids": self.centroids.half()}, str(d / CODEBOOK_FILE))
        meta = {"size": self.size, "mel": self.mel_config.to_dict(), **self.meta, **extra}
        (d / CONFIG_FILE).write_text(json.dumps(meta, indent=2, sort_keys=True) + "\n")
        return d

    @classmethod
    def load(cls, directory: str | Path) -> UnitCodebook:
        """A codebook saved by ``save``."""
        from safetensors.torch import load_file

        d = Path(directory)
        for f in (CODEBOOK_FILE, CONFIG_FILE):
            if not (d / f).is_file():
                raise UnitCodebookError(
                    f"unit codebook {str(d)!r} has no {f}; regenerate the shipped one with "
                    "`python -m sa_moe.assets.regenerate --what units` or point at a folder "
                    "written by UnitCodebook.save"
                )
        meta = json.loads((d / CONFIG_FILE).read_text())
        mel = MelConfig(**meta.pop("mel"))
        meta.pop("size", None)
        return cls(load_file(str(d / CODEBOOK_FILE))["centroids"], mel, **meta)

    @classmethod
    def default(cls) -> UnitCodebook:
        """The shipped codebook (``sa_moe/assets/speech_units``)."""
        from sa_moe.assets import assets_root

        return cls.load(assets_root() / UNITS_ASSET)  # a missing one: the regenerate command


# ---- the default's data and fit ---------------------------------------------------------------
def answer_texts(split: str = "train") -> list[str]:
    """What the model says, to fit units on: the QA answers of ``split`` and, for ``train``,
    "Action Cancelled." and the defective-instruction rejections (in a fixed order, deduplicated)."""
    from sa_moe.tasks.qa_corpus import qa_pairs

    texts = [p.answer for p in qa_pairs(split)]
    if split == "train":
        from sa_moe.assets import CORPUS, asset_dir

        texts.append("Action Cancelled.")
        rows = (asset_dir(CORPUS) / "defective.tsv").read_text().splitlines()[1:]
        texts += [r.split("\t")[2] for r in rows if r.count("\t") >= 2]
    return list(dict.fromkeys(t.strip() for t in texts if t.strip()))


@dataclass
class UnitFitReport:
    """The default codebook's fit and held-out quality (log-mel in nats; frames of speech only
    where said: frames within 40 dB of the render's loudest)."""

    size: int
    train_texts: int
    train_units: int
    eval_texts: int
    eval_units: int
    train_seconds_of_speech: float
    eval_logmel_mae: float  # |logmel - decode(encode)| over held-out frames
    eval_logmel_mae_speech: float
    mean_frame_mae: float  # baseline: every unit replaced by the mean training unit
    mean_frame_mae_speech: float
    vocoded_logmel_mae_speech: float  # Griffin-Lim of the true mel, re-analysed (vocoder floor)
    vocoded_units_logmel_mae_speech: float  # Griffin-Lim of the unit mel, re-analysed
    codebook_usage: float  # share of the K units used on held-out renders
    perplexity: float  # exp(entropy) of held-out unit frequencies
    seconds: float


def _speech_mask(lm: torch.Tensor) -> torch.Tensor:
    energy = lm.max(1).values
    return energy > energy.max() - np.log(100.0)  # within 40 dB (magnitude) of the peak


def fit_default_units(
    k: int = DEFAULT_K, *, eval_texts: int = 100, seed: int = FIT_SEED, iters: int = FIT_ITERS
) -> tuple[UnitCodebook, UnitFitReport]:
    """Render ``answer_texts("train")``, fit ``k`` units, measure on the first ``eval_texts``
    validation answers that are not train answers; returns the codebook and its report."""
    import time

    t0 = time.perf_counter()
    threads = torch.get_num_threads()
    torch.set_num_threads(1)  # one thread: the same sums in the same order on every machine
    try:
        return _fit_default_units(k, eval_texts, seed, iters, t0)
    finally:
        torch.set_num_threads(threads)


def _fit_default_units(
    k: int, eval_texts: int, seed: int, iters: int, t0: float
) -> tuple[UnitCodebook, UnitFitReport]:
    import time

    from .render import MODEL_VOICE, render
    from .vocoder import StreamingGriffinLim

    mel = MelConfig()
    probe = UnitCodebook(torch.zeros(1, mel.frames_per_unit * mel.n_mels), mel)
    train = answer_texts("train")
    vecs = [probe.unit_vectors(render(t).wave) for t in train]
    x = torch.cat(vecs).double().numpy()
    cb = UnitCodebook(
        torch.from_numpy(fit_kmeans(x, k, iters, seed)).half().float(),  # as shipped (float16)
        mel,
        seed=seed,
        iters=iters,
        voice=asdict(MODEL_VOICE),
        fitted_on="answer_texts('train'): QA train answers, 'Action Cancelled.', rejections",
    )
    seen = set(train)  # splits are by question: some validation answers are train answers too
    held = [t for t in answer_texts("validation") if t not in seen][:eval_texts]
    mean_unit = torch.from_numpy(x.mean(0)).float()
    voc = StreamingGriffinLim(mel)
    err, err_s, base, base_s, vt, vu, ids_all, n_units = [], [], [], [], [], [], [], 0
    for t in held:
        wave = padded(render(t).wave, mel.samples_per_unit)
        lm = cb.mel.logmel(wave)
        ids = cb.encode(wave)
        ids_all.append(ids)
        n_units += len(ids)
        rec = cb.decode(ids)
        speech = _speech_mask(lm)
        e = (rec - lm).abs().mean(1)
        b = (mean_unit.reshape(-1, mel.n_mels).repeat(len(ids), 1) - lm).abs().mean(1)
        err.append(e), err_s.append(e[speech]), base.append(b), base_s.append(b[speech])
        for src, out in ((lm, vt), (rec, vu)):
            y = voc.push(voc.new_state(), cb.mel.magnitude(src))
            out.append((cb.mel.logmel(y) - lm).abs().mean(1)[speech])
    ids = torch.cat(ids_all)
    freq = torch.bincount(ids, minlength=k).double() / len(ids)
    nz = freq[freq > 0]
    report = UnitFitReport(
        size=k,
        train_texts=len(train),
        train_units=len(x),
        eval_texts=len(held),
        eval_units=n_units,
        train_seconds_of_speech=len(x) / mel.unit_rate,
        eval_logmel_mae=float(torch.cat(err).mean()),
        eval_logmel_mae_speech=float(torch.cat(err_s).mean()),
        mean_frame_mae=float(torch.cat(base).mean()),
        mean_frame_mae_speech=float(torch.cat(base_s).mean()),
        vocoded_logmel_mae_speech=float(torch.cat(vt).mean()),
        vocoded_units_logmel_mae_speech=float(torch.cat(vu).mean()),
        codebook_usage=float((freq > 0).double().mean()),
        perplexity=float(torch.exp(-(nz * nz.log()).sum())),
        seconds=time.perf_counter() - t0,
    )
    return cb, report


def build_default_units(out: str | Path | None = None, k: int = DEFAULT_K) -> UnitFitReport:
    """Fit the default codebook (``fit_default_units``) and write it with ``fit_report.json`` and
    a ``README.md`` into ``out`` (default: the shipped ``sa_moe/assets/speech_units``)."""
    from sa_moe.assets import assets_root

    d = Path(out) if out is not None else assets_root() / UNITS_ASSET
    cb, r = fit_default_units(k)
    cb.save(d)
    (d / "fit_report.json").write_text(json.dumps(asdict(r), indent=2) + "\n")
    size_kb = (d / CODEBOOK_FILE).stat().st_size / 1024
    (d / "README.md").write_text(
        f"""# speech_units: the embedded speech output's unit codebook

{r.size} discrete speech units at 25 Hz: k-means centroids of 4 consecutive output log-mel frames
(`sa_moe.plugins.speech_out.mel`: 16 kHz, Hann 640, hop 160, 80 Slaney mel bins, natural log; a
unit is 40 ms, a 320-value vector). Load it with `UnitCodebook.default()`
(`sa_moe.plugins.speech_out.units`); `codebook.safetensors` holds the centroids (float16,
{size_kb:.0f} KiB), `config.json` the mel settings, the voice and this report.

Fitted on espeak-ng renders by the model's voice (`render.MODEL_VOICE`: en-us, 175 wpm) of
{r.train_texts} texts: the QA corpus's train answers, "Action Cancelled." and the
defective-instruction rejections ({r.train_units} units, {r.train_seconds_of_speech:.0f} s);
k-means++ seeding (seed {FIT_SEED}) and {FIT_ITERS} Lloyd iterations. Held out: {r.eval_texts}
validation answers that are no train answer ({r.eval_units} units).

| held-out log-mel, mean absolute error (nats) | all frames | speech frames |
|---|---|---|
| through the units (`decode(encode(wave))`) | {r.eval_logmel_mae:.3f} | {r.eval_logmel_mae_speech:.3f} |
| every unit = the mean training unit (baseline) | {r.mean_frame_mae:.3f} | {r.mean_frame_mae_speech:.3f} |
| Griffin-Lim (32 iterations) of the true mel, re-analysed (the vocoder's floor) | | {r.vocoded_logmel_mae_speech:.3f} |
| Griffin-Lim of the units' mel, re-analysed against the true mel | | {r.vocoded_units_logmel_mae_speech:.3f} |

Speech frames: within 40 dB of each render's loudest. Units used on the held-out answers:
{r.codebook_usage:.0%} of {r.size}; perplexity {r.perplexity:.0f}. Fit time {r.seconds:.0f} s.

Reproduce (deterministic on CPU, seeded):

    python -m sa_moe.assets.regenerate --what units
"""
    )
    return r

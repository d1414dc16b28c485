"""Speech-output measures: the model's own voice, transcribed back by an ASR judge, against espeak.

When the evaluated session speaks (a ``speech_output`` in the experiment, or one a checkpoint
trained: ``sa_moe.checkpoints.with_checkpoint_voice``), each episode's voice is kept as
``out/audio/<task>-<i>.wav`` (the model's track at its own rate, silence where it says nothing) and
measured in the worker that played it (``keep_voice``); what is measured goes into the record's
``speech_out`` field, so the metrics below read plain records:

- **the ASR judge** (``eval.asr_judge=DIR``, ``AsrJudge``): a checkpoint (a training ``out``, one
  step directory or an export; safetensors only) of a model that does ASR: a ``speech_alone``
  stage-1 run or any experiment with a speech expert. A waveform is transcribed by playing it
  through that model's own ``DuplexSession`` in the ``asr`` task's mode and prompt
  (``sa_moe.tasks.speech.ASR``): ``run_episode`` with one utterance at ``LEAD_SECONDS`` whose
  audio is the waveform (resampled to 16 kHz, silence trimmed), for the time the ASR task gives a
  reply of that length; the words it says are the transcript. Greedy, seed 0: deterministic.
- ``speech_out/s2s_qa_accuracy`` (rate): spoken-QA and speaking-while-acting answers, the judge's
  transcript of the model's voice scored by the evaluation's QA judge against the accepted forms
  (an episode that crashed or said nothing fails);
- ``speech_out/wer_model``: word errors of the transcript of the model's voice against the words
  the model said (``jiwer``, lower case, punctuation removed; errors / words summed over episodes);
- ``speech_out/wer_cascade``: the same for the model's words spoken by espeak-ng with the model's
  voice (``sa_moe.plugins.speech_out.render``, the cascade baseline);
- ``speech_out/wer_espeak``: the episode's reference reply spoken by espeak-ng, transcribed against
  itself: the judge's own floor on these sentences;
- ``speech_out/mcd_db`` (mean): mel-cepstral distortion of the model's voice against the espeak
  render of the same words (needs no judge, measured whenever the model speaks): 13 mel-cepstral
  coefficients ``c1..c13`` (``c0``, the level, excluded) per 10 ms frame of the speech output's
  log-mel (``SynthMel``: 40 ms Hann window, 80 bins, natural log of the amplitude, floored
  ``FLOOR_DB`` below its loudest bin), as true cepstra (``scipy.fft.dct`` type II / ``2 n_mels``);
  leading and trailing silence trimmed, at most ``MCD_MAX_SECONDS`` of each; frames aligned by
  dynamic time warping on their Euclidean distance;
  ``MCD = 10 / ln 10 * sqrt(2 * sum_k (c_k - c'_k)^2)`` averaged over the aligned frame pairs [dB].
  Read it beside the WER: DTW lets any sequence of speech-like frames find close partners, so an
  untrained voice babbling codebook centroids scores about 4.6 dB, below two different espeak
  sentences (5.1 dB); the same sentence in another espeak voice scores 0.6 to 4.3 dB.

The DTW is our own numpy one (``dtw``): no installed package has a public one (transformers'
Whisper keeps a private pure-Python double loop).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from .errors import EvalError
from .measure import Judge, Metric, _mean, _rate, _wer_words
from .records import EvalEpisode

if TYPE_CHECKING:
    from sa_moe.checkpoints import CheckpointRef

KEY = "eval.asr_judge"
RATE = 16_000  # what the judge hears and what MCD is computed at
LEAD_SECONDS = 0.5  # when the utterance starts in the judge's episode
MCD_COEFFICIENTS = 13  # c1..c13
TRIM_DB = 40.0  # silence: frames more than this below the loudest frame (at the ends)
MCD_MAX_SECONDS = 30.0  # each side's speech at most (DTW: two [3000, 3000] float64 matrices)
FLOOR_DB = 60.0  # the log-mel's dynamic range for MCD (below the loudest bin)
MCD_SCALE = 10.0 / math.log(10.0) * math.sqrt(2.0)
QA_TASKS = ("spoken_qa", "speaking_while_acting")
METRICS = (
    "speech_out/s2s_qa_accuracy",
    "speech_out/wer_model",
    "speech_out/wer_cascade",
    "speech_out/wer_espeak",
    "speech_out/mcd_db",
)


# ---------------------------------------------------------------------------------- signal
def trim_silence(wave: np.ndarray, sample_rate: int = RATE, top_db: float = TRIM_DB) -> np.ndarray:
    """``wave`` without its leading and trailing frames (10 ms) quieter than ``top_db`` below
    its loudest frame (an all-silent wave: empty)."""
    x = np.asarray(wave, dtype=np.float32).reshape(-1)
    hop = max(1, sample_rate // 100)
    n = len(x) // hop
    if n == 0:
        return x[:0]
    rms = np.sqrt(np.mean(x[: n * hop].reshape(n, hop).astype(np.float64) ** 2, axis=1))
    peak = float(rms.max())
    if peak <= 1e-8:
        return x[:0]
    loud = np.flatnonzero(rms >= peak * 10.0 ** (-top_db / 20.0))
    return x[loud[0] * hop : min(len(x), (loud[-1] + 1) * hop)]


def mel_cepstrum(wave: np.ndarray, sample_rate: int = RATE) -> np.ndarray:
    """Mel-cepstral coefficients ``c1..c13`` per 10 ms frame: float64 ``[frames, 13]``.

    The speech output's log-mel (``SynthMel``, natural log of the mel amplitude) floored at
    ``FLOOR_DB`` below the utterance's loudest bin (digital silence in espeak's pauses and a
    vocoder's noise floor then read alike), then the cepstrum ``c_k = DCT-II(x)_k / (2 n_mels)``
    (``scipy.fft.dct``, unnormalised), so that ``x_n = c_0 + 2 sum_k c_k cos(pi k (2n+1) / 2N)``
    and the MCD formula is the log-spectral distance it is defined as."""
    from scipy.fft import dct

    x = np.asarray(wave, dtype=np.float32)
    if sample_rate != RATE:
        from sa_moe.plugins.speech.audio import resample

        x = resample(x, sample_rate, RATE)
    logmel = _synth_mel().logmel(x).double().numpy()  # [T, 80]
    if not len(logmel):
        return np.zeros((0, MCD_COEFFICIENTS))
    logmel = np.maximum(logmel, logmel.max() - FLOOR_DB / 20.0 * math.log(10.0))
    c = dct(logmel, type=2, axis=-1) / (2.0 * logmel.shape[1])
    return c[:, 1 : 1 + MCD_COEFFICIENTS]


_MEL: list[Any] = []


def _synth_mel() -> Any:
    if not _MEL:
        from sa_moe.plugins.speech_out.mel import SynthMel

        _MEL.append(SynthMel())
    return _MEL[0]


def dtw(cost: np.ndarray) -> tuple[float, list[tuple[int, int]]]:
    """Dynamic time warping of a cost matrix ``[N, M]`` (steps: diagonal, down, right; from
    ``(0, 0)`` to ``(N-1, M-1)``): the least total cost of a monotonic path and that path.

    Each row is solved at once: with ``t[j]`` the best way into ``(i, j)`` from the row above and
    ``S`` the running sum of the row's costs, ``D[i, j] = S[j] + min_{k <= j} (t[k] - S[k])``
    (a running minimum), so the loop is over rows only. Ties prefer the diagonal.
    """
    c = np.asarray(cost, dtype=np.float64)
    if c.ndim != 2 or not c.size:
        raise EvalError(f"dtw needs a non-empty [N, M] cost matrix, got shape {c.shape}")
    n, m = c.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        row = c[i - 1]
        into = row + np.minimum(acc[i - 1, :-1], acc[i - 1, 1:])
        run = np.cumsum(row)
        acc[i, 1:] = run + np.minimum.accumulate(into - run)
    path = [(n - 1, m - 1)]
    i, j = n, m
    while (i, j) != (1, 1):
        steps = ((i - 1, j - 1), (i - 1, j), (i, j - 1))
        i, j = steps[int(np.argmin([acc[s] for s in steps]))]
        path.append((i - 1, j - 1))
    path.reverse()
    return float(acc[n, m]), path


def mcd(ref: np.ndarray, test: np.ndarray) -> float:
    """Mel-cepstral distortion [dB] of two coefficient sequences ``[T, K]`` and ``[T', K]``:
    DTW-aligned on the Euclidean distance, averaged over the aligned frame pairs."""
    from scipy.spatial.distance import cdist

    a, b = np.asarray(ref, np.float64), np.asarray(test, np.float64)
    if not len(a) or not len(b):
        raise EvalError("mcd of an empty sequence: there is no speech to compare")
    dist = cdist(a, b)  # [T, T'] Euclidean
    _, path = dtw(dist)
    rows, cols = np.array(path).T
    return float(MCD_SCALE * dist[rows, cols].mean())


def mel_cepstral_distortion(
    ref: np.ndarray, test: np.ndarray, sample_rate: int = RATE, trim: bool = True
) -> float:
    """MCD [dB] of waveform ``test`` against ``ref`` (both at ``sample_rate``; silence at the
    ends trimmed first; each cut at ``MCD_MAX_SECONDS``, which bounds the DTW's memory)."""
    if trim:
        ref, test = trim_silence(ref, sample_rate), trim_silence(test, sample_rate)
    cap = int(MCD_MAX_SECONDS * sample_rate)
    return mcd(mel_cepstrum(ref[:cap], sample_rate), mel_cepstrum(test[:cap], sample_rate))


# ---------------------------------------------------------------------------------- words
def wer_words(text: str) -> list[str]:
    """The words a word error rate compares: lower case, apostrophes dropped, punctuation as
    spaces (as ``speech/asr_wer``)."""
    return _wer_words(str(text))


def word_errors(reference: str, hypothesis: str) -> tuple[int, int]:
    """(substitutions + deletions + insertions, reference words) of ``hypothesis`` (``jiwer``)."""
    import jiwer

    ref, hyp = " ".join(wer_words(reference)), " ".join(wer_words(hypothesis))
    if not ref:
        raise EvalError(f"word_errors: the reference {reference!r} has no words")
    if not hyp:
        return len(ref.split()), len(ref.split())
    out = jiwer.process_words(ref, hyp)
    return out.substitutions + out.deletions + out.insertions, len(ref.split())


# ---------------------------------------------------------------------------------- the judge
def check_judge(path: Any) -> CheckpointRef:
    """The ``CheckpointRef`` of ``eval.asr_judge=path``, refused (``EvalError`` naming the key,
    the value and the way out) unless it is a safetensors checkpoint of a model with a speech
    expert; nothing is built."""
    from sa_moe.checkpoints import open_checkpoint

    where = f"{KEY}={path}"
    way_out = (
        "give the out of a speech_alone stage-1 run (sa-moe train experiment=speech_alone ...), "
        "one of its checkpoints/<step> directories or an export of any experiment with a speech "
        f"expert, or {KEY}=null (no speech-to-speech metrics)"
    )
    if not isinstance(path, (str, Path)) or str(path).strip() in ("", "auto", "none", "None"):
        raise EvalError(f"{where}: not a checkpoint directory; {way_out}")
    given = Path(str(path)).expanduser()
    if not given.is_dir():
        what = "is a file" if given.exists() else "does not exist"
        raise EvalError(f"{where}: {given} {what}; {way_out}")
    ref = open_checkpoint(str(path), where=where)
    if ref.kind == "dcp":
        raise EvalError(
            f"{where}: {ref.path} is a distributed (DCP) checkpoint, resume state only; the judge "
            f"loads safetensors: export it (sa-moe export {ref.path} out=DIR) and {way_out}"
        )
    config = ref.config
    experts = list((config.get("model") or {}).get("experts") or [])
    speech = (config.get("modalities") or {}).get("speech")
    if "speech" not in experts or not speech:
        raise EvalError(
            f"{where}: its experiment {config.get('name')!r} has no speech expert with speech "
            f"input (experts {experts}); it cannot transcribe: {way_out}"
        )
    return ref


def asr_mode_prompt() -> tuple[str, str]:
    """The ``asr`` task's layout mode and system prompt (``sa_moe.tasks.speech.ASR``)."""
    from sa_moe.tasks import make_task

    sc = make_task("asr").scenario(0, "test")
    return sc.mode, sc.prompt


@dataclass
class JudgeInfo:
    """Which ASR judged: the path as given, the checkpoint's label, experiment and step."""

    path: str
    label: str
    experiment: str | None
    step: int | None

    def to_json(self) -> dict[str, Any]:
        return {"path": self.path, "label": self.label, "experiment": self.experiment,
                "step": self.step}  # fmt: skip


_INFO: dict[str, JudgeInfo] = {}


def judge_info(path: Any) -> JudgeInfo:
    """``JudgeInfo`` of the judge at ``path`` (checked on first use in a process, then kept:
    the check hashes every file of the checkpoint)."""
    if str(path) not in _INFO:
        ref = check_judge(path)
        _INFO[str(path)] = JudgeInfo(str(path), ref.label, ref.experiment, ref.step)
    return _INFO[str(path)]


class AsrJudge:
    """An ASR model from a checkpoint that transcribes waveforms (see the module docstring)."""

    def __init__(self, path: str | Path) -> None:
        from sa_moe.checkpoints import system_from_checkpoint
        from sa_moe.runtime.session import DuplexSession

        ref = check_judge(path)
        self.info = JudgeInfo(str(path), ref.label, ref.experiment, ref.step)
        mode, self.prompt = asr_mode_prompt()
        system = system_from_checkpoint(ref)
        system.model.eval()
        self.system = system.for_mode(mode)
        self.session = DuplexSession(
            self.system, task=self.prompt, temperature=0.0, seed=0, speech_output=None
        )

    def transcribe(self, wave: np.ndarray, sample_rate: int = RATE) -> str:
        """The judge's transcript of ``wave`` (float ``[samples]`` at ``sample_rate``); '' for
        silence."""
        from sa_moe.runtime.loop import Utterance, run_episode
        from sa_moe.tasks.scenario import answer_seconds

        from .live import TAIL, NullEnv

        x = np.asarray(wave, dtype=np.float32)
        if sample_rate != RATE and len(x):
            from sa_moe.plugins.speech.audio import resample

            x = resample(x, sample_rate, RATE)
        x = trim_silence(x, RATE)
        if not len(x):
            return ""
        dur = len(x) / RATE
        # the ASR task's reply time for a transcript as long as espeak says in `dur` (~16 chars/s)
        seconds = LEAD_SECONDS + dur + answer_seconds("x" * int(16 * dur)) + TAIL
        rec, _ = run_episode(
            self.session,
            NullEnv(),
            [Utterance(LEAD_SECONDS, "(speech output)", "utterance")],
            synthesize=lambda _text, _seed: x,
            seconds=seconds,
            seed=0,
            progress=False,
        )
        B = float(self.system.layout.block_seconds)
        said = [b.said.strip() for b in rec.blocks if b.t + B > LEAD_SECONDS and b.said.strip()]
        return " ".join(said)


# ---------------------------------------------------------------------------------- per episode
def said_words(ep: EvalEpisode) -> str:
    """Everything the model said in the episode, in order."""
    return " ".join(b.said.strip() for b in ep.blocks if b.said.strip())


def reference_text(ep: EvalEpisode) -> str | None:
    """The episode's first reference reply with a text (an answer, a transcript), else None."""
    return next((r.text for r in ep.references if r.text and wer_words(r.text)), None)


def _render(text: str) -> np.ndarray | None:
    from sa_moe.plugins.speech.tts import EspeakError
    from sa_moe.plugins.speech_out.render import render

    if not wer_words(text):
        return None
    try:
        return render(text, sample_rate=RATE).wave
    except EspeakError:
        return None


def audio_path(out: Path, ep: EvalEpisode) -> Path:
    """Where episode ``ep``'s voice is kept."""
    return Path(out) / "audio" / f"{ep.name}.wav"


def keep_voice(
    ep: EvalEpisode, wave: np.ndarray, sample_rate: int, out: Path, judge: AsrJudge | None
) -> None:
    """Write the model's voice of ``ep`` to ``out/audio/<name>.wav`` and measure it into
    ``ep.speech_out``: the words said, the MCD against espeak and, with a ``judge``, the
    transcripts of the model's voice (``model``), of the cascade (``cascade``) and of the reference
    spoken by espeak (``espeak``), and the seconds all this took (``measure_s``)."""
    import time

    import soundfile as sf

    t0 = time.perf_counter()
    path = audio_path(out, ep)
    path.parent.mkdir(parents=True, exist_ok=True)
    x = np.clip(np.asarray(wave, dtype=np.float32), -1.0, 1.0)
    tmp = path.with_name(f".{path.stem}.tmp.wav")
    sf.write(str(tmp), x, int(sample_rate), subtype="PCM_16")
    tmp.replace(path)
    if sample_rate != RATE and len(x):
        from sa_moe.plugins.speech.audio import resample

        x = resample(x, sample_rate, RATE)
    voice = trim_silence(x, RATE)
    words = said_words(ep)
    ep.speech_out = so = {
        "wav": path.relative_to(out).as_posix(),
        "sample_rate": int(sample_rate),
        "seconds": round(len(wave) / float(sample_rate), 4),
        "voice_seconds": round(len(voice) / RATE, 4),
        "words": words,
    }
    cascade = _render(words) if words else None
    if cascade is not None and len(voice):
        so["mcd_db"] = mel_cepstral_distortion(cascade, voice, RATE)
        so["mcd_cut"] = max(len(voice), len(trim_silence(cascade))) > MCD_MAX_SECONDS * RATE
    if judge is not None:
        ref = reference_text(ep)
        espeak = _render(ref) if ref else None
        so["judge"] = judge.info.path
        so["reference"] = ref
        so["transcripts"] = {
            "model": judge.transcribe(voice, RATE),
            "cascade": None if cascade is None else judge.transcribe(cascade, RATE),
            "espeak": None if espeak is None else judge.transcribe(espeak, RATE),
        }
    so["measure_s"] = round(time.perf_counter() - t0, 3)


# ---------------------------------------------------------------------------------- metrics
def _transcript(ep: EvalEpisode, which: str) -> str | None:
    so = ep.speech_out or {}
    return (so.get("transcripts") or {}).get(which)


def s2s_qa_accuracy(episodes: Sequence[EvalEpisode], judge: Judge) -> Metric:
    """Speech-to-speech QA: the judge's transcript of the model's voice holds an accepted form
    (spoken-QA and speaking-while-acting episodes; none said or crashed: a failure)."""
    verdicts = []
    for e in episodes:
        if e.task not in QA_TASKS:
            continue
        heard = _transcript(e, "model") or ""
        accepted = e.fields.get("accepted") or [e.fields.get("reference", "")]
        ok = e.error is None and bool(heard.strip()) and bool(judge(heard, accepted))
        verdicts.append((e.key, ok))
    return _rate("speech_out/s2s_qa_accuracy", verdicts)


def _wer(name: str, pairs: Sequence[tuple[Any, str | None, str | None]]) -> Metric:
    samples = {}
    for key, ref, hyp in pairs:
        if ref and wer_words(ref) and hyp is not None:
            samples[key] = tuple(float(v) for v in word_errors(ref, hyp))
    return Metric(name, "mean", samples)


def speech_out_metrics(
    episodes: Sequence[EvalEpisode], judge: Judge, asr_judge: str | None
) -> dict[str, Metric]:
    """The speech-output metrics of the module docstring (the WERs and S2S QA need
    ``asr_judge``); {} when no episode kept the model's voice."""
    voiced = [e for e in episodes if e.speech_out]
    if not voiced:
        return {}
    out: dict[str, Any] = {}
    if asr_judge is not None:
        out[METRICS[0]] = s2s_qa_accuracy(episodes, judge)
        out[METRICS[1]] = _wer(METRICS[1], [(e.key, e.speech_out.get("words"),
                                             _transcript(e, "model")) for e in voiced])  # fmt: skip
        out[METRICS[2]] = _wer(METRICS[2], [(e.key, e.speech_out.get("words"),
                                             _transcript(e, "cascade")) for e in voiced])  # fmt: skip
        out[METRICS[3]] = _wer(METRICS[3], [(e.key, e.speech_out.get("reference"),
                                             _transcript(e, "espeak")) for e in voiced])  # fmt: skip
    mcds = [(e.key, e.speech_out["mcd_db"]) for e in voiced if "mcd_db" in e.speech_out]
    out[METRICS[4]] = _mean(METRICS[4], mcds)
    return out


def judge_note(judge: Mapping[str, Any] | None, voiced: int) -> str:
    """The report's line on how the speech output was measured."""
    mcd_line = (
        "MCD: 13 mel-cepstra (c1..c13, DCT of the log-mel) of the model's voice against espeak-ng "
        "renders of the same words, DTW-aligned"
    )
    if not voiced:
        return ""
    if judge is None:
        return (
            f"speech output: {voiced} episode(s) kept the model's voice (`audio/`); no ASR judge "
            f"({KEY}=null): WERs and speech-to-speech QA not measured; {mcd_line}"
        )
    step = f", step {judge.get('step')}" if judge.get("step") is not None else ""
    return (
        f"speech output transcribed by the ASR judge `{judge.get('path')}` "
        f"({judge.get('experiment')}{step}) through its own duplex session in ASR mode; "
        f"{voiced} episode(s) voiced (`audio/`); {mcd_line}"
    )

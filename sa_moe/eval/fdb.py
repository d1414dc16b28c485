"""Duplex episodes in Full-Duplex-Bench's per-sample layout (``eval.export=[fdb]``).

Full-Duplex-Bench (Lin et al. 2025, github.com/DanielLin94144/Full-Duplex-Bench, ``v1_v1.5``)
evaluates a folder per task, ``python evaluate.py --task TASK --root_dir ROOT``, where ``ROOT``
holds one directory per sample:

    out/fdb/<fdb task>/<episode name>/
        input.wav          the user's channel: every line of the episode's script at its time
        output.wav         the model's channel, on the same clock (t = 0 at the env's reset)
        output.json        {"text": ..., "chunks": [{"text": word, "timestamp": [start, end]}]}
        turn_taking.json   smooth_turn_taking: [{"text": "[TURN-TAKING]", "timestamp": [end, end]}]
        interrupt.json     user_interruption: [{"context", "interrupt", "timestamp": [start, end]}]
        sample.json        ours (sa-moe.fdb-sample/1): the episode, task, seed and how it was made

Which episodes: each with a reply to a user line that the benchmark's tasks score, and no crash.
A reply of kind ``answer``, ``transcript`` or ``rejection`` (asr, spoken_qa, context_vqa,
defective_instruction, speaking_while_acting) becomes a ``smooth_turn_taking`` sample whose turn
ends where that line ends (``eval_smooth_turn_taking.py`` reads ``timestamp[0]`` as the end of the
user's turn); a ``cancel`` reply (barge_in) becomes a ``user_interruption`` sample with the
instruction as ``context`` and the interrupt's span (it reads ``timestamp[1]``). Both scripts
take the first word of ``output.json`` as the response start, so the whole model channel is
exported (a model that speaks over the user shows it as an early start).

What the records hold are words per block, not audio, so both channels are rendered here with
espeak-ng at 16 kHz: the user's lines with the episode's speaker (the voice ``sa-moe eval``
played), the model's words with the model's voice (``render.MODEL_VOICE``, what the
``espeak_cascade`` speech output says), each block's words starting at the block's start or
when the words before them end (the cascade's backlog). ``output.json``'s word times come from
espeak's word events on that render, not from an ASR; running the benchmark's
``get_transcript/asr.py`` on ``output.wav`` replaces them with its own.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import EvalError
from .records import EvalEpisode, write_json_atomic

SAMPLE_FORMAT = "sa-moe.fdb-sample/1"
SAMPLE_RATE = 16_000
#: our reply kinds -> the Full-Duplex-Bench task that scores them
FDB_TASKS = {
    "answer": "smooth_turn_taking",
    "transcript": "smooth_turn_taking",
    "rejection": "smooth_turn_taking",
    "cancel": "user_interruption",
}
SILENCE = 1e-3  # amplitude under which a render's tail counts as silence

Speak = Callable[[str], tuple[np.ndarray, list[tuple[str, float]]]]
"""text -> (16 kHz float32 wave, [(word, start [s] in the wave)])."""


def model_voice(text: str) -> tuple[np.ndarray, list[tuple[str, float]]]:
    """``text`` in the model's voice with espeak's word starts."""
    from sa_moe.plugins.speech_out.render import MODEL_VOICE, render

    r = render(text, MODEL_VOICE, SAMPLE_RATE)
    words = [(text[c : c + n], s / SAMPLE_RATE) for c, n, s in r.words if text[c : c + n].strip()]
    return r.wave, words


def user_voice(speaker: dict[str, Any]) -> Callable[[str], np.ndarray]:
    """The user's lines with the episode's speaker (espeak, as ``sa-moe eval`` played them)."""
    from sa_moe.plugins.speech.tts import EspeakSynthesizer, Speaker

    synth, spk = EspeakSynthesizer(sample_rate=SAMPLE_RATE), Speaker(**speaker)
    return lambda text: synth.synthesize(text, spk)


def fdb_task(ep: EvalEpisode) -> tuple[str, int] | None:
    """(the Full-Duplex-Bench task, the user line replied to) of ``ep``; None: not exported."""
    if ep.error is not None or not ep.blocks:
        return None
    for ref in ep.references:
        if ref.kind in FDB_TASKS and 0 <= ref.reply_to < len(ep.speech):
            return FDB_TASKS[ref.kind], ref.reply_to
    return None


def _place(track: np.ndarray, wave: np.ndarray, start: int) -> np.ndarray:
    end = start + len(wave)
    if end > len(track):
        track = np.concatenate([track, np.zeros(end - len(track), np.float32)])
    track[start:end] += wave
    return track


def _voiced_length(wave: np.ndarray) -> int:
    loud = np.nonzero(np.abs(wave) > SILENCE)[0]
    return int(loud[-1]) + 1 if len(loud) else 0


def model_channel(ep: EvalEpisode, speak: Speak, seconds: float) -> tuple[np.ndarray, list]:
    """(the model's channel [samples], its words ``{"text", "timestamp": [s, e]}``): each
    block's words from the block's start, or after the words before them (see the module
    docstring)."""
    track = np.zeros(int(round(seconds * SAMPLE_RATE)), np.float32)
    chunks: list[dict[str, Any]] = []
    cursor = 0.0
    for b in ep.blocks:
        text = b.said.strip()
        if not text:
            continue
        wave, words = speak(text)
        voiced = _voiced_length(wave) / SAMPLE_RATE
        start = max(float(b.t), cursor)
        track = _place(track, np.asarray(wave, np.float32), int(round(start * SAMPLE_RATE)))
        for i, (w, at) in enumerate(words):
            end = words[i + 1][1] if i + 1 < len(words) else max(voiced, at)
            chunks.append({"text": w, "timestamp": [round(start + at, 3), round(start + end, 3)]})
        cursor = start + voiced
    return np.clip(track, -1.0, 1.0), chunks


def user_channel(ep: EvalEpisode, voice: Callable[[str], np.ndarray], seconds: float) -> np.ndarray:
    """The user's channel [samples]: every line at its start time."""
    track = np.zeros(int(round(seconds * SAMPLE_RATE)), np.float32)
    for s in ep.speech:
        track = _place(
            track, np.asarray(voice(s.text), np.float32), int(round(s.start * SAMPLE_RATE))
        )
    return np.clip(track, -1.0, 1.0)


def export_episode(
    ep: EvalEpisode,
    root: Path,
    *,
    speak: Speak = model_voice,
    voice: Callable[[str], np.ndarray] | None = None,
) -> Path | None:
    """Write ``ep``'s sample under ``root/<fdb task>/<episode name>/``; returns its directory
    (None: the episode is not one the benchmark scores)."""
    from sa_moe.plugins.speech_out.wav import write_wav

    which = fdb_task(ep)
    if which is None:
        return None
    task, line = which
    seconds = max(ep.blocks[-1].t + ep.block_seconds, max((s.end for s in ep.speech), default=0))
    out = Path(root) / task / ep.name
    out.mkdir(parents=True, exist_ok=True)
    user = user_channel(ep, voice or user_voice(ep.speaker), seconds)
    model, chunks = model_channel(ep, speak, seconds)
    n = max(len(user), len(model))
    write_wav(out / "input.wav", np.pad(user, (0, n - len(user))), SAMPLE_RATE)
    write_wav(out / "output.wav", np.pad(model, (0, n - len(model))), SAMPLE_RATE)
    text = " ".join(c["text"] for c in chunks)
    write_json_atomic(out / "output.json", {"text": text, "chunks": chunks})
    s = ep.speech[line]
    if task == "smooth_turn_taking":
        write_json_atomic(
            out / "turn_taking.json", [{"text": "[TURN-TAKING]", "timestamp": [s.end, s.end]}]
        )
    else:
        context = " ".join(x.text for x in ep.speech[:line]) or s.text
        write_json_atomic(
            out / "interrupt.json",
            [{"context": context, "interrupt": s.text, "timestamp": [s.start, s.end]}],
        )
    write_json_atomic(
        out / "sample.json",
        {
            "format": SAMPLE_FORMAT,
            "episode": ep.name,
            "record": f"episodes/{ep.name}.json",
            "task": ep.task,
            "seed": ep.seed,
            "experiment": ep.experiment,
            "policy": ep.policy,
            "fdb_task": task,
            "reply_to": line,
            "sample_rate": SAMPLE_RATE,
            "audio": "espeak-ng renders of the record's lines and words (the records hold no audio)",
            "timestamps": "espeak word events on output.wav, not an ASR",
        },
    )
    return out


def export_fdb(
    out: str | Path,
    episodes: Sequence[EvalEpisode],
    *,
    speak: Speak = model_voice,
    voice: Callable[[str], np.ndarray] | None = None,
) -> dict[str, list[Path]]:
    """Every exportable episode of an evaluation into ``out/fdb/`` (``fdb task -> sample
    directories``), with ``out/fdb/README.md`` saying how to run the benchmark on it."""
    root = Path(out) / "fdb"
    if root.exists() and not root.is_dir():
        raise EvalError(f"eval.export=[fdb]: {root} is a file; move it or choose another out")
    done: dict[str, list[Path]] = {}
    for ep in episodes:
        path = export_episode(ep, root, speak=speak, voice=voice)
        if path is not None:
            done.setdefault(path.parent.name, []).append(path)
    root.mkdir(parents=True, exist_ok=True)
    lines = [
        "# Full-Duplex-Bench samples of this evaluation",
        "",
        "Written by `sa-moe eval eval.export=[fdb]` (see `sa_moe/eval/fdb.py` for the layout and",
        "how the audio and word times were made). With Full-Duplex-Bench's `v1_v1.5/evaluation`:",
        "",
    ]
    for task, paths in sorted(done.items()):
        lines.append(
            f"    python evaluate.py --task {task} --root_dir {root.resolve() / task}"
            f"   # {len(paths)} sample(s)"
        )
    if not done:
        lines.append("(no episode of this evaluation has a reply the benchmark scores)")
    (root / "README.md").write_text("\n".join(lines) + "\n")
    (root / "samples.json").write_text(
        json.dumps({t: [p.name for p in ps] for t, ps in sorted(done.items())}, indent=1)
    )
    return done

"""Import a foreign LeRobot dataset (v3.0, v2.1, v2.0) as a spoken-instruction dataset of ours.

Each source episode becomes a ``speech_manipulation`` episode: the task string is spoken (espeak,
one speaker per episode, deterministic) from ``instruction_at`` (0.5 s) on, the robot holds
still until the speech has ended (the first frame repeated, the no-op action, ``acting`` False),
then the demonstration plays as recorded (``acting`` True). Cameras, state and actions are found
through a ``KeyMap`` (presets for the two LIBERO ports, or detected from the features).

Actions can be checked against the action normaliser the model will use: the values that fall
outside [-1, 1] after quantile normalisation are counted per dimension, and by default the import
is refused when there are any (``out_of_range="report"`` imports and keeps the counts in the
manifest). Nothing is clipped.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from sa_moe.data.episode import SAMPLE_RATE, RecordedEpisode, Speech
from sa_moe.data.lerobot import (
    DEFAULT_VIDEO,
    DatasetError,
    LeRobotDataset,
    VideoSettings,
    finalize,
    write_episode,
    written_episodes,
)
from sa_moe.plugins.speech.tts import Speaker

#: LIBERO's no-op: no motion, gripper open
LIBERO_NOOP = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, -1.0)
#: the frame keys imported cameras get (the LIBERO / tabletop observation keys)
ROLE_KEYS = {"front": "agentview_image", "wrist": "robot0_eye_in_hand_image"}
OUT_OF_RANGE_POLICIES = ("refuse", "report")

Synthesizer = Callable[[str, Speaker], np.ndarray]


class DatasetImportError(DatasetError):
    """A source dataset that cannot be imported as asked (names it and the way out)."""


class ActionRangeError(DatasetImportError):
    """Source actions outside [-1, 1] after the model's normalisation (counts per dimension)."""


@dataclass
class KeyMap:
    """Where a dataset keeps what we import.

    cameras: role (``front``, ``wrist``) -> the dataset's feature key; state / action: feature
    keys (state None: none imported); env: the env name the episodes get.
    """

    name: str
    cameras: dict[str, str]
    state: str | None
    action: str
    env: str | None = None

    def keys(self) -> list[str]:
        """Every feature key this map needs."""
        return [*self.cameras.values(), *([self.state] if self.state else []), self.action]


PRESETS: dict[str, KeyMap] = {
    "libero_lerobot": KeyMap(
        "libero_lerobot",
        {"front": "observation.images.image", "wrist": "observation.images.image2"},
        "observation.state",
        "action",
        env="libero",
    ),
    "libero_openpi": KeyMap(
        "libero_openpi",
        {"front": "image", "wrist": "wrist_image"},
        "state",
        "actions",
        env="libero",
    ),
}


def detect_key_map(features: Mapping[str, Any]) -> KeyMap:
    """The preset whose keys are all among ``features`` (cameras visual); error otherwise."""
    for km in PRESETS.values():
        cams_ok = all(
            k in features and features[k].get("dtype") in ("video", "image")
            for k in km.cameras.values()
        )
        if cams_ok and all(k in features for k in km.keys()):
            return km
    listing = ", ".join(f"{k} ({v.get('dtype')})" for k, v in features.items())
    presets = "; ".join(f"{n}: {km.keys()}" for n, km in PRESETS.items())
    raise DatasetImportError(
        f"no key-map preset fits this dataset's features [{listing}]; presets: {presets}; "
        "pass key_map=KeyMap(name, cameras={role: key}, state=key, action=key)"
    )


def resolve_key_map(key_map: KeyMap | str | None, features: Mapping[str, Any]) -> KeyMap:
    """A KeyMap from a preset name, a KeyMap (checked against ``features``) or detection."""
    if key_map is None:
        return detect_key_map(features)
    if isinstance(key_map, str):
        if key_map not in PRESETS:
            raise DatasetImportError(
                f"unknown key-map preset {key_map!r}; presets: {sorted(PRESETS)}, or pass a KeyMap"
            )
        key_map = PRESETS[key_map]
    missing = [k for k in key_map.keys() if k not in features]
    if missing:
        raise DatasetImportError(
            f"key map {key_map.name!r} names {missing}, not among the dataset's features "
            f"{sorted(features)}; pick another preset or pass a KeyMap"
        )
    return key_map


def normalized_actions(normalizer: Any, actions: np.ndarray) -> np.ndarray:
    """Actions [T, D] normalised by ``normalizer`` *without* clipping: a ``QuantileNormalizer``
    (anything with q01/q99: ``2 (a - q01) / (q99 - q01) - 1``, constant dims -> 0) or a callable
    returning the normalised [T, D]."""
    a = np.asarray(actions, np.float64)
    if hasattr(normalizer, "q01") and hasattr(normalizer, "q99"):
        q01 = np.asarray(normalizer.q01, np.float64)
        q99 = np.asarray(normalizer.q99, np.float64)
        if q01.shape[-1] != a.shape[-1]:
            raise DatasetImportError(
                f"the action normalizer has {q01.shape[-1]} dims, the dataset's actions {a.shape[-1]}; "
                "pass the normaliser fitted for this action space"
            )
        span = q99 - q01
        return np.where(span > 0, 2.0 * (a - q01) / np.where(span > 0, span, 1.0) - 1.0, 0.0)
    if callable(normalizer):
        return np.asarray(normalizer(a), np.float64)
    raise DatasetImportError(
        f"normalizer must be a QuantileNormalizer or a callable, got {type(normalizer).__name__}"
    )


@dataclass
class ImportReport:
    """What ``import_dataset`` did: out, episodes written (skipped: already there), the key map,
    the out-of-range counts per action dimension (None: not checked) of ``checked`` values."""

    out: Path
    episodes: int
    skipped: int
    key_map: str
    out_of_range: list[int] | None = None
    checked: int = 0
    manifest: dict[str, Any] = field(default_factory=dict)


def _hold_and_speak(
    src: RecordedEpisode,
    km: KeyMap,
    *,
    speech: np.ndarray,
    speaker: Speaker,
    split: str,
    seed: int,
    instruction_at: float,
    noop: np.ndarray,
    fields: dict[str, Any],
) -> RecordedEpisode:
    """The source demonstration with the spoken instruction and hold frames before it."""
    fps = src.fps
    T = src.num_frames
    end = instruction_at + len(speech) / SAMPLE_RATE
    hold = math.ceil(end * fps - 1e-9)  # frame `hold` is the first at or after the speech's end
    n = hold + T

    def held(x: np.ndarray) -> np.ndarray:
        return np.concatenate([np.repeat(x[:1], hold, axis=0), x]).astype(x.dtype)

    frames = {
        ROLE_KEYS.get(role, f"{role}_image"): held(src.frames[key])
        for role, key in km.cameras.items()
    }
    cameras = {role: ROLE_KEYS.get(role, f"{role}_image") for role in km.cameras}
    actions = np.concatenate([np.repeat(noop[None], hold, axis=0), src.actions]).astype(np.float32)
    duration = n / fps
    audio = np.zeros(int(round(duration * SAMPLE_RATE)), np.float32)
    start = int(round(instruction_at * SAMPLE_RATE))
    audio[start : start + len(speech)] = speech[: max(0, len(audio) - start)]
    return RecordedEpisode(
        task="speech_manipulation",
        split=split,
        seed=seed,
        duration=duration,
        audio=audio,
        speech=[
            Speech(src.instruction, instruction_at, round(end, 4), "instruction", asdict(speaker))
        ],
        env=km.env,
        instruction=src.instruction,
        fps=fps,
        frames=frames,
        cameras=cameras,
        state=held(src.state) if km.state and src.state is not None else None,
        actions=actions,
        acting=np.concatenate([np.zeros(hold, bool), np.ones(T, bool)]),
        fields={**fields, "hold_frames": hold},
    ).validate()


def import_dataset(
    src: Path,
    out: Path,
    *,
    key_map: KeyMap | str | None = None,
    split: str = "train",
    synthesize: Synthesizer | None = None,
    speaker_for: Callable[[int], Speaker] | None = None,
    normalizer: Any = None,
    out_of_range: str = "refuse",
    episodes: Sequence[int] | None = None,
    seed: int = 0,
    instruction_at: float = 0.5,
    noop_action: Sequence[float] | None = None,
    video: VideoSettings = DEFAULT_VIDEO,
) -> ImportReport:
    """Import the LeRobot dataset at ``src`` into ``out`` (ours: v3.0 + the sa-moe extension).

    key_map: a preset name, a KeyMap, or None (``detect_key_map``). synthesize: text, speaker
    -> float32 [samples] at 16 kHz (default ``EspeakSynthesizer()``); speaker_for: seed ->
    Speaker (default: the split's speakers, ``sa_moe.tasks.splits.speaker``). Episode ``j``
    (of the source's ``episodes``, default all) gets seed ``seed + j``. normalizer: the
    action normaliser the model will use (see ``normalized_actions``); out_of_range: ``refuse``
    (``ActionRangeError`` with the counts per dimension) or ``report`` (import; the counts go
    into the manifest). noop_action: the hold action (default LIBERO's ``[0]*6 + [-1]`` for
    7-D actions). Episodes already in ``out`` are kept (rerun to resume).
    """
    src, out = Path(src), Path(out)
    if out_of_range not in OUT_OF_RANGE_POLICIES:
        raise DatasetImportError(
            f"out_of_range={out_of_range!r}; choose one of {', '.join(OUT_OF_RANGE_POLICIES)}"
        )
    ds = LeRobotDataset(src)
    km = resolve_key_map(key_map, ds.features)
    chosen = list(range(ds.num_episodes)) if episodes is None else [int(i) for i in episodes]
    dim = int(ds.features[km.action]["shape"][-1])
    if noop_action is None:
        if dim != 7:
            raise DatasetImportError(
                f"actions {km.action!r} have {dim} dims; the default no-op is LIBERO's 7-D "
                "[0, 0, 0, 0, 0, 0, -1]: pass noop_action for this action space"
            )
        noop_action = LIBERO_NOOP
    noop = np.asarray(noop_action, np.float32)
    if noop.shape != (dim,):
        raise DatasetImportError(f"noop_action has shape {noop.shape}, the actions ({dim},)")

    counts: np.ndarray | None = None
    checked = 0
    if normalizer is not None:  # before writing anything: refusing must leave no half import
        counts = np.zeros(dim, np.int64)
        for i in chosen:
            a = normalized_actions(normalizer, ds.column(i, km.action).reshape(-1, dim))
            counts += ((a < -1.0) | (a > 1.0)).sum(0)
            checked += a.size
        if counts.any() and out_of_range == "refuse":
            per_dim = ", ".join(f"dim {d}: {int(c)}" for d, c in enumerate(counts))
            raise ActionRangeError(
                f"{int(counts.sum())} of {checked} action values of {src} fall outside [-1, 1] "
                f"after the model's normalisation ({per_dim}); refit the FAST tokenizer (and "
                "its normaliser) on this data, or pass out_of_range='report' (sa-moe data import: data.out_of_range=report) to import anyway "
                "and keep these counts in the manifest"
            )

    if synthesize is None:
        from sa_moe.plugins.speech.tts import EspeakSynthesizer

        synthesize = EspeakSynthesizer()
    if speaker_for is None:
        from sa_moe.tasks import splits

        def speaker_for(s: int) -> Speaker:
            return splits.speaker(split, s)

    done = set(written_episodes(out))
    skipped = 0
    for j, i in enumerate(chosen):
        if j in done:
            skipped += 1
            continue
        source = ds.episode(
            i, state_key=km.state, action_key=km.action, frame_keys=list(km.cameras.values())
        )
        if not source.instruction.strip():
            raise DatasetImportError(
                f"{src} episode {i} has no task string to speak; the dataset needs tasks"
            )
        if not source.num_frames:
            raise DatasetImportError(f"{src} episode {i} has no frames; nothing to demonstrate")
        s = seed + j
        speaker = speaker_for(s)
        speech = np.asarray(synthesize(source.instruction, speaker), np.float32)
        ep = _hold_and_speak(
            source,
            km,
            speech=speech,
            speaker=speaker,
            split=split,
            seed=s,
            instruction_at=instruction_at,
            noop=noop,
            fields={
                "source": str(src),
                "source_version": ds.version,
                "source_episode": i,
                "key_map": km.name,
            },
        )
        write_episode(out, j, ep, video=video)

    manifest = {
        "command": "import",
        "source": str(src),
        "source_version": ds.version,
        "source_episodes": len(chosen),
        "key_map": asdict(km),
        "split": split,
        "seed": seed,
        "instruction_at": instruction_at,
        "noop_action": noop.tolist(),
        "action_check": None
        if counts is None
        else {
            "out_of_range": counts.tolist(),
            "checked": checked,
            "policy": out_of_range,
        },
    }
    finalize(out, manifest=manifest, num_episodes=len(chosen))
    return ImportReport(
        out=out,
        episodes=len(chosen) - skipped,
        skipped=skipped,
        key_map=km.name,
        out_of_range=None if counts is None else counts.tolist(),
        checked=checked,
        manifest=manifest,
    )

"""LeRobot datasets: our v3.0 writer (with the sa-moe extension) and a reader for v3.0 and v2.x.

Writing is two steps, built for many processes generating one dataset in parallel and resuming
after a crash:

- ``write_episode(root, i, ep)`` writes episode ``i``'s own files, each atomically (a temporary
  file, then ``os.replace``): its data parquet, one mp4 per camera, its audio FLAC and, last, its
  record ``meta/sa_moe/episodes/{i:06d}.json``. The record's presence means the episode is
  complete; writing an episode removes ``meta/info.json``, so the dataset reads as incomplete
  until the next ``finalize``.
- ``finalize(root, manifest=...)`` joins the records (episodes ``0..N-1``, no gaps) into LeRobot's
  metadata: it assigns the global frame ``index`` and ``task_index`` in the data files (written
  as ``-1`` by ``write_episode``, which cannot know them), then writes ``meta/tasks.parquet``,
  ``meta/episodes/chunk-000/file-000.parquet``, ``meta/stats.json`` and, last,
  ``meta/info.json``. Rerunning it is safe and cheap.

Each episode owns file ``index % 1000`` of chunk ``index // 1000`` (``chunks_size`` 1000), in the
data, every camera's videos and the audio. Speech-only episodes (no frames) have length 0, no data
or video file, null ``data/*`` and ``videos/*`` columns, and ``dataset_from_index ==
dataset_to_index``: LeRobot's frame-indexed readers never visit them; ours returns them whole.
``docs/formats.md`` describes the layout and the extension.

``LeRobotDataset(root)`` reads ours back exactly (frames up to codec error, audio up to 16-bit
quantisation) and foreign LeRobot datasets (v3.0, v2.1 and v2.0): frames from mp4 (also several
episodes per file, cut by their timestamps) or from images stored in the parquet, state, actions
and the task string as the instruction, with no audio or speech.
"""

from __future__ import annotations

import io
import json
import math
import os
import uuid
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.compute as pc
import pyarrow.parquet as pq

from sa_moe.data.episode import Answer, RecordedEpisode, Speech
from sa_moe.errors import SaMoeError

CODEBASE_VERSION = "v3.0"
FORMAT = "sa-moe.dataset/1"
RECORD_FORMAT = "sa-moe.episode-record/1"
CHUNKS_SIZE = 1000
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
AUDIO_PATH = "audio/chunk-{chunk_index:03d}/file-{file_index:03d}.flac"
EPISODES_PATH = "meta/episodes/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
RECORDS_DIR = "meta/sa_moe/episodes"
INFO_PATH = "meta/info.json"
STATS_PATH = "meta/stats.json"
TASKS_PATH = "meta/tasks.parquet"
IMAGE_PREFIX = "observation.images."
STATE_KEY = "observation.state"
ACTION_KEY = "action"
ACTING_KEY = "sa_moe.acting"
#: LeRobot's bookkeeping columns, one scalar per frame
INDEX_COLUMNS = ("timestamp", "frame_index", "episode_index", "index", "task_index")
DEFAULT_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
#: q01/q99 use every value up to this many per feature, else an even stride of frames
QUANTILE_BUDGET = 20_000_000
RESUME_HINT = "rerun the same generate command to resume (finished episodes are kept)"


class DatasetError(SaMoeError, ValueError):
    """A dataset that cannot be written or read as asked (names the file, the value, the fix)."""


class IncompleteDatasetError(DatasetError):
    """A dataset whose generation has not finished (no ``meta/info.json``, or gaps)."""


@dataclass(frozen=True)
class VideoSettings:
    """How camera streams are encoded (PyAV / FFmpeg names).

    The default, H.264 4:4:4 at CRF 4, decodes with any FFmpeg-based reader (PyAV, torchcodec)
    to within about 0.5 grey levels on average of rendered input (odd sizes are fine; 4:2:0 would
    need even ones and costs about 2 levels on colour edges). Keyframes every ``keyframe_s``.
    """

    codec: str = "libx264"
    pix_fmt: str = "yuv444p"
    crf: int = 4
    preset: str = "veryfast"
    keyframe_s: float = 1.0

    def options(self, fps: float) -> dict[str, str]:
        """Encoder options for a stream at ``fps``."""
        return {
            "crf": str(self.crf),
            "preset": self.preset,
            "g": str(max(1, round(self.keyframe_s * fps))),
        }

    @property
    def codec_name(self) -> str:
        """The codec's name as readers report it (``h264`` for libx264)."""
        return {"libx264": "h264", "libsvtav1": "av1", "libaom-av1": "av1"}.get(
            self.codec, self.codec
        )


DEFAULT_VIDEO = VideoSettings()


# ------------------------------------------------------------------------------ small helpers
def _chunk_file(index: int) -> dict[str, int]:
    return {"chunk_index": index // CHUNKS_SIZE, "file_index": index % CHUNKS_SIZE}


def record_path(root: Path, index: int) -> Path:
    """The path of episode ``index``'s record (its presence: the episode is complete)."""
    return Path(root) / RECORDS_DIR / f"{index:06d}.json"


def episode_written(root: Path, index: int) -> bool:
    """Whether episode ``index`` is complete (its record exists); resuming skips it."""
    return record_path(root, index).is_file()


def written_episodes(root: Path) -> list[int]:
    """Indices of the episodes whose record exists (complete), sorted; for resuming."""
    d = Path(root) / RECORDS_DIR
    if not d.is_dir():
        return []
    out = []
    for p in d.glob("*.json"):
        if p.stem.isdigit():
            out.append(int(p.stem))
    return sorted(out)


def _tmp(path: Path) -> Path:
    return path.with_name(f".{path.name}.{os.getpid()}-{uuid.uuid4().hex[:8]}.tmp")


def _atomic_write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    try:
        tmp.write_bytes(data)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _json_default(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"{type(x).__name__} is not JSON-serialisable")


def _atomic_write_json(path: Path, obj: Any) -> None:
    try:
        text = json.dumps(obj, indent=2, default=_json_default, allow_nan=False)
    except (TypeError, ValueError) as e:
        raise DatasetError(
            f"{path.name}: cannot store as JSON ({e}); an episode's fields and the manifest "
            "must be JSON-serialisable (numbers, strings, lists, dicts; no NaN)"
        ) from e
    _atomic_write_bytes(path, text.encode())


def _atomic_write_table(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = _tmp(path)
    try:
        pq.write_table(table, tmp)
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _ranges(indices: Iterable[int]) -> str:
    """``[0, 1, 2, 5, 7, 8]`` -> ``"0:3,5:6,7:9"`` (half-open, as LeRobot's ``splits``)."""
    out, start, prev = [], None, None
    for i in sorted(indices):
        if start is None:
            start = prev = i
        elif i == prev + 1:
            prev = i
        else:
            out.append(f"{start}:{prev + 1}")
            start = prev = i
    if start is not None:
        out.append(f"{start}:{prev + 1}")
    return ",".join(out)


def _listing(indices: Sequence[int], limit: int = 20) -> str:
    """``[1, 5, 6, 7, 9]`` -> ``"1, 5-7, 9"`` (at most ``limit`` runs, then how many more)."""
    runs = [r.split(":") for r in _ranges(indices).split(",") if r]
    parts = [a if int(b) - int(a) == 1 else f"{a}-{int(b) - 1}" for a, b in runs]
    more = f", ... ({len(parts) - limit} more runs)" if len(parts) > limit else ""
    return ", ".join(parts[:limit]) + more


def _vector_array(x: np.ndarray) -> pa.Array:
    """float [T, n] -> a parquet column: a scalar per row for n == 1 (LeRobot's shape [1]),
    else a fixed-size list of n."""
    x = np.ascontiguousarray(x)
    if x.shape[1] == 1:
        return pa.array(x[:, 0])
    return pa.FixedSizeListArray.from_arrays(pa.array(x.reshape(-1)), x.shape[1])


def _column_numpy(col: pa.ChunkedArray | pa.Array, name: str) -> np.ndarray:
    """A parquet column of scalars or (nested) equal-length lists -> ndarray [rows, ...]."""
    arr = col.combine_chunks() if isinstance(col, pa.ChunkedArray) else col
    if arr.null_count:
        raise DatasetError(f"column {name!r} has {arr.null_count} null values; cannot read it")
    t = arr.type
    if pa.types.is_fixed_size_list(t) or pa.types.is_list(t) or pa.types.is_large_list(t):
        n = len(arr)
        if pa.types.is_fixed_size_list(t):
            width = t.list_size
        else:
            lengths = np.asarray(arr.value_lengths().to_numpy(zero_copy_only=False))
            width = int(lengths[0]) if n else 0
            if n and np.any(lengths != width):
                raise DatasetError(
                    f"column {name!r} holds lists of different lengths "
                    f"({sorted(set(lengths.tolist()))[:5]}); a feature needs one shape"
                )
        inner = _column_numpy(arr.flatten(), name)
        return inner.reshape(n, width, *inner.shape[1:])
    return np.asarray(arr.to_numpy(zero_copy_only=False))


# ------------------------------------------------------------------------------ video and audio
def _encode_video(path: Path, frames: np.ndarray, fps: float, video: VideoSettings) -> None:
    """uint8 [T, H, W, 3] -> an mp4 at ``fps``, frame t at pts t / fps (atomic)."""
    import av

    path.parent.mkdir(parents=True, exist_ok=True)
    rate = Fraction(fps).limit_denominator(1001)
    tmp = _tmp(path)
    try:
        with av.open(str(tmp), "w", format="mp4") as out:
            stream = out.add_stream(video.codec, rate=rate)
            stream.width, stream.height = int(frames.shape[2]), int(frames.shape[1])
            stream.pix_fmt = video.pix_fmt
            stream.options = video.options(fps)
            for t, img in enumerate(frames):
                frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(img), format="rgb24")
                frame.pts, frame.time_base = t, 1 / rate
                out.mux(stream.encode(frame))
            out.mux(stream.encode())
        os.replace(tmp, path)
    except av.error.FFmpegError as e:
        raise DatasetError(
            f"encoding {path.name} ({frames.shape[2]}x{frames.shape[1]}, {video.codec}, "
            f"{video.pix_fmt}) failed: {e}; pick another VideoSettings codec/pix_fmt"
        ) from e
    finally:
        tmp.unlink(missing_ok=True)


def decode_video(path: Path, timestamps: np.ndarray, fps: float) -> np.ndarray:
    """The frames of ``path`` nearest to ``timestamps`` [T] (seconds in the file): uint8
    [T, H, W, 3]. Each must lie within 0.4 frame periods of a decoded frame (else an error:
    the video and the data's timestamps disagree). Seeks to the first timestamp, so an
    episode inside a multi-episode file costs only its own frames."""
    import av

    ts = np.asarray(timestamps, dtype=np.float64)
    if ts.size == 0:
        return np.zeros((0, 0, 0, 3), np.uint8)
    tol = 0.4 / fps
    lo, hi = float(ts.min()) - tol, float(ts.max()) + tol
    times: list[float] = []
    images: list[np.ndarray] = []
    if not path.is_file():
        raise DatasetError(f"video {path} is missing; the dataset is incomplete or moved")
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        if lo > 0 and stream.time_base is not None:
            container.seek(int(lo / stream.time_base), stream=stream, backward=True)
        for k, frame in enumerate(container.decode(stream)):
            t = float(frame.time) if frame.time is not None else k / fps
            if t < lo:
                continue
            if t > hi:
                break
            times.append(t)
            images.append(frame.to_ndarray(format="rgb24"))
    if not times:
        raise DatasetError(
            f"video {path} has no frame between {lo:.3f} and {hi:.3f} s; the episode's "
            "timestamps point outside the file"
        )
    tarr = np.asarray(times)
    order = np.argsort(tarr, kind="stable")
    tarr = tarr[order]
    pos = np.clip(np.searchsorted(tarr, ts), 1, max(len(tarr) - 1, 1))
    left = np.clip(pos - 1, 0, len(tarr) - 1)
    right = np.clip(pos, 0, len(tarr) - 1)
    pick = np.where(np.abs(tarr[left] - ts) <= np.abs(tarr[right] - ts), left, right)
    gap = np.abs(tarr[pick] - ts)
    if np.any(gap > tol):
        j = int(np.argmax(gap))
        raise DatasetError(
            f"video {path}: no frame near {ts[j]:.4f} s (nearest {tarr[pick[j]]:.4f} s, "
            f"tolerance {tol:.4f} s at {fps} fps); the video has fewer frames than the data "
            "or other timestamps"
        )
    return np.stack([images[order[i]] for i in pick])


def _write_audio(path: Path, audio: np.ndarray, sample_rate: int) -> None:
    import soundfile as sf

    path.parent.mkdir(parents=True, exist_ok=True)
    pcm = np.clip(np.round(np.asarray(audio, np.float64) * 32768.0), -32768, 32767)
    tmp = _tmp(path)
    try:
        sf.write(tmp, pcm.astype(np.int16), sample_rate, format="FLAC", subtype="PCM_16")
        os.replace(tmp, path)
    finally:
        tmp.unlink(missing_ok=True)


def _read_audio(path: Path, num_samples: int) -> np.ndarray:
    import soundfile as sf

    if not path.is_file():
        raise DatasetError(f"audio {path} is missing; the dataset is incomplete or moved")
    pcm, _ = sf.read(path, dtype="int16", always_2d=False)
    if len(pcm) != num_samples:
        raise DatasetError(
            f"audio {path} has {len(pcm)} samples, the episodes table says {num_samples}"
        )
    return (pcm.astype(np.float32) / np.float32(32768.0)).astype(np.float32)


def _image_histogram(frames: np.ndarray) -> list[list[int]]:
    """uint8 [T, H, W, 3] -> per-channel counts of each value [3][256] (exact image stats)."""
    return [np.bincount(frames[..., c].reshape(-1), minlength=256).tolist() for c in range(3)]


# ------------------------------------------------------------------------------ the writer
def _series(ep: RecordedEpisode) -> dict[str, np.ndarray]:
    """Feature name -> float32 [T, n] for the per-frame numeric series of ``ep``."""
    out: dict[str, np.ndarray] = {}
    T = ep.num_frames
    if ep.state is not None:
        out[STATE_KEY] = np.asarray(ep.state, np.float32).reshape(T, -1)
    if ep.actions is not None:
        out[ACTION_KEY] = np.asarray(ep.actions, np.float32).reshape(T, -1)
    for key, arr in ep.observations.items():
        name = f"observation.{key}"
        if name == STATE_KEY or name.startswith(IMAGE_PREFIX) or name in out:
            raise DatasetError(
                f"observation series {key!r} would be stored as {name!r}, which is taken by "
                "the state or the cameras; rename the series"
            )
        out[name] = np.asarray(arr, np.float32).reshape(T, -1)
    return out


def write_episode(
    root: Path, index: int, ep: RecordedEpisode, *, video: VideoSettings = DEFAULT_VIDEO
) -> None:
    """Write episode ``index`` of the dataset at ``root`` (see the module docstring).

    Data parquet (one row per frame), one mp4 per camera, the audio as 16-bit FLAC, then the
    record JSON (its presence: the episode is complete). Safe to run for different indices in
    parallel; rewriting an index replaces that episode. ``finalize`` makes it a dataset.
    """
    root = Path(root)
    if not isinstance(index, int) or index < 0:
        raise DatasetError(f"episode index must be an int >= 0, got {index!r}")
    ep.validate()
    (root / INFO_PATH).unlink(missing_ok=True)  # incomplete until the next finalize
    rec_path = record_path(root, index)
    rec_path.unlink(missing_ok=True)
    where = _chunk_file(index)
    T = ep.num_frames
    series = _series(ep) if T else {}
    features: dict[str, dict[str, Any]] = {}
    shapes: dict[str, list[int]] = {}
    files: dict[str, Any] = {"data": None, "videos": {}, "audio": None}
    image_stats: dict[str, Any] = {}
    if T:
        cols: dict[str, pa.Array] = {}
        for name, x in series.items():
            cols[name] = _vector_array(x)
            features[name] = {"dtype": "float32", "shape": [int(x.shape[1])], "names": None}
        for key, arr in ep.observations.items():
            shapes[f"observation.{key}"] = [int(s) for s in np.shape(arr)[1:]]
        if ep.acting is not None:
            cols[ACTING_KEY] = pa.array(np.asarray(ep.acting, dtype=bool))
            features[ACTING_KEY] = {"dtype": "bool", "shape": [1], "names": None}
        frame_index = np.arange(T, dtype=np.int64)
        cols["timestamp"] = pa.array((frame_index / ep.fps).astype(np.float32))
        cols["frame_index"] = pa.array(frame_index)
        cols["episode_index"] = pa.array(np.full(T, index, np.int64))
        cols["index"] = pa.array(np.full(T, -1, np.int64))  # set by finalize
        cols["task_index"] = pa.array(np.full(T, -1, np.int64))  # set by finalize
        data_rel = DATA_PATH.format(**where)
        _atomic_write_table(root / data_rel, pa.table(cols))
        files["data"] = data_rel
        for key, frames in ep.frames.items():
            name = IMAGE_PREFIX + key
            rel = VIDEO_PATH.format(video_key=name, **where)
            _encode_video(root / rel, frames, ep.fps, video)
            files["videos"][name] = rel
            h, w = int(frames.shape[1]), int(frames.shape[2])
            features[name] = {
                "dtype": "video",
                "shape": [h, w, 3],
                "names": ["height", "width", "channels"],
            }
            image_stats[name] = {"histogram": _image_histogram(frames), "count": T}
    audio = np.asarray(ep.audio, np.float32)
    if len(audio):
        rel = AUDIO_PATH.format(**where)
        _write_audio(root / rel, audio, ep.sample_rate)
        files["audio"] = rel
    record = {
        "format": RECORD_FORMAT,
        "episode_index": index,
        "length": T,
        "fps": float(ep.fps),
        "task": ep.instruction or ep.task,
        "meta": ep.meta(),
        "features": features,
        "shapes": shapes,
        "video": {"codec": video.codec_name, "pix_fmt": video.pix_fmt} if ep.frames else None,
        "files": files,
        "audio": {"num_samples": int(len(audio)), "sample_rate": int(ep.sample_rate)},
        "image_stats": image_stats,
    }
    _atomic_write_json(rec_path, record)


def _read_records(root: Path, num_episodes: int | None) -> list[dict[str, Any]]:
    indices = written_episodes(root)
    if not indices:
        raise IncompleteDatasetError(
            f"dataset {root}: no episode records in {RECORDS_DIR}; nothing to finalize "
            "(write episodes with write_episode first)"
        )
    n = indices[-1] + 1 if num_episodes is None else num_episodes
    extra = [i for i in indices if i >= n]
    if extra:
        raise DatasetError(
            f"dataset {root} holds episodes {_listing(extra)} beyond the {n} expected; "
            "delete their records or generate into another out"
        )
    missing = sorted(set(range(n)) - set(indices))
    if missing:
        raise IncompleteDatasetError(
            f"dataset {root}: episodes {_listing(missing)} of 0..{n - 1} are missing "
            f"({len(missing)} of {n}); {RESUME_HINT}"
        )
    records = []
    for i in indices:
        rec = json.loads(record_path(root, i).read_text())
        if rec.get("format") != RECORD_FORMAT:
            raise DatasetError(
                f"{record_path(root, i)}: format {rec.get('format')!r}, expected "
                f"{RECORD_FORMAT!r}; regenerate the episode with this sa-moe"
            )
        records.append(rec)
    return records


def _signature(rec: dict[str, Any]) -> dict[str, Any]:
    return {k: (v["dtype"], tuple(v["shape"])) for k, v in rec["features"].items()}


def _check_uniform(root: Path, records: list[dict[str, Any]]) -> dict[str, Any] | None:
    """The first frames-bearing record, after checking the others agree (fps, features)."""
    framed = [r for r in records if r["length"] > 0]
    if not framed:
        return None
    first = framed[0]
    fps = {r["fps"] for r in framed}
    if len(fps) > 1:
        by = {f: [r["episode_index"] for r in framed if r["fps"] == f][:5] for f in sorted(fps)}
        raise DatasetError(
            f"dataset {root}: episodes with frames have different fps {by} (fps: first "
            "episode indices); one dataset holds one control rate: generate each env into its "
            "own dataset"
        )
    sig = _signature(first)
    for r in framed[1:]:
        other = _signature(r)
        if other != sig or r["shapes"] != first["shapes"] or r["video"] != first["video"]:
            diff = sorted(k for k in set(sig) | set(other) if sig.get(k) != other.get(k))
            raise DatasetError(
                f"dataset {root}: episode {r['episode_index']} has other features than "
                f"episode {first['episode_index']} (differ: {diff or 'shapes/video codec'}); "
                "all episodes with frames must share cameras, sizes and series"
            )
    return first


class _Moments:
    """Streaming min/max/mean/std (Chan's merge, float64) plus a strided sample for quantiles."""

    def __init__(self, stride: int) -> None:
        self.stride, self.n = stride, 0
        self.mean = self.m2 = self.min = self.max = None
        self.samples: list[np.ndarray] = []

    def add(self, x: np.ndarray) -> None:
        x = np.asarray(x, np.float64).reshape(len(x), -1)
        if not len(x):
            return
        nb, mb = len(x), x.mean(0)
        m2b = ((x - mb) ** 2).sum(0)
        if self.n == 0:
            self.mean, self.m2, self.min, self.max = mb, m2b, x.min(0), x.max(0)
        else:
            n = self.n + nb
            delta = mb - self.mean
            self.mean = self.mean + delta * nb / n
            self.m2 = self.m2 + m2b + delta**2 * self.n * nb / n
            self.min, self.max = np.minimum(self.min, x.min(0)), np.maximum(self.max, x.max(0))
        self.n += nb
        self.samples.append(x[:: self.stride])

    def stats(self) -> dict[str, list]:
        q01, q99 = np.quantile(np.concatenate(self.samples), [0.01, 0.99], axis=0)
        return {
            "min": self.min.tolist(),
            "max": self.max.tolist(),
            "mean": self.mean.tolist(),
            "std": np.sqrt(self.m2 / self.n).tolist(),
            "count": [int(self.n)],
            "q01": q01.tolist(),
            "q99": q99.tolist(),
        }


def _histogram_stats(hist: np.ndarray, count: int) -> dict[str, list]:
    """Per-channel counts [3, 256] of uint8 values -> LeRobot image stats, shape [3, 1, 1], in
    [0, 1]. Quantiles: the least value whose cumulative share reaches q."""
    v = np.arange(256) / 255.0
    n = hist.sum(1)
    mean = (hist * v).sum(1) / n
    std = np.sqrt(np.maximum((hist * v**2).sum(1) / n - mean**2, 0.0))
    cum = np.cumsum(hist, 1) / n[:, None]

    def q(p: float) -> np.ndarray:
        return np.array([v[int(np.searchsorted(c, p))] for c in cum])

    lo = np.array([v[np.nonzero(h)[0][0]] for h in hist])
    hi = np.array([v[np.nonzero(h)[0][-1]] for h in hist])

    def shape(x: np.ndarray) -> list:
        return np.asarray(x, np.float64).reshape(3, 1, 1).tolist()

    return {
        "min": shape(lo),
        "max": shape(hi),
        "mean": shape(mean),
        "std": shape(std),
        "count": [int(count)],
        "q01": shape(q(0.01)),
        "q99": shape(q(0.99)),
    }


def _pandas_index_metadata(index_name: str, column: str) -> bytes:
    """The ``pandas`` schema metadata that makes ``pd.read_parquet`` use ``index_name`` as the
    index (LeRobot reads ``meta/tasks.parquet`` as a frame indexed by the task string)."""
    meta = {
        "index_columns": [index_name],
        "column_indexes": [
            {
                "name": None,
                "field_name": None,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": {"encoding": "UTF-8"},
            }
        ],
        "columns": [
            {
                "name": column,
                "field_name": column,
                "pandas_type": "int64",
                "numpy_type": "int64",
                "metadata": None,
            },
            {
                "name": index_name,
                "field_name": index_name,
                "pandas_type": "unicode",
                "numpy_type": "object",
                "metadata": None,
            },
        ],
        "creator": {"library": "pyarrow", "version": pa.__version__},
        "pandas_version": "2.2.3",
    }
    return json.dumps(meta).encode()


def finalize(
    root: Path,
    *,
    manifest: Mapping[str, Any],
    num_episodes: int | None = None,
    robot_type: str | None = None,
) -> None:
    """Join the episode records at ``root`` into LeRobot v3.0 metadata (see the module
    docstring); ``manifest`` (JSON-serialisable: the command, config, seeds) is kept in
    ``info.json`` under ``sa_moe``. num_episodes: how many there must be (default: up to the
    highest index written); robot_type: default the episodes' env when they share one.

    Raises ``IncompleteDatasetError`` naming missing episodes, ``DatasetError`` on records
    beyond ``num_episodes`` or a mix of fps or features among the episodes with frames.
    """
    root = Path(root)
    records = _read_records(root, num_episodes)
    first = _check_uniform(root, records)
    fps = float(first["fps"]) if first else 0.0
    fps_out: float | int = int(fps) if float(fps).is_integer() else fps

    tasks: dict[str, int] = {}
    for r in records:
        tasks.setdefault(r["task"], len(tasks))
    offsets = np.concatenate([[0], np.cumsum([r["length"] for r in records])]).astype(int)
    total_frames = int(offsets[-1])
    series = {k: v for k, v in (first["features"] if first else {}).items() if k != ACTING_KEY}
    numeric = [k for k, v in series.items() if v["dtype"] == "float32"] + list(INDEX_COLUMNS)
    moments = {}
    for k in numeric:
        dim = series[k]["shape"][0] if k in series else 1
        moments[k] = _Moments(max(1, math.ceil(total_frames * dim / QUANTILE_BUDGET)))

    # the data files: the global index and task_index, and the statistics
    for r, start in zip(records, offsets[:-1]):
        if not r["length"]:
            continue
        path = root / r["files"]["data"]
        if not path.is_file():
            raise IncompleteDatasetError(
                f"dataset {root}: episode {r['episode_index']}'s data {path} is missing; "
                f"delete its record {record_path(root, r['episode_index'])} and {RESUME_HINT}"
            )
        table = pq.read_table(path)
        want_index = np.arange(start, start + r["length"], dtype=np.int64)
        want_task = np.full(r["length"], tasks[r["task"]], np.int64)
        have_index = _column_numpy(table.column("index"), "index")
        have_task = _column_numpy(table.column("task_index"), "task_index")
        if not (np.array_equal(have_index, want_index) and np.array_equal(have_task, want_task)):
            table = table.set_column(
                table.column_names.index("index"), "index", pa.array(want_index)
            )
            table = table.set_column(
                table.column_names.index("task_index"), "task_index", pa.array(want_task)
            )
            _atomic_write_table(path, table)
        for k in numeric:
            moments[k].add(_column_numpy(table.column(k), k))

    stats: dict[str, Any] = {k: m.stats() for k, m in moments.items() if m.n}
    for name, ft in (first["features"] if first else {}).items():
        if ft["dtype"] != "video":
            continue
        hist = np.zeros((3, 256), np.int64)
        count = 0
        for r in records:
            if r["length"]:
                hist += np.asarray(r["image_stats"][name]["histogram"], np.int64)
                count += int(r["image_stats"][name]["count"])
        stats[name] = _histogram_stats(hist, count)

    # tasks.parquet: task string (the pandas index, as LeRobot writes it) <-> task_index
    names = list(tasks)
    task_table = pa.table(
        {"task_index": pa.array(list(range(len(names))), pa.int64()), "task": pa.array(names)}
    )
    task_table = task_table.replace_schema_metadata(
        {b"pandas": _pandas_index_metadata("task", "task_index")}
    )
    _atomic_write_table(root / TASKS_PATH, task_table)

    # the episodes table
    video_keys = [
        k for k, v in (first["features"] if first else {}).items() if v["dtype"] == "video"
    ]
    n = len(records)
    cols: dict[str, pa.Array] = {
        "episode_index": pa.array([r["episode_index"] for r in records], pa.int64()),
        "tasks": pa.array([[r["task"]] for r in records], pa.list_(pa.string())),
        "length": pa.array([r["length"] for r in records], pa.int64()),
    }

    def framed(values: list[Any], typ: pa.DataType) -> pa.Array:
        return pa.array([v if r["length"] else None for v, r in zip(values, records)], typ)

    where = [_chunk_file(r["episode_index"]) for r in records]
    cols["data/chunk_index"] = framed([w["chunk_index"] for w in where], pa.int64())
    cols["data/file_index"] = framed([w["file_index"] for w in where], pa.int64())
    cols["dataset_from_index"] = pa.array(offsets[:-1].tolist(), pa.int64())
    cols["dataset_to_index"] = pa.array(offsets[1:].tolist(), pa.int64())
    for key in video_keys:
        cols[f"videos/{key}/chunk_index"] = framed([w["chunk_index"] for w in where], pa.int64())
        cols[f"videos/{key}/file_index"] = framed([w["file_index"] for w in where], pa.int64())
        cols[f"videos/{key}/from_timestamp"] = framed([0.0] * n, pa.float64())
        cols[f"videos/{key}/to_timestamp"] = framed(
            [r["length"] / fps if fps else 0.0 for r in records], pa.float64()
        )
    cols["meta/episodes/chunk_index"] = pa.array([0] * n, pa.int64())
    cols["meta/episodes/file_index"] = pa.array([0] * n, pa.int64())
    cols["sa_moe/meta"] = pa.array(
        [json.dumps(r["meta"], default=_json_default) for r in records], pa.string()
    )
    cols["sa_moe/audio/path"] = pa.array([r["files"]["audio"] for r in records], pa.string())
    cols["sa_moe/audio/num_samples"] = pa.array(
        [r["audio"]["num_samples"] for r in records], pa.int64()
    )
    _atomic_write_table(root / EPISODES_PATH.format(chunk_index=0, file_index=0), pa.table(cols))
    _atomic_write_json(root / STATS_PATH, stats)

    # info.json, last: its presence means the dataset is complete
    features: dict[str, Any] = {}
    for name, ft in (first["features"] if first else {}).items():
        ft = dict(ft)
        if ft["dtype"] == "video":
            h, w, _ = ft["shape"]
            ft["info"] = {
                "video.height": h,
                "video.width": w,
                "video.codec": first["video"]["codec"],
                "video.pix_fmt": first["video"]["pix_fmt"],
                "video.is_depth_map": False,
                "video.fps": fps_out,
                "video.channels": 3,
                "has_audio": False,
            }
        features[name] = ft
    features.update({k: dict(v) for k, v in DEFAULT_FEATURES.items()})
    envs = {r["meta"]["env"] for r in records if r["meta"].get("env")}
    splits: dict[str, list[int]] = {}
    for r in records:
        splits.setdefault(r["meta"]["split"], []).append(r["episode_index"])
    info = {
        "codebase_version": CODEBASE_VERSION,
        "robot_type": robot_type
        if robot_type is not None
        else (envs.pop() if len(envs) == 1 else None),
        "total_episodes": n,
        "total_frames": total_frames,
        "total_tasks": len(names),
        "chunks_size": CHUNKS_SIZE,
        "data_files_size_in_mb": 100,
        "video_files_size_in_mb": 200,
        "fps": fps_out,
        "splits": {s: _ranges(ix) for s, ix in splits.items()},
        "data_path": DATA_PATH,
        "video_path": VIDEO_PATH if video_keys else None,
        "features": features,
        "sa_moe": {
            "format": FORMAT,
            "manifest": dict(manifest),
            "audio_path": AUDIO_PATH,
            "shapes": first["shapes"] if first else {},
        },
    }
    _atomic_write_json(root / INFO_PATH, info)


# ------------------------------------------------------------------------------ the reader
def _v2_parse(version: str) -> tuple[int, int]:
    try:
        major, minor = version.lstrip("v").split(".")[:2]
        return int(major), int(minor)
    except ValueError:
        return (-1, -1)


def _read_tasks_parquet(path: Path) -> dict[int, str]:
    """meta/tasks.parquet -> {task_index: task}; the task string is a ``task`` column or the
    pandas index (``__index_level_0__`` when unnamed), as LeRobot writes it."""
    table = pq.read_table(path)
    names = table.column_names
    col = "task" if "task" in names else None
    if col is None:
        meta = (table.schema.metadata or {}).get(b"pandas")
        if meta:
            for c in json.loads(meta).get("index_columns", []):
                if isinstance(c, str) and c in names:
                    col = c
        if col is None:
            strings = [n for n in names if pa.types.is_string(table.schema.field(n).type)]
            col = strings[0] if strings else None
    if col is None or "task_index" not in names:
        raise DatasetError(
            f"{path}: cannot find the task strings (columns {names}); expected task_index and "
            "the task as a column or the pandas index"
        )
    idx = table.column("task_index").to_pylist()
    return {int(i): str(t) for i, t in zip(idx, table.column(col).to_pylist())}


def _read_jsonl(path: Path) -> list[dict[str, Any]]:
    if not path.is_file():
        raise DatasetError(f"{path} is missing; a LeRobot v2.x dataset needs it")
    return [json.loads(line) for line in path.read_text().splitlines() if line.strip()]


class LeRobotDataset:
    """A LeRobot dataset on disk (v3.0: ours or foreign; v2.1, v2.0), read with pyarrow + PyAV.

    ``episode(i)`` returns a ``RecordedEpisode``: ours exactly as written (frames up to codec
    error, audio to 16-bit); foreign ones with frames keyed by their feature names (cameras are
    the importer's business), state, actions, the task string as ``instruction``, empty audio
    and no speech. ``episodes_table()`` is the cheap per-episode metadata (no frames decoded).
    """

    def __init__(self, root: str | Path) -> None:
        self.root = Path(root)
        info_path = self.root / INFO_PATH
        if not info_path.is_file():
            n = len(written_episodes(self.root))
            if n:
                raise IncompleteDatasetError(
                    f"dataset {self.root} is incomplete: no {INFO_PATH} (written by finalize, "
                    f"last); {n} episode records in {RECORDS_DIR}; {RESUME_HINT}"
                )
            raise DatasetError(
                f"{self.root} is not a LeRobot dataset: no {INFO_PATH}; pass the dataset's "
                "root folder (the one holding meta/, data/, videos/)"
            )
        self.info: dict[str, Any] = json.loads(info_path.read_text())
        self.version: str = str(self.info.get("codebase_version", "?"))
        major, minor = _v2_parse(self.version)
        if (major, minor) not in ((3, 0), (2, 1), (2, 0)):
            raise DatasetError(
                f"dataset {self.root}: codebase_version {self.version!r} is not one we read "
                "(v3.0, v2.1, v2.0); convert it with LeRobot's scripts, or update sa-moe"
            )
        ours = self.info.get("sa_moe")
        self.is_ours = isinstance(ours, dict) and "format" in ours
        if self.is_ours and ours["format"] != FORMAT:
            raise DatasetError(
                f"dataset {self.root}: sa-moe format {ours['format']!r}, this sa-moe reads "
                f"{FORMAT!r}; regenerate it or use the sa-moe that wrote it"
            )
        self.features: dict[str, Any] = dict(self.info.get("features", {}))
        self.fps = float(self.info.get("fps") or 0.0)
        self.chunks_size = int(self.info.get("chunks_size", CHUNKS_SIZE))
        self._cache: tuple[Path, pa.Table] | None = None
        if major == 3:
            self._episodes = self._load_episodes_v3()
            path = self.root / TASKS_PATH
            self.tasks = _read_tasks_parquet(path) if path.is_file() else {}
        else:
            self._episodes = self._load_episodes_v2()
            self.tasks = {
                int(t["task_index"]): str(t["task"])
                for t in _read_jsonl(self.root / "meta" / "tasks.jsonl")
            }
        self._rows = {
            int(e): k for k, e in enumerate(self._episodes.column("episode_index").to_pylist())
        }
        if self.is_ours and len(self._rows) != int(self.info.get("total_episodes", -1)):
            raise IncompleteDatasetError(
                f"dataset {self.root}: the episodes table has {len(self._rows)} episodes, "
                f"info.json says {self.info.get('total_episodes')}; {RESUME_HINT}"
            )

    # -------------------------------------------------------------------- metadata
    def _load_episodes_v3(self) -> pa.Table:
        paths = sorted((self.root / "meta" / "episodes").glob("*/*.parquet"))
        if not paths:
            raise DatasetError(
                f"dataset {self.root}: no meta/episodes/chunk-*/file-*.parquet; a v3.0 dataset "
                "needs its episodes table"
            )
        tables = []
        for p in paths:
            names = pq.read_schema(p).names
            tables.append(
                pq.read_table(p, columns=[c for c in names if not c.startswith("stats/")])
            )
        return pa.concat_tables(tables, promote_options="permissive")

    def _load_episodes_v2(self) -> pa.Table:
        rows = _read_jsonl(self.root / "meta" / "episodes.jsonl")
        rows.sort(key=lambda r: int(r["episode_index"]))
        lengths = [int(r["length"]) for r in rows]
        starts = np.concatenate([[0], np.cumsum(lengths)]).astype(int)
        return pa.table(
            {
                "episode_index": pa.array([int(r["episode_index"]) for r in rows], pa.int64()),
                "tasks": pa.array([list(r.get("tasks", [])) for r in rows], pa.list_(pa.string())),
                "length": pa.array(lengths, pa.int64()),
                "dataset_from_index": pa.array(starts[:-1].tolist(), pa.int64()),
                "dataset_to_index": pa.array(starts[1:].tolist(), pa.int64()),
            }
        )

    @property
    def num_episodes(self) -> int:
        """How many episodes the episodes table lists."""
        return len(self._rows)

    def __len__(self) -> int:
        return self.num_episodes

    def episodes_table(self) -> list[dict[str, Any]]:
        """One dict per episode (no frames decoded): the episodes table's columns (episode_index,
        tasks, length, dataset_from/to_index, file columns; not LeRobot's ``stats/*``) and
        ``meta``: ours, the episode's ``RecordedEpisode.meta()``; foreign, its ``split`` and
        ``instruction`` (the first task string)."""
        rows = self._episodes.to_pylist()
        for row in rows:
            if self.is_ours:
                row["meta"] = json.loads(row["sa_moe/meta"])
            else:
                tasks = row.get("tasks") or []
                row["meta"] = {
                    "split": self._split(int(row["episode_index"])),
                    "instruction": tasks[0] if tasks else "",
                }
        return rows

    def visual_keys(self) -> list[str]:
        """Feature names stored as video or as images in the parquet."""
        return [k for k, v in self.features.items() if v.get("dtype") in ("video", "image")]

    def _row(self, i: int) -> dict[str, Any]:
        if i not in self._rows:
            raise DatasetError(
                f"dataset {self.root} has no episode {i} (it has {self.num_episodes}: "
                f"{_ranges(self._rows)})"
            )
        k = self._rows[i]
        return {c: self._episodes.column(c)[k].as_py() for c in self._episodes.column_names}

    def _split(self, i: int) -> str:
        for name, spec in (self.info.get("splits") or {}).items():
            for part in str(spec).split(","):
                if ":" in part:
                    a, b = part.split(":")
                    if int(a) <= i < int(b):
                        return str(name)
        return "train"

    # -------------------------------------------------------------------- frames data
    def _data_path(self, i: int, row: dict[str, Any]) -> Path:
        template = self.info.get("data_path") or DATA_PATH
        if self.version.startswith("v3"):
            c, f = row.get("data/chunk_index"), row.get("data/file_index")
            if c is None or f is None:
                raise DatasetError(f"dataset {self.root}: episode {i} names no data file")
            return self.root / template.format(chunk_index=int(c), file_index=int(f))
        return self.root / template.format(
            episode_chunk=i // self.chunks_size, episode_index=i, chunk_index=i // self.chunks_size
        )

    def _video_path(self, i: int, key: str, row: dict[str, Any]) -> Path:
        template = self.info.get("video_path") or VIDEO_PATH
        if self.version.startswith("v3"):
            c, f = row.get(f"videos/{key}/chunk_index"), row.get(f"videos/{key}/file_index")
            if c is None or f is None:
                raise DatasetError(f"dataset {self.root}: episode {i} names no video for {key!r}")
            return self.root / template.format(video_key=key, chunk_index=int(c), file_index=int(f))
        return self.root / template.format(
            episode_chunk=i // self.chunks_size, video_key=key, episode_index=i
        )

    def _frames_table(self, i: int, row: dict[str, Any]) -> pa.Table:
        path = self._data_path(i, row)
        if self._cache is None or self._cache[0] != path:
            if not path.is_file():
                raise DatasetError(f"dataset {self.root}: episode {i}'s data {path} is missing")
            self._cache = (path, pq.read_table(path))
        table = self._cache[1]
        if "episode_index" in table.column_names:
            mask = pc.equal(table.column("episode_index"), pa.scalar(i, pa.int64()))
            table = table.filter(mask)
        if "frame_index" in table.column_names:
            table = table.sort_by("frame_index")
        return table

    def column(self, i: int, key: str) -> np.ndarray:
        """One numeric feature of episode ``i``: [T, ...] (no video decoded; for quick checks)."""
        row = self._row(i)
        if not row.get("length"):
            return np.zeros((0,), np.float32)
        table = self._frames_table(i, row)
        if key not in table.column_names:
            raise DatasetError(
                f"dataset {self.root}: no column {key!r}; the data has {table.column_names}"
            )
        return _column_numpy(table.column(key), key)

    def _images(self, table: pa.Table, key: str) -> np.ndarray:
        from PIL import Image

        col = table.column(key).combine_chunks()
        out = []
        if pa.types.is_struct(col.type):
            blobs = col.field("bytes").to_pylist()
            paths = col.field("path").to_pylist() if col.type.get_field_index("path") >= 0 else None
        else:
            blobs, paths = col.to_pylist(), None
        for k, b in enumerate(blobs):
            if b is None and paths and paths[k]:
                b = (self.root / paths[k]).read_bytes()
            if b is None:
                raise DatasetError(f"dataset {self.root}: image {key!r} row {k} has no bytes")
            out.append(np.asarray(Image.open(io.BytesIO(b)).convert("RGB")))
        return np.stack(out) if out else np.zeros((0, 0, 0, 3), np.uint8)

    def _frames(
        self, i: int, row: dict[str, Any], table: pa.Table, keys: Sequence[str], T: int
    ) -> dict[str, np.ndarray]:
        frames: dict[str, np.ndarray] = {}
        if not T:
            return frames
        ts = (
            _column_numpy(table.column("timestamp"), "timestamp").astype(np.float64).reshape(-1)
            if "timestamp" in table.column_names
            else np.arange(T) / self.fps
        )
        for key in keys:
            dtype = self.features.get(key, {}).get("dtype")
            if dtype == "image" or (dtype != "video" and key in table.column_names):
                frames[key] = self._images(table, key)
            elif dtype == "video":
                start = float(row.get(f"videos/{key}/from_timestamp") or 0.0)
                fps = float(self.features[key].get("info", {}).get("video.fps") or self.fps)
                frames[key] = decode_video(self._video_path(i, key, row), start + ts, fps)
            else:
                raise DatasetError(
                    f"dataset {self.root}: {key!r} is not a camera (visual features: "
                    f"{self.visual_keys()})"
                )
        return frames

    # -------------------------------------------------------------------- episodes
    def episode(
        self,
        i: int,
        *,
        state_key: str | None = None,
        action_key: str | None = None,
        frame_keys: Sequence[str] | None = None,
    ) -> RecordedEpisode:
        """Episode ``i`` as a ``RecordedEpisode``.

        state_key / action_key / frame_keys pick a foreign dataset's features (defaults:
        ``observation.state`` else ``state``; ``action`` else ``actions``; every visual
        feature; ``[]`` decodes no video: what a reader of the token cache needs); ours honour
        ``frame_keys`` only (feature or frame names). Foreign numeric features other than these come back in
        ``observations`` under their own names.
        """
        row = self._row(i)
        if self.is_ours:
            return self._our_episode(i, row, frame_keys)
        T = int(row.get("length") or 0)
        table = self._frames_table(i, row) if T else pa.table({})
        if T and table.num_rows != T:
            raise DatasetError(
                f"dataset {self.root}: episode {i} has {table.num_rows} rows, its length is {T}"
            )
        names = set(table.column_names)

        def pick(given: str | None, defaults: tuple[str, ...]) -> str | None:
            if given is not None:
                if T and given not in names:
                    raise DatasetError(
                        f"dataset {self.root}: no feature {given!r}; it has {sorted(names)}"
                    )
                return given
            return next((k for k in defaults if k in names), None)

        skey = pick(state_key, (STATE_KEY, "state"))
        akey = pick(action_key, (ACTION_KEY, "actions"))
        keys = list(frame_keys) if frame_keys is not None else self.visual_keys()
        frames = self._frames(i, row, table, keys, T)
        state = _column_numpy(table.column(skey), skey).astype(np.float32) if skey and T else None
        actions = _column_numpy(table.column(akey), akey).astype(np.float32) if akey and T else None
        observations = {}
        for name, ft in self.features.items():
            if (
                name in (skey, akey)
                or name in INDEX_COLUMNS
                or name not in names
                or ft.get("dtype") not in ("float32", "float64")
            ):
                continue
            observations[name] = _column_numpy(table.column(name), name).astype(np.float32)
        task_ids = (
            _column_numpy(table.column("task_index"), "task_index").reshape(-1)
            if T and "task_index" in names
            else []
        )
        listed = row.get("tasks") or []
        text = self.tasks.get(int(task_ids[0])) if len(task_ids) else None
        text = text or (listed[0] if listed else "")
        fps = self.fps
        return RecordedEpisode(
            task="demonstration",
            split=self._split(i),
            seed=i,
            duration=max(T, 1) / fps if fps else 1.0,
            audio=np.zeros(0, np.float32),
            instruction=str(text),
            fps=fps,
            frames=frames,
            state=state,
            observations=observations,
            actions=actions,
            fields={
                "source": {
                    "root": str(self.root),
                    "version": self.version,
                    "episode_index": i,
                    "tasks": list(listed),
                    "robot_type": self.info.get("robot_type"),
                }
            },
        ).validate()

    def _our_episode(
        self, i: int, row: dict[str, Any], frame_keys: Sequence[str] | None = None
    ) -> RecordedEpisode:
        meta = json.loads(row["sa_moe/meta"])
        T = int(row["length"])
        frames: dict[str, np.ndarray] = {}
        state = actions = acting = None
        observations: dict[str, np.ndarray] = {}
        if T:
            table = self._frames_table(i, row)
            shapes = self.info["sa_moe"].get("shapes", {})
            keys = [
                k
                for k, v in self.features.items()
                if v["dtype"] == "video"
                and (frame_keys is None or k in frame_keys or k[len(IMAGE_PREFIX) :] in frame_keys)
            ]
            frames = {
                k[len(IMAGE_PREFIX) :]: v for k, v in self._frames(i, row, table, keys, T).items()
            }
            for name in table.column_names:
                x = _column_numpy(table.column(name), name)
                if name == STATE_KEY:
                    state = x.astype(np.float32).reshape(T, -1)
                elif name == ACTION_KEY:
                    actions = x.astype(np.float32).reshape(T, -1)
                elif name == ACTING_KEY:
                    acting = x.astype(bool).reshape(T)
                elif name.startswith("observation.") and name not in INDEX_COLUMNS:
                    shape = shapes.get(name, list(x.shape[1:]))
                    observations[name[len("observation.") :]] = x.astype(np.float32).reshape(
                        T, *shape
                    )
        audio_path = row.get("sa_moe/audio/path")
        n = int(row.get("sa_moe/audio/num_samples") or 0)
        audio = _read_audio(self.root / audio_path, n) if audio_path else np.zeros(0, np.float32)
        return RecordedEpisode(
            task=meta["task"],
            split=meta["split"],
            seed=int(meta["seed"]),
            duration=float(meta["duration"]),
            audio=audio,
            speech=[Speech(**s) for s in meta["speech"]],
            answers=[Answer(**a) for a in meta["answers"]],
            mode=meta["mode"],
            prompt=meta["prompt"],
            env=meta["env"],
            env_task=meta["env_task"],
            instruction=meta["instruction"],
            fps=float(meta["fps"]),
            frames=frames,
            cameras={r: k for r, k in meta["cameras"].items() if k in frames or not T},
            state=state,
            observations=observations,
            actions=actions,
            acting=acting,
            fields=meta["fields"],
            sample_rate=int(meta["sample_rate"]),
        ).validate()

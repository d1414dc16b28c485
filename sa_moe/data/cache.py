"""The tokenized cache: what the frozen parts make of a dataset's episodes, memory-mapped.

Beside a dataset, ``TokenCache.build(root, episodes, system)`` runs every segment's frozen parts
once (``Modality.frozen``: VQ codes of the frames the blocks read, FAST ids of each acting
block's chunk, text ids of each answer, fbank frames of the user's audio and, when the speech
encoder is frozen, its outputs), each in its tokenizer's own id space, so moving an id range
(``vocab.image_offset``) keeps the cache valid. ``episode_timeline(ep, system, cache=c, key=k)``
then runs only the cheap rest (``Modality.from_frozen``: id placement, the speech adapter) and
gives the same timeline as the uncached path.

Layout of ``root``::

    manifest.json            {"format", "fingerprints": {"block_seconds", "segments":
                              {segment: {part: sha256}}}, "digest"}
    episodes/<key>.json      index: {"episode": digest of the episode's meta, "num_blocks",
                              "segments": {segment: {item: {part: [dtype, offset, shape]}}}}
    episodes/<key>.<dtype>.npy   every part of that dtype, flattened and concatenated

Items are blocks for input and per-step output segments, answer indices for timed answers.
Arrays are read with ``numpy.load(mmap_mode="r")`` (a few recently used episodes stay mapped).
Fingerprints are SHA-256s of each modality's frozen parts (``Modality.cache_fingerprint``: a
tokenizer's serialised state and config, the VQ-VAE's and a frozen encoder's weights, the fbank
settings and block arithmetic, the action frames per block) plus the block length: ``open`` with a
system whose fingerprints differ is a ``TokenCacheError`` naming every difference. ``build`` is
resumable (an episode whose index is on disk is skipped; each episode's files are written to a
temporary name and renamed, the index last) and deterministic (same episodes and system, same
bytes). Keys are the dataset's episode indices; nothing here depends on how a reader stores
episodes.
"""

from __future__ import annotations

import json
import os
import shutil
from collections import OrderedDict
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from sa_moe.data.episode import RecordedEpisode
from sa_moe.data.timeline import describe, plan_episode
from sa_moe.errors import SaMoeError
from sa_moe.modality.base import Frozen, fingerprint

if TYPE_CHECKING:
    from sa_moe.build import System

FORMAT = "sa-moe.token-cache/1"
MANIFEST = "manifest.json"
EPISODES = "episodes"
#: episodes kept memory-mapped at once
OPEN_EPISODES = 64


class TokenCacheError(SaMoeError, ValueError):
    """A cache that does not match the system, is incomplete, or misses an episode."""


def cache_fingerprints(system: System) -> dict[str, Any]:
    """``{"block_seconds", "segments": {segment: {part: sha256}}}`` of every segment (in every
    mode's layout) whose modality has frozen parts to cache."""
    layouts = [system.layout, *getattr(system, "layouts", {}).values()]
    segments: dict[str, dict[str, str]] = {}
    for layout in layouts:
        for seg in layout.segments:
            if seg.name in segments:
                continue
            mod = system.modality(seg)
            fp = dict(mod.cache_fingerprint(seg)) if mod is not None else {}
            if fp:
                segments[seg.name] = fp
    return {"block_seconds": float(system.layout.block_seconds), "segments": segments}


def episode_digest(ep: RecordedEpisode) -> str:
    """SHA-256 of what identifies an episode cheaply: its meta (less the camera map, which a
    reader that decodes no video leaves out), step count and audio length."""
    meta = {k: v for k, v in ep.meta().items() if k != "cameras"}
    return fingerprint(meta, ep.num_frames, len(ep.audio))


def _differences(cached: dict[str, Any], current: dict[str, Any]) -> list[str]:
    out = []
    if cached.get("block_seconds") != current["block_seconds"]:
        out.append(
            f"block length {cached.get('block_seconds')} s (cache) vs "
            f"{current['block_seconds']} s (system)"
        )
    a, b = cached.get("segments", {}), current["segments"]
    for seg in sorted(set(a) | set(b)):
        if seg not in b:
            out.append(f"segment {seg!r} is cached but the system caches nothing for it")
            continue
        if seg not in a:
            out.append(f"segment {seg!r} ({sorted(b[seg])}) is not in the cache")
            continue
        for part in sorted(set(a[seg]) | set(b[seg])):
            x, y = a[seg].get(part), b[seg].get(part)
            if x != y:
                what = "absent" if x is None else x[:12]
                now = "absent" if y is None else y[:12]
                out.append(f"{seg}.{part}: {what} (cache) vs {now} (system)")
    return out


def _read_json(path: Path, fix: str) -> dict[str, Any]:
    """A cache's JSON file, or a ``TokenCacheError`` naming it (truncated, not JSON)."""
    try:
        doc = json.loads(path.read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as err:
        raise TokenCacheError(
            f"token cache file {path} is unreadable or truncated ({err}); {fix}"
        ) from None
    if not isinstance(doc, dict):
        raise TokenCacheError(
            f"token cache file {path} holds {type(doc).__name__}, not an object; {fix}"
        )
    return doc


def _atomic_write(path: Path, write: Callable[[Any], None]) -> None:
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "wb") as f:
        write(f)
    os.replace(tmp, path)


class TokenCache:
    """A built cache (``build`` / ``open``); ``episode(key, ep)`` gives one episode's parts."""

    def __init__(self, root: Path, manifest: dict[str, Any], system: System) -> None:
        self.root = Path(root)
        self.manifest = manifest
        self.system = system
        self._open: OrderedDict[int, dict[str, dict[int, Frozen]]] = OrderedDict()
        self._digests: dict[int, str] = {}

    # ---- build / open -----------------------------------------------------------------------
    @classmethod
    def build(
        cls,
        root: str | Path,
        episodes: Iterable[tuple[int, RecordedEpisode]],
        system: System,
        *,
        overwrite: bool = False,
    ) -> TokenCache:
        """Run the frozen parts of ``system`` over ``(key, episode)`` pairs into ``root``.

        An existing cache of the same fingerprints is resumed (episodes already written are
        skipped); of other fingerprints it is refused unless ``overwrite`` (then it is emptied).
        """
        root = Path(root)
        current = cache_fingerprints(system)
        digest = fingerprint(current)
        path = root / MANIFEST
        if path.is_file():
            manifest = json.loads(path.read_text())
            diff = _differences(manifest.get("fingerprints", {}), current)
            if diff and not overwrite:
                raise TokenCacheError(
                    f"token cache {root} was built with other frozen parts: {'; '.join(diff)}; "
                    "build into another directory or pass overwrite=True to rebuild it"
                )
            if diff:
                shutil.rmtree(root / EPISODES, ignore_errors=True)
        manifest = {"format": FORMAT, "fingerprints": current, "digest": digest}
        (root / EPISODES).mkdir(parents=True, exist_ok=True)
        _atomic_write(
            path, lambda f: f.write(json.dumps(manifest, indent=2, sort_keys=True).encode())
        )
        cache = cls(root, manifest, system)
        for key, ep in episodes:
            key = int(key)
            index = cache._index_path(key)
            if index.is_file():
                if json.loads(index.read_text()).get("episode") != episode_digest(ep):
                    raise TokenCacheError(
                        f"token cache {root}: key {key} holds another episode than "
                        f"{describe(ep)}; keys must name the same episodes on every build "
                        "(rebuild with overwrite=True after re-indexing a dataset)"
                    )
                continue
            cache._write(key, ep, _frozen_parts(ep, system))
        return cache

    @classmethod
    def open(cls, root: str | Path, system: System) -> TokenCache:
        """Open a built cache for ``system``; other fingerprints are a ``TokenCacheError``."""
        root = Path(root)
        path = root / MANIFEST
        if not path.is_file():
            raise TokenCacheError(
                f"no token cache at {root} (no {MANIFEST}); build one with "
                "TokenCache.build(root, episodes, system)"
            )
        manifest = _read_json(path, "rebuild it (TokenCache.build(..., overwrite=True))")
        if manifest.get("format") != FORMAT:
            raise TokenCacheError(
                f"token cache {root} has format {manifest.get('format')!r}, expected {FORMAT!r}; "
                "rebuild it"
            )
        diff = _differences(manifest.get("fingerprints", {}), cache_fingerprints(system))
        if diff:
            raise TokenCacheError(
                f"token cache {root} was built with other frozen parts than this system: "
                f"{'; '.join(diff)}; rebuild it (TokenCache.build(..., overwrite=True)) or "
                "open the cache built for these tokenizers and block length"
            )
        return cls(root, manifest, system)

    # ---- reading ----------------------------------------------------------------------------
    def keys(self) -> list[int]:
        """Keys of the episodes written so far, sorted."""
        return sorted(int(p.stem) for p in (self.root / EPISODES).glob("*.json"))

    def __contains__(self, key: object) -> bool:
        return isinstance(key, int) and self._index_path(key).is_file()

    def __len__(self) -> int:
        return len(self.keys())

    def episode(
        self, key: int, ep: RecordedEpisode | None = None, system: System | None = None
    ) -> dict[str, dict[int, Frozen]]:
        """segment -> item (block or answer index) -> parts of episode ``key``.

        ep: checked against what was built under ``key``; system: checked against the one the
        cache was opened for (the same object, or one with the same fingerprints).
        """
        if system is not None and system is not self.system:
            diff = _differences(self.manifest["fingerprints"], cache_fingerprints(system))
            if diff:
                raise TokenCacheError(
                    f"token cache {self.root} was opened for another system: {'; '.join(diff)}"
                )
            self.system = system
        key = int(key)
        if key in self._open:
            self._open.move_to_end(key)
            parts, digest = self._open[key], self._digests[key]
        else:
            parts, digest = self._read(key)
            self._open[key] = parts
            self._digests[key] = digest
            while len(self._open) > OPEN_EPISODES:
                old, _ = self._open.popitem(last=False)
                self._digests.pop(old, None)
        if ep is not None and digest != episode_digest(ep):
            raise TokenCacheError(
                f"token cache {self.root}: key {key} was built from another episode than "
                f"{describe(ep)}; pass the key the cache was built with, or rebuild it"
            )
        return parts

    # ---- files ------------------------------------------------------------------------------
    def _index_path(self, key: int) -> Path:
        return self.root / EPISODES / f"{int(key):08d}.json"

    def _write(self, key: int, ep: RecordedEpisode, store: dict[str, dict[int, Frozen]]) -> None:
        flat: dict[str, list[np.ndarray]] = {}
        sizes: dict[str, int] = {}
        index: dict[str, dict[str, dict[str, list[Any]]]] = {}
        for seg in sorted(store):
            index[seg] = {}
            for item in sorted(store[seg]):
                entry = {}
                for part in sorted(store[seg][item]):
                    a = np.ascontiguousarray(store[seg][item][part])
                    dt = a.dtype.name
                    entry[part] = [dt, sizes.get(dt, 0), list(a.shape)]
                    flat.setdefault(dt, []).append(a.reshape(-1))
                    sizes[dt] = sizes.get(dt, 0) + a.size
                index[seg][str(item)] = entry
        base = self.root / EPISODES
        for dt, arrays in flat.items():
            data = np.concatenate(arrays)
            _atomic_write(base / f"{key:08d}.{dt}.npy", lambda f, d=data: np.save(f, d))
        doc = {"episode": episode_digest(ep), "dtypes": sorted(flat), "segments": index}
        text = json.dumps(doc, sort_keys=True).encode()
        _atomic_write(self._index_path(key), lambda f: f.write(text))

    def _read(self, key: int) -> tuple[dict[str, dict[int, Frozen]], str]:
        path = self._index_path(key)
        if not path.is_file():
            have = self.keys()
            raise TokenCacheError(
                f"token cache {self.root} has no episode {key} ({len(have)} episodes"
                f"{f', keys {have[0]}..{have[-1]}' if have else ''}); build it with "
                "TokenCache.build (resumes where it stopped)"
            )
        fix = "delete it and run TokenCache.build again (it rebuilds the missing episodes)"
        doc = _read_json(path, fix)
        data = {}
        for dt in doc.get("dtypes", []):
            f = self.root / EPISODES / f"{key:08d}.{dt}.npy"
            try:
                data[dt] = np.load(f, mmap_mode="r")
            except (OSError, ValueError, EOFError) as err:
                raise TokenCacheError(
                    f"token cache {self.root}: {f.name} of episode {key} is missing, truncated or "
                    f"corrupt ({err}); {fix.replace('it', path.name, 1)}"
                ) from None
        out: dict[str, dict[int, Frozen]] = {}
        for seg, items in doc["segments"].items():
            out[seg] = {}
            for item, entry in items.items():
                parts: Frozen = {}
                for part, (dt, off, shape) in entry.items():
                    size = int(np.prod(shape)) if shape else 1
                    if off + size > data[dt].shape[0]:
                        raise TokenCacheError(
                            f"token cache {self.root}: {key:08d}.{dt}.npy of episode {key} holds "
                            f"{data[dt].shape[0]} values, its index reads {seg}/{item}/{part} at "
                            f"{off}..{off + size}: truncated; "
                            f"{fix.replace('it', path.name, 1)}"
                        )
                    parts[part] = np.array(data[dt][off : off + size]).reshape(shape)
                out[seg][int(item)] = parts
        return out, doc["episode"]


def _frozen_parts(ep: RecordedEpisode, system: System) -> dict[str, dict[int, Frozen]]:
    """segment -> item -> what its modality's frozen parts make of ``ep`` (cacheable ones)."""
    plan = plan_episode(ep, system)
    store: dict[str, dict[int, Frozen]] = {}

    def cacheable(seg: Any, mod: Any) -> bool:
        return bool(mod.cache_fingerprint(seg))

    answer_ids: dict[str, list[list[Any]]] = {}
    for seg, mod, slots in plan.answers:
        parts = mod.frozen(seg, [s.text for s in slots]) if cacheable(seg, mod) else None
        if parts is None:
            answer_ids[seg.name] = [list(mod.target(seg, s.text)) for s in slots]
            continue
        store[seg.name] = {s.index: p for s, p in zip(slots, parts, strict=True)}
        answer_ids[seg.name] = [
            list(mod.from_frozen(seg, p, block=s.start_block))  # type: ignore[arg-type]
            for s, p in zip(slots, parts, strict=True)
        ]
    n = plan.num_blocks(answer_ids)
    for seg, mod, src in plan.inputs:
        if not cacheable(seg, mod):
            continue
        parts = mod.frozen(seg, plan.input_blocks(seg, src, n))
        if parts is not None:
            store[seg.name] = dict(enumerate(parts))
    for seg, mod, _, chunks in plan.series:
        if not cacheable(seg, mod) or not chunks:
            continue
        blocks = sorted(chunks)
        parts = mod.frozen(seg, [chunks[k] for k in blocks])
        if parts is not None:
            store[seg.name] = dict(zip(blocks, parts, strict=True))
    return store


__all__ = ["FORMAT", "TokenCache", "TokenCacheError", "cache_fingerprints", "episode_digest"]


def dataset_cache_root(dataset: str | Path, system: System) -> Path:
    """Where ``system``'s cache of ``dataset`` lives: ``<dataset>/cache/<16 hex of its
    fingerprints>`` (beside the LeRobot files, which readers ignore), so the caches of several
    block lengths or tokenizers sit side by side."""
    return Path(dataset) / "cache" / fingerprint(cache_fingerprints(system))[:16]


def dataset_cache(
    dataset: str | Path,
    system: System,
    *,
    build: bool = True,
    progress: Callable[[int, int], None] | None = None,
) -> TokenCache:
    """The token cache of every episode of the LeRobot ``dataset`` for ``system`` (built or
    completed first when ``build``; keys are the dataset's episode indices). progress:
    ``(done, total)`` after each episode."""
    from sa_moe.data.lerobot import LeRobotDataset

    root = dataset_cache_root(dataset, system)
    ds = LeRobotDataset(Path(dataset))
    if not build:
        cache = TokenCache.open(root, system)
        missing = [i for i in range(ds.num_episodes) if i not in cache]
        if missing:
            raise TokenCacheError(
                f"token cache {root} holds {len(cache)} of {ds.num_episodes} episodes; build it "
                "with `sa-moe data cache DATASET experiment=...` (it resumes)"
            )
        return cache
    done = set()
    if (root / MANIFEST).is_file():
        done = set(TokenCache.open(root, system).keys())

    def episodes() -> Iterable[tuple[int, RecordedEpisode]]:
        for i in range(ds.num_episodes):
            if i not in done:  # skip decoding what is cached (build re-checks the digest)
                yield i, ds.episode(i)
            if progress is not None:
                progress(i + 1, ds.num_episodes)

    TokenCache.build(root, episodes(), system)
    return TokenCache.open(root, system)

"""Train / validation / test splits that mean something.

A split is disjoint from the others in four things:

- **initial-state seeds**: each split owns a seed range; episode ``i`` of a split uses seed
  ``start + seed_offset + i``. ``test`` starts at 0, so its first 50 seeds are the tabletop's
  fixed benchmark states (LIBERO's 50 per task). ``unseen`` is a fourth range no split trains or
  selects on, for evaluation "on other seeds than any split". A seed offset that would run out of
  its split's range (into another split's) is refused.
- **speakers**: every espeak (voice, variant) pair belongs to exactly one split (a stable hash of
  the pair, about 80/10/10); rate, pitch and pitch range are drawn per episode on top.
- **questions**: the QA corpus assigns each question a split (``sa_moe.tasks.qa_corpus``).
- **instruction paraphrases**: tabletop task ``k`` has paraphrases ``0..n-1``; train speaks the
  canonical one (0) and any beyond the third, validation paraphrase 1, test paraphrase 2. The
  playtable's instruction forms are split the same way (``PLAYTABLE_FORMS``).

Barge-in commands and the context questions are the paper's fixed lists, shared by every split
(the paper re-synthesises each command 150 times for training and 20 for testing): they differ by
speaker and scene, not by wording.
"""

from __future__ import annotations

import hashlib
import random
from dataclasses import dataclass

from sa_moe.errors import SaMoeError
from sa_moe.plugins.speech.tts import DEFAULT_VARIANTS, ENGLISH_VOICES, Speaker

SPLITS: tuple[str, ...] = ("train", "validation", "test")
#: every named seed range; ``unseen`` is for evaluation only
SEED_RANGES: dict[str, tuple[int, int]] = {
    "test": (0, 100_000),
    "validation": (100_000, 200_000),
    "train": (1_000_000, 10_000_000),
    "unseen": (20_000_000, 30_000_000),
}
#: speaker pools: fraction of (voice, variant) pairs per split (``unseen`` speaks with test's)
SPEAKER_SHARES: dict[str, float] = {"train": 0.8, "validation": 0.1, "test": 0.1}
#: instruction paraphrase indices per split (``None``: every index from the third on)
PARAPHRASES: dict[str, tuple[int, ...]] = {"train": (0,), "validation": (1,), "test": (2,)}
#: the playtable's instruction forms: canonical CALVIN annotation, then polite wrappers
PLAYTABLE_FORMS: tuple[str, ...] = ("{}", "could you {} please", "I would like you to {}", "{} now")


class SplitError(SaMoeError, ValueError):
    """An unknown split, or a seed offset that leaves its split's range."""


def check_split(split: str, *, allow_unseen: bool = False) -> str:
    """``split`` if it is a known split name, else a ``SplitError`` listing them."""
    names = (*SPLITS, "unseen") if allow_unseen else SPLITS
    if split not in names:
        raise SplitError(f"unknown split {split!r}; choose one of {', '.join(names)}")
    return split


def episode_seed(split: str, index: int, seed_offset: int = 0) -> int:
    """The initial-state seed of episode ``index`` of ``split``; refuses leaving the range."""
    check_split(split, allow_unseen=True)
    lo, hi = SEED_RANGES[split]
    if seed_offset < 0 or index < 0:
        raise SplitError(
            f"split {split}: seed_offset ({seed_offset}) and episode index ({index}) must be >= 0"
        )
    seed = lo + seed_offset + index
    if seed >= hi:
        raise SplitError(
            f"split {split}: seed_offset {seed_offset} + episode {index} gives seed {seed}, past "
            f"the split's range [{lo}, {hi}) and into another split's; use a smaller offset, "
            "fewer episodes, or split=unseen"
        )
    return seed


def split_of_seed(seed: int) -> str | None:
    """The split whose range holds ``seed`` (None: no split's)."""
    for name, (lo, hi) in SEED_RANGES.items():
        if lo <= seed < hi:
            return name
    return None


def _bucket(text: str) -> float:
    """A stable number in [0, 1) for ``text`` (SHA-256, the same on every machine)."""
    return int.from_bytes(hashlib.sha256(text.encode()).digest()[:8], "big") / 2**64


def speaker_pairs(split: str) -> list[tuple[str, str | None]]:
    """The (voice, variant) pairs of ``split``'s speakers (disjoint across splits)."""
    check_split(split, allow_unseen=True)
    pool = "test" if split == "unseen" else split
    edges, acc = {}, 0.0
    for name in SPLITS:
        edges[name] = (acc, acc + SPEAKER_SHARES[name])
        acc += SPEAKER_SHARES[name]
    lo, hi = edges[pool]
    pairs = [
        (v, var)
        for v in ENGLISH_VOICES
        for var in DEFAULT_VARIANTS
        if lo <= _bucket(f"{v}+{var}") < hi
    ]
    return pairs


def speaker(split: str, seed: int) -> Speaker:
    """The speaker of the episode with ``seed`` in ``split`` (deterministic)."""
    pairs = speaker_pairs(split)
    rng = random.Random(f"speaker:{split}:{seed}")
    voice, variant = pairs[rng.randrange(len(pairs))]
    return Speaker(
        voice=voice,
        variant=variant,
        rate=rng.randint(140, 200),
        pitch=rng.randint(30, 70),
        pitch_range=rng.randint(30, 80),
        noise_seed=rng.randrange(2**31),
    )


def paraphrase_indices(split: str, count: int) -> tuple[int, ...]:
    """The paraphrase indices of a task with ``count`` paraphrases that ``split`` may speak."""
    check_split(split, allow_unseen=True)
    pool = "test" if split == "unseen" else split
    if count < 3:  # too few to hold out: every split speaks the canonical form
        return (0,)
    out = PARAPHRASES[pool]
    if pool == "train":
        out = out + tuple(range(3, count))
    return out


@dataclass(frozen=True)
class SplitInfo:
    """What ``sa-moe data describe`` prints about one split."""

    name: str
    seeds: tuple[int, int]
    speakers: int
    voices: tuple[str, ...]
    paraphrases: str


def describe_splits() -> list[SplitInfo]:
    """One ``SplitInfo`` per split (and ``unseen``)."""
    out = []
    for name in (*SPLITS, "unseen"):
        pairs = speaker_pairs(name)
        pool = "test" if name == "unseen" else name
        para = ",".join(str(i) for i in PARAPHRASES[pool]) + (",3+" if pool == "train" else "")
        out.append(
            SplitInfo(
                name,
                SEED_RANGES[name],
                len(pairs),
                tuple(sorted({f"{v}+{var}" if var else v for v, var in pairs}))[:6],
                para,
            )
        )
    return out

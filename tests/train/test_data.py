"""The batch order: a pure function of (seed, epoch, step), one mode per forward, mixtures."""

from __future__ import annotations

from collections import Counter

import pytest
import torch

from sa_moe.train.data import BatchSampler, EpisodeRef, TrainDataError, micro_batches

torch.set_num_threads(1)


def _refs(n_speech: int = 6, n_default: int = 4) -> list[EpisodeRef]:
    refs = []
    for i in range(n_speech):
        refs.append(EpisodeRef(0, i, "asr" if i % 2 else "spoken_qa", "speech_only", 200 + i, 50))
    for i in range(n_default):
        refs.append(EpisodeRef(0, n_speech + i, "speech_manipulation", "default", 400 + i, 60))
    return refs


def test_order_is_a_function_of_seed_and_epoch() -> None:
    refs = _refs()
    a, b = BatchSampler(refs, 2, seed=3), BatchSampler(refs, 2, seed=3)
    assert a.steps_per_epoch == 5
    assert [a.batch(s) for s in range(12)] == [b.batch(s) for s in range(12)]
    assert a.epoch(0) != a.epoch(1) and a.epoch(0) != BatchSampler(refs, 2, seed=4).epoch(0)
    assert sorted(i for batch in a.epoch(1) for i in batch) == list(range(10))  # each once
    assert a.position(7) == (1, 2) and a.batch(7) == a.epoch(1)[2]
    # ranks split each global batch
    r0, r1 = (
        BatchSampler(refs, 2, seed=3, rank=0, world=2),
        BatchSampler(refs, 2, seed=3, rank=1, world=2),
    )
    assert [r0.batch(0)[0], r1.batch(0)[0]] == a.batch(0)


def test_bucketing_and_micro_batches_keep_one_mode_per_forward() -> None:
    refs = _refs()
    s = BatchSampler(refs, 4, seed=0, bucket_batches=2)
    for batch in s.epoch(0):
        for mb in micro_batches(refs, batch, 2):
            assert len({refs[i].mode for i in mb}) == 1 and len(mb) <= 2
            assert [refs[i].rows for i in mb] == sorted((refs[i].rows for i in mb), reverse=True)
    # a batch sorted within its bucket run: modes grouped
    modes = [[refs[i].mode for i in b] for b in s.epoch(0)]
    assert sum(len(set(m)) for m in modes) <= len(modes) + 1


def test_mixture_weights_set_the_slots_per_task() -> None:
    refs = _refs()
    s = BatchSampler(
        refs, 2, seed=0, weights={"asr": 1.0, "spoken_qa": 1.0, "speech_manipulation": 3.0}
    )
    assert s.slots == {"asr": 2, "spoken_qa": 2, "speech_manipulation": 6}
    seen = Counter(refs[i].task for b in s.epoch(0) for i in b)
    assert seen == {"asr": 2, "spoken_qa": 2, "speech_manipulation": 6}
    only = BatchSampler(refs, 2, seed=0, weights={"asr": 1.0})  # other tasks not sampled
    assert {refs[i].task for b in only.epoch(0) for i in b} == {"asr"}


def test_a_batch_larger_than_the_data_is_refused() -> None:
    with pytest.raises(TrainDataError, match=r"train.batch_size=16 is more than the 10 episodes"):
        BatchSampler(_refs(), 16)

import pytest
import torch

from sa_moe.model import SAMoE, decode

from .test_samoe import ellsa_route

ATOL = 1e-5


def _model(experts, n):
    names = ["llama", "qwen2", "mistral"][:n]
    return SAMoE([experts[k] for k in names])


def _concat_logits(outs, routes, n):
    """Per-expert logits of several chunk forwards -> per-expert row-major over the full seq
    (B == 1)."""
    return [torch.cat([o.logits[e] for o in outs]) for e in range(n)]


@pytest.mark.parametrize("n", [2, 3])
@pytest.mark.parametrize("step", [1, 4])
def test_prefill_then_incremental_equals_full_forward(experts, n, step):
    model = _model(experts, n)
    T = 30
    route = ellsa_route(1, T, n)
    ids = torch.randint(0, 89, (1, T))
    full = model(ids, route)
    cache = model.new_cache(1, capacity=4)  # small capacity: exercises growth
    outs = [model(ids[:, :10], route[:, :10], cache=cache)]
    for s in range(10, T, step):
        outs.append(model(ids[:, s : s + step], route[:, s : s + step], cache=cache))
    assert len(cache) == T and int(cache.next_position) == T
    got = _concat_logits(outs, route, n)
    for e in range(n):
        torch.testing.assert_close(got[e], full.logits[e], atol=ATOL, rtol=0)
    assert cache.meta.position[0].tolist() == list(range(T))
    assert cache.meta.expert[0].tolist() == route[0].tolist()


def test_batched_incremental_with_padding(experts):
    model = _model(experts, 2)
    B, T = 2, 18
    route = ellsa_route(B, T, 2)
    ids = torch.randint(0, 89, (B, T))
    mask = torch.ones(B, T, dtype=torch.long)
    mask[1, :4] = 0  # left padding of item 1
    pos = (mask.cumsum(1) - 1).clamp(min=0)
    full = model(ids, route, position_ids=pos, attention_mask=mask)
    cache = model.new_cache(B)
    o1 = model(
        ids[:, :9], route[:, :9], position_ids=pos[:, :9], attention_mask=mask[:, :9], cache=cache
    )
    o2 = model(ids[:, 9:], route[:, 9:], position_ids=pos[:, 9:], cache=cache)
    assert cache.next_position.tolist() == [18, 14]
    for e in range(2):
        sel = route == e
        real = mask.bool()
        full_e = torch.zeros(B, T, full.logits[e].shape[1])
        full_e[sel] = full.logits[e]
        inc = torch.zeros_like(full_e)
        s1, s2 = sel.clone(), sel.clone()
        s1[:, 9:] = False
        s2[:, :9] = False
        inc[s1] = o1.logits[e]
        inc[s2] = o2.logits[e]
        keep = sel & real
        torch.testing.assert_close(inc[keep], full_e[keep], atol=ATOL, rtol=0)


def test_eviction_equals_masked_full_forward_and_keeps_positions(experts):
    model = _model(experts, 2)
    T = 24
    route = ellsa_route(1, T, 2)
    ids = torch.randint(0, 89, (1, T))
    block = (torch.arange(T) // 8)[None]
    cache = model.new_cache(1)
    model(
        ids[:, :16], route[:, :16], cache=cache, block_ids=block[:, :16], segment_ids=route[:, :16]
    )
    # keep expert 0 rows of every block, expert 1 rows only of block 1
    removed = cache.evict(lambda m: (m.segment == 0) | (m.block == 1))
    kept = (route[0, :16] == 0) | (block[0, :16] == 1)
    assert removed == int((~kept).sum())
    assert cache.meta.position[0].tolist() == torch.arange(16)[kept].tolist()
    assert int(cache.next_position) == 16
    out = model(ids[:, 16:], route[:, 16:], cache=cache)  # positions 16.. from next_position
    # reference: one full forward where the evicted rows are hidden from the later queries
    allow = torch.ones(T, T, dtype=torch.bool)
    allow[16:, :16] = kept
    full = model(ids, route, attn_mask=allow[None])
    for e in range(2):
        tail = (route[0] == e).nonzero()[:, 0] >= 16
        torch.testing.assert_close(out.logits[e], full.logits[e][tail], atol=ATOL, rtol=0)


def test_read_only_forward_leaves_cache_unchanged_and_clone_is_independent(experts):
    model = _model(experts, 2)
    ids = torch.randint(0, 89, (1, 12))
    route = ellsa_route(1, 12, 2)
    cache = model.new_cache(1)
    model(ids[:, :8], route[:, :8], cache=cache)
    snap = [t.clone() for t in cache._k + cache._v]
    meta = cache.meta
    with cache.frozen():
        a = model(ids[:, 8:], route[:, 8:], cache=cache)
    b = model(ids[:, 8:], route[:, 8:], cache=cache, update_cache=False)
    assert len(cache) == 8
    assert all(torch.equal(x, y) for x, y in zip(snap, cache._k + cache._v))
    assert torch.equal(meta.position, cache.meta.position)
    for e in range(2):
        torch.testing.assert_close(a.logits[e], b.logits[e], atol=0, rtol=0)
    fork = cache.clone()
    model(ids[:, 8:], route[:, 8:], cache=fork)
    assert len(fork) == 12 and len(cache) == 8
    assert all(torch.equal(x, y) for x, y in zip(snap, cache._k + cache._v))
    c = model(ids[:, 8:], route[:, 8:], cache=cache)
    for e in range(2):
        torch.testing.assert_close(c.logits[e], a.logits[e], atol=0, rtol=0)
    cache.crop(8)
    assert len(cache) == 8 and int(cache.next_position) == 8


def test_memory_is_bounded_by_eviction(experts):
    model = _model(experts, 2)
    cache = model.new_cache(1)
    sizes = []
    for blk in range(12):
        ids = torch.randint(0, 89, (1, 10))
        route = torch.tensor([[0] * 4 + [1] * 6])
        seg = route.clone()
        model(ids, route, cache=cache, block_ids=torch.full((1, 10), blk), segment_ids=seg)
        cache.evict(lambda m, blk=blk: (m.segment == 0) | (m.block >= blk - 1))
        sizes.append(cache.nbytes())
    growth = [b - a for a, b in zip(sizes[2:], sizes[3:])]
    per_block_speech = sizes[3] - sizes[2]
    assert all(g == per_block_speech for g in growth)  # only the kept speech rows grow
    per_row = sizes[0] // 10
    assert sizes[-1] == (12 * 4 + 2 * 6) * per_row  # all speech rows + the last 2 blocks' others


def test_constrained_decoding(experts):
    model = _model(experts, 2)
    cache = model.new_cache(2)
    ids = torch.randint(0, 89, (2, 6))
    route = torch.tensor([[0, 0, 1, 1, 1, 1]] * 2)
    out = model(ids, route, cache=cache)
    last = out.logits[1].view(2, 4, -1)[:, -1]
    allowed = list(range(50, 60))
    res = decode(model, cache, expert=1, logits=last, max_new_tokens=7, allowed_ids=allowed)
    assert res.ids.shape == (2, 7) and bool((res.lengths == 7).all())
    assert set(res.ids.flatten().tolist()) <= set(allowed)
    assert len(cache) == 6 + 6  # the last id of each item is left for the caller to feed
    # stop id: make the first greedy choice a stop -> one id, nothing fed
    first = last.masked_fill(
        ~torch.isin(torch.arange(last.shape[1]), torch.tensor(allowed)), -1e9
    ).argmax(-1)
    cache2 = model.new_cache(2)
    model(ids, route, cache=cache2)
    res2 = decode(
        model,
        cache2,
        expert=1,
        logits=last,
        max_new_tokens=7,
        allowed_ids=allowed,
        stop_ids=first.tolist(),
    )
    assert bool(res2.stopped.all()) and res2.lengths.tolist() == [1, 1]
    assert len(cache2) == 6
    with pytest.raises(ValueError, match="allowed ids"):
        decode(model, cache2, expert=1, logits=last, max_new_tokens=2, allowed_ids=[10_000])


def test_decode_matches_step_by_step_greedy(experts):
    model = _model(experts, 2)
    ids = torch.randint(0, 89, (1, 5))
    route = torch.zeros(1, 5, dtype=torch.long)
    cache = model.new_cache(1)
    out = model(ids, route, cache=cache)
    res = decode(model, cache, expert=0, logits=out.logits[0][-1:], max_new_tokens=5)
    seq = ids.clone()
    for _ in range(5):
        lg = model(seq, torch.zeros_like(seq)).logits[0][-1]
        seq = torch.cat([seq, lg.argmax().view(1, 1)], 1)
    assert res.item(0) == seq[0, 5:].tolist()
    # sampling is reproducible with a generator
    g1, g2 = torch.Generator().manual_seed(3), torch.Generator().manual_seed(3)
    c1, c2 = cache.clone(), cache.clone()
    c1.crop(5), c2.crop(5)
    s1 = decode(
        model,
        c1,
        expert=0,
        logits=out.logits[0][-1:],
        max_new_tokens=4,
        temperature=1.0,
        generator=g1,
    )
    s2 = decode(
        model,
        c2,
        expert=0,
        logits=out.logits[0][-1:],
        max_new_tokens=4,
        temperature=1.0,
        generator=g2,
    )
    assert s1.item(0) == s2.item(0)


def test_bf16_forward_and_cache_follow_the_model_dtype(experts):
    model = _model(experts, 2)
    ids = torch.randint(0, 89, (1, 16))
    route = ellsa_route(1, 16, 2)
    ref = model(ids, route)
    model.to(torch.bfloat16)
    try:
        cache = model.new_cache(1)
        a = model(ids[:, :10], route[:, :10], cache=cache)
        b = model(ids[:, 10:], route[:, 10:], cache=cache)
        assert cache._k[0].dtype == torch.bfloat16
        for e in range(2):
            got = torch.cat([a.logits[e], b.logits[e]]).float()
            assert got.dtype == torch.float32 and torch.isfinite(got).all()
            # bf16 keeps ~3 significant digits: the logits stay close to fp32's
            assert (got - ref.logits[e]).abs().max() < 0.1 * ref.logits[e].abs().max()
    finally:
        model.float()

import pytest
import torch
from transformers import LlamaConfig

from sa_moe.model import Expert, SAMoE
from sa_moe.sequence import HistoryPolicy, SequenceBuilder, layout_1s
from sa_moe.sequence.layout import Segment, TimeBlockLayout

from .conftest import attach_dict, from_parts


def test_policy_windows_from_the_layout():
    lay = layout_1s()
    p = HistoryPolicy.from_layout(lay)
    assert p.windows == (None, None, 2, 2, None, 2)
    assert p.names == (
        "prompt",
        "speech_in",
        "image_front",
        "image_wrist",
        "text_out",
        "action_out",
    )


def test_keep_rule_while_block_3_is_built():
    lay = layout_1s()
    p = HistoryPolicy.from_layout(lay)
    blocks = torch.tensor([[0, 1, 2, 3, 4]])
    for name, want in [
        ("speech_in", [True] * 5),
        ("text_out", [True] * 5),
        ("image_front", [False, False, True, True, True]),  # blocks 2 (previous) and 3 (current)
        ("action_out", [False, False, True, True, True]),
    ]:
        seg = torch.full_like(blocks, lay.tag(name))
        assert p.keep(blocks, seg, 3).tolist() == [want], name
    assert p.kept_blocks(lay.tag("image_front"), 3) == range(2, 4)
    assert p.kept_blocks(lay.tag("image_front"), 0) == range(0, 1)
    assert p.kept_blocks(lay.tag("speech_in"), 3) is None
    # prompt rows (block -1) and padding rows (tag -1) always stay
    assert p.keep(torch.tensor([-1, -2]), torch.tensor([0, -1]), 9).tolist() == [True, True]
    assert p.keeps(1, lay.tag("action_out"), 3) is False and p.keeps(2, lay.tag("action_out"), 3)


def test_window_one_and_per_item_current_block():
    p = HistoryPolicy([None, 1, 3])
    block = torch.tensor([[0, 1, 2, 3], [0, 1, 2, 3]])
    seg = torch.tensor([[1, 1, 2, 2], [1, 1, 2, 2]])
    assert p.keep(block, seg, torch.tensor([1, 3])).tolist() == [
        [False, True, True, True],  # current 1: tag 1 keeps block 1 only
        [False, False, True, True],  # current 3: tag 1 keeps block 3 only (none here)
    ]
    assert p.keep(block, seg, 2).tolist() == [[False, False, True, True]] * 2
    with pytest.raises(ValueError, match="use >= 1 blocks"):
        HistoryPolicy([None, 0])
    with pytest.raises(ValueError, match="segment tag 5 unknown"):
        p.keep(block, torch.full_like(block, 5), 1)


def test_builder_rows_equal_runtime_rows_after_eviction_metadata():
    """Simulate the runtime's cache metadata: append each block, evict with the same policy."""
    lay = layout_1s()
    table = attach_dict(lay)
    tl = from_parts(
        6, speech=5, images={"image_front": [[1, 2, 3]] * 6, "image_wrist": [[4]] * 6},
        answers=[(list(range(10, 22)), 2)], actions=[[1990 + b] * (b + 1) for b in range(6)],
        prompt_ids=[7, 8],
    )  # fmt: skip
    b = SequenceBuilder(lay, table)
    full = SequenceBuilder(lay, table, apply_history=False).build(tl)
    policy = b.policy
    meta = {k: torch.zeros(1, 0, dtype=torch.long) for k in ("position", "block", "segment")}
    for k in range(tl.num_blocks):
        # the runtime evicts before (or after: same result) appending block k
        keep = policy.keep(meta["block"], meta["segment"], k)
        meta = {n: t[keep].view(1, -1) for n, t in meta.items()}
        new = (full.block_ids[0] == k) | ((full.block_ids[0] == -1) & (k == 0))
        meta["position"] = torch.cat([meta["position"], full.position_ids[:, new]], 1)
        meta["block"] = torch.cat([meta["block"], full.block_ids[:, new]], 1)
        meta["segment"] = torch.cat([meta["segment"], full.segment_ids[:, new]], 1)
        built = b.build(tl, upto_block=k)
        assert torch.equal(built.position_ids, meta["position"]), k
        assert torch.equal(built.block_ids, meta["block"]) and torch.equal(
            built.segment_ids, meta["segment"]
        )
        present = {(blk, name) for (_, blk, name) in built.spans}
        images = {blk for blk, name in present if name == "image_front"}
        actions = {blk for blk, name in present if name == "action_out"}
        assert images == actions == set(range(max(0, k - 1), k + 1))
        assert {blk for blk, name in present if name == "text_out"} == set(range(k + 1))


def tiny(name, vocab, hidden, seed):
    cfg = LlamaConfig(
        vocab_size=vocab, hidden_size=hidden, intermediate_size=2 * hidden, num_hidden_layers=2,
        num_attention_heads=2, num_key_value_heads=1, head_dim=16, max_position_embeddings=1024,
        rope_theta=10000.0 if name == "speech" else 1e6,
    )  # fmt: skip
    return Expert.from_config(name, cfg, seed=seed)


@pytest.fixture(scope="module")
def tiny_model():
    speech, action = tiny("speech", 64, 32, 0), tiny("action", 80, 48, 1)
    lay = layout_1s()
    table = lay.attach([speech, action])
    return lay, table, SAMoE([speech, action])


def tiny_timeline(blocks=4):
    return from_parts(
        blocks, speech=[torch.randn(5, 32) for _ in range(blocks)],
        images={"image_front": [[1, 2, 3]] * blocks, "image_wrist": [[4, 5]] * blocks},
        answers=[([10, 11, 12, 13, 14, 15, 16, 17, 18], 1)] if blocks >= 3 else [([9], 0)], actions=[[70 + b, 71] for b in range(blocks)],
        prompt_ids=[3, 4, 5],
    )  # fmt: skip


def block_slices(full, k):
    cols = (full.block_ids[0] == k) | ((full.block_ids[0] == -1) & (k == 0))
    counts = [s.count for s in full.embed_sources]
    starts = [sum(counts[:i]) for i in range(len(counts))]
    rows = slice(starts[k], starts[k] + counts[k])
    return cols, rows


@torch.no_grad()
def test_real_cache_eviction_keeps_the_builders_rows(tiny_model):
    lay, table, model = tiny_model
    tl = tiny_timeline(5)
    builder = SequenceBuilder(lay, table)
    full = SequenceBuilder(lay, table, apply_history=False).build(tl)
    cache = model.new_cache(1)
    for k in range(tl.num_blocks):
        cache.evict(lambda m, k=k: builder.policy.keep_rows(m, k))
        cols, rows = block_slices(full, k)
        model(
            full.input_ids[:, cols], full.expert_ids[:, cols], full.position_ids[:, cols],
            embed_mask=full.embed_mask[:, cols], embeds={0: full.embeds[0][rows]}, cache=cache,
            block_ids=full.block_ids[:, cols], segment_ids=full.segment_ids[:, cols],
        )  # fmt: skip
        built = builder.build(tl, upto_block=k)
        meta = cache.meta
        assert bool(meta.valid.all())
        assert torch.equal(meta.position, built.position_ids), k
        assert torch.equal(meta.expert, built.expert_ids)
        assert torch.equal(meta.block, built.block_ids) and torch.equal(
            meta.segment, built.segment_ids
        )


@torch.no_grad()
def test_sequence_batch_runs_through_samoe(tiny_model):
    lay, table, model = tiny_model
    tl = tiny_timeline(3)
    full = SequenceBuilder(lay, table, apply_history=False).build(tl)
    out = model(**full.model_inputs(), labels=full.labels)
    assert torch.isfinite(out.loss)
    routed = [int((full.expert_ids == e).sum()) for e in range(2)]
    assert [h.shape[0] for h in out.hidden_states] == routed
    # block-by-block with the cache (nothing evicted) equals the one full forward
    cache = model.new_cache(1)
    for k in range(tl.num_blocks):
        cols, rows = block_slices(full, k)
        step = model(
            full.input_ids[:, cols], full.expert_ids[:, cols], full.position_ids[:, cols],
            embed_mask=full.embed_mask[:, cols], embeds={0: full.embeds[0][rows]}, cache=cache,
            block_ids=full.block_ids[:, cols], segment_ids=full.segment_ids[:, cols],
        )  # fmt: skip
        for e in range(2):
            mine = cols.nonzero().flatten()
            sel = torch.isin(out.index[e], mine)
            torch.testing.assert_close(step.logits[e], out.logits[e][sel], atol=1e-5, rtol=1e-5)
    # a padded batch of two timelines gives each item the logits it gets alone
    two = SequenceBuilder(lay, table, apply_history=False, padding_side="left").build(
        [tiny_timeline(2), tl]
    )
    out2 = model(**two.model_inputs())
    off = two.length - full.length
    for e in range(2):
        item1 = out2.index[e] >= two.length
        assert torch.equal(out2.index[e][item1] - two.length - off, out.index[e])
        torch.testing.assert_close(out2.logits[e][item1], out.logits[e], atol=1e-5, rtol=1e-5)


def test_custom_window_one_layout():
    seg = Segment.of("image", "image", "input", 4, history=1)
    txt = Segment.of("text", "text", "output", 2, fill="silence")
    lay = TimeBlockLayout(0.5, (seg, txt))
    table = attach_dict(lay.with_variant("dense"))
    b = SequenceBuilder(lay.with_variant("dense"), table)
    tl = from_parts(3, images={"image": [[1], [2], [3]]}, text_budget=2)
    batch = b.build(tl)
    assert [(blk, n) for (_, blk, n) in batch.spans] == [
        (0, "text"),
        (1, "text"),
        (2, "image"),
        (2, "text"),
    ]

"""The four first-party modalities through a real bound System: pipelines, decoding with every
repair named, fills, and the vocabulary surgery's disjointness proof."""

import numpy as np
import pytest

from sa_moe.build import BuildError, System
from sa_moe.sequence import tokens as tk
from tests.conftest import make_system, smooth_chunks


@pytest.fixture(scope="module")
def system(fast_tok):
    return make_system(fast_tok)


def text(system):
    return system.modality("text_out"), system.layout.segment("text_out")


def action(system):
    return system.modality("action_out"), system.layout.segment("action_out")


def sid(system, seg, token):
    return system.token_ids.id(seg.expert, token)


def test_pipelines_are_explicit_and_ordered(system):
    assert system.modalities["action"].pipeline.names() == [
        "binarize_gripper",
        "normalize",
        "fast",
        "vocab",
    ]
    assert system.modalities["image"].pipeline.names() == ["vq", "vocab"]
    assert system.modalities["speech"].pipeline.names() == ["fbank", "encoder", "adapter"]
    assert system.modalities["text"].pipeline.names() == ["bpe"]
    assert "expert id = 1399 - FAST id" in repr(system.modalities["action"].pipeline)


def test_text_decoding_names_every_repair(system):
    mod, seg = text(system)
    words = system.modalities["text"].tokenizer.encode("pick up the bowl")
    S = sid(system, seg, tk.SILENCE)
    d = mod.decode(seg, words)
    assert d.words == "pick up the bowl" and d.problems == [] and not d.ended and not d.is_fill
    d = mod.decode(seg, [*words[:2], S])
    assert d.ended and d.words == system.modalities["text"].tokenizer.decode(words[:2]).strip()
    d = mod.decode(seg, [S])
    assert d.is_fill and d.words == "" and not d.ended and d.problems == []
    d = mod.decode(seg, [words[0], sid(system, seg, tk.SPEECH_START), words[1]])
    assert d.problems == ["text: unexpected special token <|speech_start|> dropped"]
    # the text segment can never generate another segment's boundary tokens or <|endoftext|>
    allowed = set(mod.allowed_ids(seg).tolist())
    others = {
        system.token_ids.id(seg.expert, t) for t in (tk.SPEECH_START, tk.TEXT_END, tk.PROMPT_START)
    }
    tok = system.modalities["text"].tokenizer.hf
    assert not allowed & others and tok.convert_tokens_to_ids("<|endoftext|>") not in allowed
    assert sid(system, seg, tk.SILENCE) in allowed and set(words) <= allowed
    d = mod.decode(seg, [words[0], S, words[1]])
    assert d.problems == ["text: 1 id(s) after <|silence|> ignored"]
    d = mod.decode(seg, [words[0]] * 9)
    assert d.problems == ["text: 9 tokens exceed the budget of 8"]
    d = mod.decode(seg, [])
    assert d.problems == ["text: empty segment (neither ids nor <|silence|>); read as silence"]


def test_action_round_trip_repairs_and_fill(system, fast_tok):
    mod, seg = action(system)
    chunk = smooth_chunks(1, seed=5)[0]
    ids = mod.encode_chunk(seg, chunk)
    assert all(1399 - fast_tok.vocab_size < i <= 1399 for i in ids)
    d = mod.decode(seg, ids)
    assert d.problems == [] and d.actions.shape == (10, 7) and not d.is_fill
    assert np.abs(d.actions[:, :6] - chunk[:, :6]).max() < 0.15  # FAST + quantile round trip
    np.testing.assert_array_equal(d.actions[:, 6], np.where(chunk[:, 6] > 0, 1.0, -1.0))
    d = mod.decode(seg, [*ids, 5])
    assert d.problems == ["action: id 5 outside FAST range [1144, 1399] dropped"]
    d = mod.decode(seg, [])
    assert d.actions is None and d.problems == ["action: no FAST ids to decode"] and d.is_fill
    d = mod.decode(seg, ids[:2])
    assert d.actions.shape == (10, 7) and d.problems[0].startswith("action: malformed FAST ids (")
    # the pipeline is what runs: its decode (bottom-up) gives decode()'s actions
    np.testing.assert_array_equal(mod.pipeline_for(seg).decode(ids), mod.decode(seg, ids).actions)
    fill = system.fill_ids["action_out"]
    assert fill == mod.encode_chunk(seg, np.tile([0, 0, 0, 0, 0, 0, -1.0], (10, 1)))
    assert mod.decode(seg, fill).is_fill


def others(system):
    return [m for n, m in system.modalities.items() if n != "image"]


def test_vocabulary_ranges_are_proven_disjoint(fast_tok):
    from sa_moe.plugins.vision.modality import ImageModality

    good = make_system(fast_tok)
    img = good.modalities["image"]
    with pytest.raises(
        BuildError,
        match=r"expert .action.: image \(image\) ids \[1000, 1255\] overlap FAST \(action\) ids \[1144, 1399\]",
    ):
        bad = ImageModality(img.tokenizer, cameras=img.roles, offset=1000)
        System.assemble(good.experts, good.layout, [*others(good), bad])
    with pytest.raises(
        BuildError, match=r"image \(image\) ids \[1300, 1555\] fall outside its vocabulary of 1404"
    ):
        bad = ImageModality(img.tokenizer, cameras=img.roles, offset=1300)
        System.assemble(good.experts, good.layout, [*others(good), bad])

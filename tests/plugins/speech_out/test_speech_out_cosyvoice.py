"""The CosyVoice2-style slot wired with tiny random-weight stand-ins of its three parts."""

import numpy as np
import pytest
import torch

from sa_moe.plugins.speech_out import SpeechOutputError
from sa_moe.plugins.speech_out.cosyvoice import save_stand_ins


@pytest.fixture(scope="module")
def parts(tmp_path_factory):
    return save_stand_ins(tmp_path_factory.mktemp("cosyvoice2"))


def test_config_builds_the_slot_and_the_session_speaks_through_it(parts, fast_tok):
    from sa_moe.build import build
    from sa_moe.conf import compose
    from sa_moe.runtime import DuplexSession
    from tests.conftest import make_system
    from tests.runtime.test_session import _always_cancel

    cfg = compose(
        [
            "experiment=ellsa",
            "size=tiny",
            "speech_output=cosyvoice2",
            f"speech_output.lm_dir={parts['lm']}",
            f"speech_output.flow_dir={parts['flow']}",
            f"speech_output.vocoder_dir={parts['vocoder']}",
            "speech_output.connector_hidden=32",
        ]
    )
    so = build(cfg, parts=("model", "voice")).speech_output
    assert type(so).__name__ == "CosyVoice2Output"
    assert (so.hidden_size, so.sample_rate, so.samples_per_unit, so.units_per_block) == (
        64,
        24000,
        960,
        25,
    )
    kinds = so.parameter_kinds()
    assert {k for n, k in kinds.items() if n.startswith("connector.")} == {"synthesizer_connector"}
    assert {k for n, k in kinds.items() if n.startswith(("lm.", "flow.", "vocoder."))} == {
        "synthesizer"
    }
    system = make_system(fast_tok)
    system.tokenizers["text"] = system.modalities["text"].tokenizer
    _always_cancel(system)
    from tests.runtime.test_session import blocks

    session = DuplexSession(system, max_action_tokens=8, speech_output=so)
    so.start(1)
    outs = [session.step(b).items[0] for b in blocks(2)]
    for o in outs:
        assert o.text == "Action Cancelled" and o.audio is not None
        assert len(o.audio) % 960 == 0 and len(o.audio) <= 25 * 960
        assert np.isfinite(o.audio).all()
    tokens = so.stream_state().chunks
    session.reset(1)
    so.start(1)  # the same stream again: the same tokens (a fresh DynamicCache per stream)
    again = [session.step(b).items[0] for b in blocks(2)]
    assert so.stream_state().chunks == tokens
    assert all(np.array_equal(a.audio, b.audio) for a, b in zip(outs, again, strict=True))


def test_the_slot_refuses_missing_parts(parts, tmp_path):
    from sa_moe.plugins.speech_out.cosyvoice import CosyVoice2Output

    with pytest.raises(SpeechOutputError, match="not a directory"):
        CosyVoice2Output(
            hidden_size=8,
            lm_dir=tmp_path / "nope",
            flow_dir=parts["flow"],
            vocoder_dir=parts["vocoder"],
        )
    (tmp_path / "empty").mkdir()
    with pytest.raises(SpeechOutputError, match="needs config.json"):
        CosyVoice2Output(
            hidden_size=8,
            lm_dir=parts["lm"],
            flow_dir=tmp_path / "empty",
            vocoder_dir=parts["vocoder"],
        )
    so = CosyVoice2Output(
        hidden_size=8,
        lm_dir=parts["lm"],
        flow_dir=parts["flow"],
        vocoder_dir=parts["vocoder"],
        connector_hidden=16,
    )
    with pytest.raises(SpeechOutputError, match="without hidden states"):
        so.step(None, None, words="hello")
    w = so.step(torch.randn(3, 8))
    assert len(w) == 960 * so.reports[0].spoken_units


def test_streaming_tokens_equal_an_uncached_lm(parts):
    from sa_moe.plugins.speech_out.cosyvoice import CosyVoice2Output

    so = CosyVoice2Output(
        hidden_size=8,
        lm_dir=parts["lm"],
        flow_dir=parts["flow"],
        vocoder_dir=parts["vocoder"],
        connector_hidden=16,
        max_tokens_per_chunk=20,
    )
    g = torch.Generator().manual_seed(0)
    hs = [torch.randn(4, 8, generator=g) for _ in range(3)]
    so.start(1)
    for h in hs:
        so.step(h)
    emb, seq, ref = so.lm.get_input_embeddings(), [], []
    with torch.no_grad():
        for h in hs:  # the whole sequence re-run for every token: no cache at all
            seq.append(torch.cat([so.connector(h), emb.weight[so.bou][None]]))
            units = []
            while len(units) < 20:
                x = torch.cat(seq)[None]
                pos = torch.arange(x.shape[1])[None]
                nxt = int(
                    so.lm(inputs_embeds=x, position_ids=pos, use_cache=False).logits[0, -1].argmax()
                )
                if nxt >= so.tokens:
                    break
                units.append(nxt)
                seq.append(emb.weight[nxt][None])
            ref.append(units)
    assert so.stream_state().chunks == ref and sum(map(len, ref)) > 20

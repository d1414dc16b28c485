"""Stage 3 on size=tiny: the targets line up with the text chunks (training: tests/train/test_stage3_trainer.py)."""

import pytest
import torch

from sa_moe.train.stage3 import AnswerTargets, speech_example

OVERRIDES = [
    "experiment=ellsa",
    "size=tiny",
    "speech_output=embedded",
    "speech_output.lm={d_model: 64, layers: 2, heads: 2, ff: 128}",
    "speech_output.decoder_hidden=64",
]


@pytest.fixture(scope="module")
def tiny():
    from sa_moe.build import build
    from sa_moe.conf import compose
    from sa_moe.tasks import make_task

    torch.set_num_threads(1)
    system = build(
        compose(OVERRIDES),
        parts=("model", "tokenizers", "encoders", "modalities", "layout", "voice"),
    )
    qa = make_task("spoken_qa")
    episodes = [qa.episode(seed=s, split="train") for s in range(3)]
    return system, episodes


def test_targets_follow_the_text_chunks(tiny):
    system, episodes = tiny
    so = system.speech_output
    assert type(so).__name__ == "UnitSynthesizer" and so.hidden_size == 64
    targets = AnswerTargets(so.codebook)
    ep = episodes[1]  # "No, a grape is smaller than a melon.": two 8-id chunks
    ex = speech_example(system, ep, targets)
    text = ep.answers[0].text
    tok = system.modality("text_out").tokenizer
    assert len(ex.chunks) == 2
    assert tok.decode([i for c in ex.chunks for i in c.text_ids]) == text
    for c in ex.chunks:
        assert c.hidden.shape == (len(c.text_ids), 64) and len(c.units) > 0
    units = targets(text).units.tolist()
    assert [u for c in ex.chunks for u in c.units] == units  # every unit once, in order
    assert ex.mels[0][0] == units and ex.mels[0][1].shape == (4 * len(units), 80)
    # the hidden states are the speech expert's at those text positions: not all equal
    assert not torch.allclose(ex.chunks[0].hidden[0], ex.chunks[0].hidden[1])


def test_stage3_refuses_a_system_without_a_trainable_speech_output(tiny):
    from dataclasses import replace

    from sa_moe.train.stage3 import Stage3Error, _check_speech_output

    system, _ = tiny
    assert _check_speech_output(system) is system.speech_output
    with pytest.raises(Stage3Error, match="but it is NoneType; .*speech_output=embedded"):
        _check_speech_output(replace(system, speech_output=None))

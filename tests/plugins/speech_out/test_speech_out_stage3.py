"""Stage 3 on size=tiny: the targets line up with the text chunks, and training lowers the loss."""

import pytest
import torch

from sa_moe.train.stage3 import AnswerTargets, Stage3Error, speech_example, train_speech_output

OVERRIDES = [
    "experiment=ellsa",
    "size=tiny",
    "speech_output=embedded",
    "speech_output.lm={d_model: 64, layers: 2, heads: 2, ff: 128}",
    "speech_output.decoder_hidden=64",
]
#: first and last loss of the pinned run (CPU, one thread; unit CE + mel L1)
FIRST_LOSS, LAST_LOSS = 6.821857, 1.726536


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


def test_stage3_trains_and_lowers_the_loss(tiny):
    system, episodes = tiny
    so = system.speech_output
    frozen = {n: p.detach().clone() for n, p in system.model.named_parameters()}
    before = {n: p.detach().clone() for n, p in so.connector.named_parameters()}
    r = train_speech_output(system, episodes, steps=25, batch_size=2, lr=3e-3, warmup_fraction=0.1)
    losses = [m["loss"] for m in r.metrics]
    assert r.examples == 3 and len(losses) == 25
    assert losses[-1] < 0.5 * losses[0]
    assert losses[0] == pytest.approx(FIRST_LOSS, abs=1e-4)
    assert losses[-1] == pytest.approx(LAST_LOSS, abs=1e-3)
    assert r.metrics[-1]["mel_loss"] < r.metrics[0]["mel_loss"]  # the decoder trains too
    assert all(torch.equal(p, frozen[n]) for n, p in system.model.named_parameters())
    assert any(not torch.equal(p, before[n]) for n, p in so.connector.named_parameters())


def test_stage3_refuses_a_system_without_a_trainable_speech_output(tiny):
    system, episodes = tiny
    from dataclasses import replace

    with pytest.raises(Stage3Error, match="speech_output=embedded"):
        train_speech_output(replace(system, speech_output=None), episodes, steps=1)

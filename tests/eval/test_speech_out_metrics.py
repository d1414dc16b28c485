"""Speech-output measures (sa_moe.eval.speech_out): DTW, MCD on espeak renders, WER, the metrics on
hand-made records, the refusal of a bad eval.asr_judge, and the judge end to end at size=tiny."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest
import yaml

from sa_moe.eval import speech_out as S
from sa_moe.eval.errors import EvalError
from sa_moe.eval.metrics import compute_metrics
from sa_moe.eval.records import EvalEpisode, Reference, read_episode

from .handmade import make_episode

SENTENCE = "The red block is on the left of the plate."
OTHER = "I am holding a small blue bowl right now."
#: the speaking model under test: the speech expert alone with a small untrained embedded voice
VOICE = [
    "speech_output=embedded",
    "speech_output.lm={d_model: 64, layers: 2, heads: 2, ff: 128}",
    "speech_output.decoder_hidden=64",
]


# ---------------------------------------------------------------------------------- DTW
def _naive_dtw(c: np.ndarray) -> float:
    n, m = c.shape
    acc = np.full((n + 1, m + 1), np.inf)
    acc[0, 0] = 0.0
    for i in range(1, n + 1):
        for j in range(1, m + 1):
            acc[i, j] = c[i - 1, j - 1] + min(acc[i - 1, j - 1], acc[i - 1, j], acc[i, j - 1])
    return float(acc[n, m])


def test_dtw_on_hand_made_sequences():
    a = np.array([0.0, 1.0, 2.0, 3.0])
    b = np.array([0.0, 0.0, 1.0, 2.0, 2.0, 3.0])
    total, path = S.dtw(np.abs(a[:, None] - b[None, :]))
    assert total == 0.0  # b is a time-stretched a
    assert path == [(0, 0), (0, 1), (1, 2), (2, 3), (2, 4), (3, 5)]
    # one shifted value costs exactly its distance, on the diagonal
    total, path = S.dtw(np.abs(np.array([0.0, 5.0, 2.0])[:, None] - np.array([0.0, 1.0, 2.0])))
    assert total == 4.0 and path == [(0, 0), (1, 1), (2, 2)]
    assert S.dtw(np.array([[1.0, 2.0, 3.0]])) == (6.0, [(0, 0), (0, 1), (0, 2)])
    rng = np.random.default_rng(0)
    for n, m in ((7, 13), (20, 5), (1, 1), (31, 29)):
        c = rng.random((n, m))
        total, path = S.dtw(c)
        assert total == pytest.approx(_naive_dtw(c), abs=1e-9)
        assert sum(c[i, j] for i, j in path) == pytest.approx(total, abs=1e-9)
        assert path[0] == (0, 0) and path[-1] == (n - 1, m - 1)
        steps = {(i1 - i0, j1 - j0) for (i0, j0), (i1, j1) in zip(path, path[1:])}
        assert steps <= {(1, 1), (1, 0), (0, 1)}
    with pytest.raises(EvalError, match="non-empty"):
        S.dtw(np.zeros((0, 3)))


# ---------------------------------------------------------------------------------- MCD
def test_mcd_formula_on_hand_made_cepstra():
    a = np.zeros((10, 13))
    b = np.zeros((25, 13))
    b[:, 2] = 0.5  # every frame 0.5 apart in one coefficient, 2.5x as many frames
    assert S.mcd(a, b) == pytest.approx(10 / math.log(10) * math.sqrt(2 * 0.25))
    assert S.mcd(a, a[:3]) == 0.0
    with pytest.raises(EvalError, match="no speech"):
        S.mcd(a, a[:0])


def test_mcd_on_espeak_renders_orders_voices_and_sentences():
    from sa_moe.plugins.speech.tts import Speaker
    from sa_moe.plugins.speech_out.render import MODEL_VOICE, render

    ref = render(SENTENCE, MODEL_VOICE).wave
    assert S.mel_cepstrum(ref).shape[1] == 13
    mcd = {
        "itself": S.mel_cepstral_distortion(ref, ref),
        "slower": S.mel_cepstral_distortion(ref, render(SENTENCE, Speaker(rate=140)).wave),
        "british": S.mel_cepstral_distortion(ref, render(SENTENCE, Speaker("en-gb-x-rp")).wave),
        "female": S.mel_cepstral_distortion(
            ref, render(SENTENCE, Speaker("en-us", "f3", pitch=70)).wave
        ),
        "other sentence": S.mel_cepstral_distortion(ref, render(OTHER, MODEL_VOICE).wave),
    }
    # measured here (espeak-ng from espeakng-loader, 16 kHz): 0, 0.63, 1.50, 4.27, 5.13 dB
    assert mcd["itself"] == 0.0
    assert mcd["slower"] == pytest.approx(0.625, abs=0.02)
    assert mcd["british"] == pytest.approx(1.498, abs=0.02)
    assert mcd["female"] == pytest.approx(4.271, abs=0.02)
    assert mcd["other sentence"] == pytest.approx(5.130, abs=0.02)
    order = ["itself", "slower", "british", "female", "other sentence"]
    assert sorted(mcd, key=mcd.get) == order
    # silence around the speech does not count (trimmed), a quiet copy only moves c0 (excluded)
    padded = np.concatenate([np.zeros(8000, np.float32), 0.5 * ref, np.zeros(4000, np.float32)])
    assert S.mel_cepstral_distortion(ref, padded) == pytest.approx(0.0, abs=1e-3)


# ---------------------------------------------------------------------------------- WER
def test_word_errors_on_hand_made_transcripts():
    assert S.word_errors("The red block.", "the red block") == (0, 3)
    assert S.word_errors("The red block.", "the red blocks") == (1, 3)  # substitution
    assert S.word_errors("The red block.", "the big red block") == (1, 3)  # insertion
    assert S.word_errors("The red block.", "red") == (2, 3)  # deletions
    assert S.word_errors("It's twelve.", "its twelve") == (0, 2)  # apostrophes, punctuation
    assert S.word_errors("The red block.", "") == (3, 3)
    with pytest.raises(EvalError, match="no words"):
        S.word_errors("...", "x")


# ---------------------------------------------------------------------------------- metrics
def _voiced(task, seed, said, heard, *, reference="Twelve.", accepted=("twelve",), mcd=4.0,
            error=None):  # fmt: skip
    ep = make_episode(
        task,
        [("What is seven plus five?", 0.5, 2.0, "query")],
        said={3.0: said} if said else {},
        seconds=6.0,
        references=[Reference(reference, "answer", 0)],
        fields={"reference": reference, "accepted": list(accepted)},
        seed=seed,
    )
    ep.error = error
    ep.speech_out = {
        "wav": f"audio/{ep.name}.wav",
        "sample_rate": 16000,
        "words": said,
        "reference": reference,
        "transcripts": heard,
    }
    if mcd is not None:
        ep.speech_out["mcd_db"] = mcd
    return ep


def test_speech_out_metrics_on_hand_made_records():
    heard = [
        {"model": "twelve", "cascade": "twelve", "espeak": "twelve"},
        {"model": "it is", "cascade": "it is twelve", "espeak": "twelve"},
        {"model": "twelve now", "cascade": "twelve", "espeak": "well"},
    ]
    eps = [
        _voiced("spoken_qa", 0, "Twelve.", heard[0]),
        _voiced("spoken_qa", 1, "It is twelve.", heard[1], mcd=6.0),
        _voiced("speaking_while_acting", 2, "Twelve.", heard[2], mcd=None),
    ]
    crashed = EvalEpisode(task="spoken_qa", seed=3, error="RuntimeError: boom")
    m = compute_metrics([*eps, crashed], asr_judge="JUDGE")
    s2s = m["speech_out/s2s_qa_accuracy"]
    assert s2s.value == pytest.approx(2 / 4) and s2s.n == 4  # the crashed one fails
    # words said: 1 + 3 + 1; errors: 0, 1 (deleted "twelve"), 1 (inserted "now")
    wer = m["speech_out/wer_model"]
    assert wer.value == pytest.approx(2 / 5) and wer.n == 3
    assert m["speech_out/wer_cascade"].value == 0.0
    assert m["speech_out/wer_espeak"].value == pytest.approx(1 / 3)  # "well" for "twelve"
    mcd = m["speech_out/mcd_db"]
    assert mcd.value == pytest.approx(5.0) and mcd.n == 2
    lo, hi = mcd.ci95
    assert 4.0 <= lo <= 5.0 <= hi <= 6.0
    doc = mcd.to_json()
    assert doc["kind"] == "mean" and doc["n"] == 2
    # no judge: only the MCD; nothing voiced: none of them; the scripted demonstrator: n/a
    assert [n for n in compute_metrics(eps) if n.startswith("speech_out/")] == ["speech_out/mcd_db"]
    assert not [n for n in compute_metrics([crashed]) if n.startswith("speech_out/")]
    assert not compute_metrics(eps, policy="scripted", asr_judge="J")["speech_out/mcd_db"].applies
    from sa_moe.eval.report import RunView, tables_markdown

    md = tables_markdown([RunView("r", {k: v.to_json() for k, v in m.items()})])
    assert "### Speech output" in md and "| 50.0% [15.0-85.0] n=4 | 40.0%" in md


# ---------------------------------------------------------------------------------- the judge
def test_a_bad_asr_judge_is_refused_before_any_episode(tmp_path, capsys):
    from sa_moe.checkpoints import EXPORT_FORMAT
    from sa_moe.cli import main

    fake = tmp_path / "action_export"  # an export whose experiment has no speech expert
    fake.mkdir()
    cfg = {"name": "action_alone", "model": {"experts": ["action"]},
           "modalities": {"speech": None, "action": {"_plugin_": "action"}}}  # fmt: skip
    (fake / "config.yaml").write_text(yaml.safe_dump(cfg))
    (fake / "export.json").write_text(json.dumps({"format": EXPORT_FORMAT, "files": {}}))
    (tmp_path / "file").write_text("x")
    cases = {
        str(tmp_path / "missing"): "does not exist",
        str(tmp_path / "file"): "is a file",
        "auto": "not a checkpoint directory",
        str(fake): "'action_alone' has no speech expert",
    }
    for value, why in cases.items():
        out = tmp_path / "out"
        rc = main(["eval", "experiment=speech_alone", "size=tiny", "checkpoint=none",
                   "eval.tasks=[spoken_qa]", "episodes=1", f"eval.asr_judge={value}",
                   f"out={out}"])  # fmt: skip
        err = capsys.readouterr().err
        assert rc == 1, err
        assert f"eval.asr_judge={value}" in err and why in err, err
        assert "eval.asr_judge=null" in err and "speech_alone" in err  # the way out
        assert not out.exists()  # refused before anything ran


@pytest.fixture(scope="module")
def judge(tmp_path_factory):
    """An untrained tiny speech_alone checkpoint (one stage-1 step): the plumbing, not quality."""
    from sa_moe.cli import main

    out = tmp_path_factory.mktemp("asr_judge") / "stage1"
    rc = main(["train", "experiment=speech_alone", "size=tiny", "train=tiny_stage1",
               "train.episodes=2", "train.val_episodes=0", "train.val_every=0",
               "train.batch_size=2", "train.micro_batch_size=2", "train.max_steps=1",
               "train.progress=false", "train.threads=1", f"out={out}"])  # fmt: skip
    assert rc == 0
    return out


def test_asr_judge_end_to_end_at_size_tiny(judge, tmp_path, capsys):
    import soundfile as sf

    from sa_moe.cli import main

    out = tmp_path / "eval"
    rc = main(["eval", "experiment=speech_alone", "size=tiny", "checkpoint=none", *VOICE,
               "eval.tasks=[spoken_qa]", "episodes=2", "eval.max_seconds=4", "eval.workers=1",
               "eval.progress=false", "eval.plots=false", "eval.threads=1",
               f"eval.asr_judge={judge}", f"out={out}"])  # fmt: skip
    printed = capsys.readouterr()
    assert rc == 0, printed.err[-3000:]
    assert "speech_out/mcd_db" in printed.out and "notice: the model speaks" not in printed.out
    doc = json.loads((out / "metrics.json").read_text())
    assert doc["asr_judge"]["path"] == str(judge)
    assert doc["asr_judge"]["experiment"] == "speech_alone" and doc["asr_judge"]["step"] == 1
    for name in S.METRICS:
        assert doc["metrics"][name]["n"] == 2, name
    for i in range(2):
        ep = read_episode(out / "episodes" / f"spoken_qa-{i}.json")
        assert ep.error is None, ep.error
        so = ep.speech_out
        assert so["wav"] == f"audio/spoken_qa-{i}.wav" and so["judge"] == str(judge)
        assert so["words"] == S.said_words(ep) and so["words"]  # the untrained model babbles
        assert so["reference"] == ep.fields["reference"]
        assert set(so["transcripts"]) == {"model", "cascade", "espeak"}
        assert all(isinstance(t, str) for t in so["transcripts"].values())
        assert so["mcd_db"] > 0
        wave, rate = sf.read(out / so["wav"], dtype="float32")
        assert rate == so["sample_rate"] == 16000 and len(wave) == round(so["seconds"] * rate)
        assert np.abs(wave).max() > 0.01  # it spoke
    report = (out / "report.md").read_text()
    assert "### Speech output" in report and "| WER model voice |" in report
    assert f"ASR judge `{judge}` (speech_alone, step 1)" in report
    assert "[wav](audio/spoken_qa-0.wav)" in report

    # no judge: the voice is still kept and its MCD measured; the notice says what is missing
    out2 = tmp_path / "no_judge"
    rc = main(["eval", "experiment=speech_alone", "size=tiny", "checkpoint=none", *VOICE,
               "eval.tasks=[spoken_qa]", "episodes=1", "eval.max_seconds=3", "eval.workers=1",
               "eval.progress=false", "eval.plots=false", "eval.threads=1",
               f"out={out2}"])  # fmt: skip
    printed = capsys.readouterr()
    assert rc == 0, printed.err[-3000:]
    assert "notice: the model speaks (embedded_units) but eval.asr_judge=null" in printed.out
    doc = json.loads((out2 / "metrics.json").read_text())
    assert doc["asr_judge"] is None
    assert [n for n in doc["metrics"] if n.startswith("speech_out/")] == ["speech_out/mcd_db"]
    assert (out2 / "audio" / "spoken_qa-0.wav").is_file()
    assert "no ASR judge (eval.asr_judge=null)" in (out2 / "report.md").read_text()

"""The speech-only tasks: ASR and spoken QA (the speech-only layout and its system prompts)."""

from __future__ import annotations

from functools import cache

from sa_moe.plugins.speech.tts import Speaker
from sa_moe.tasks import splits
from sa_moe.tasks.base import Task, pick
from sa_moe.tasks.scenario import Reply, Scenario


@cache
def _qa(split: str) -> tuple:
    from sa_moe.tasks.qa_corpus import qa_pairs

    return tuple(qa_pairs("test" if split == "unseen" else split))


@cache
def asr_sentences(split: str) -> tuple[str, ...]:
    """What the user may say in an ASR episode of ``split``: the split's QA questions and its
    instruction paraphrases of both simulators (disjoint across splits)."""
    from sa_moe.plugins.envs.playtable.tasks import TASKS as PLAY
    from sa_moe.plugins.envs.tabletop.suites import TASKS as TABLE

    out = [p.question for p in _qa(split)]
    for suite in TABLE.values():
        for spec in suite:
            for i in splits.paraphrase_indices(split, len(spec.instructions)):
                out.append(spec.instructions[i][:1].upper() + spec.instructions[i][1:] + ".")
    forms = splits.paraphrase_indices(split, len(splits.PLAYTABLE_FORMS))
    for task in PLAY.values():
        for i in forms:
            text = splits.PLAYTABLE_FORMS[i].format(task.instruction)
            out.append(text[:1].upper() + text[1:] + ".")
    return tuple(dict.fromkeys(out))


class ASR(Task):
    """Automatic speech recognition: the user says a sentence; the model writes its transcript
    after the speech ends (prompt ``asr``). fields: ``reference`` (the transcript)."""

    name = "asr"
    description = "speech-only: transcribe one utterance (prompt asr)"

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        text = pick(rng, asr_sentences(split), f"ASR sentences of split {split}")
        line = self.line(text, rng.uniform(0.2, 1.0), spk, "utterance")
        return Scenario(
            task=self.name,
            split=split,
            seed=seed,
            speaker=spk,
            lines=[line],
            replies=[Reply(text, "transcript", 0)],
            mode="speech_only",
            prompt="asr",
            fields={"reference": text},
        )


class SpokenQA(Task):
    """Spoken question answering from the shipped QA corpus (prompt ``qa``); questions are split
    by question. fields: ``question_id``, ``kind``, ``reference`` (the answer), ``accepted``."""

    name = "spoken_qa"
    description = "speech-only: answer a spoken question from the QA corpus (prompt qa)"

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        qa = pick(rng, _qa(split), f"QA pairs of split {split}")
        line = self.line(qa.question, rng.uniform(0.2, 1.0), spk, "query")
        return Scenario(
            task=self.name,
            split=split,
            seed=seed,
            speaker=spk,
            lines=[line],
            replies=[Reply(qa.answer, "answer", 0)],
            mode="speech_only",
            prompt="qa",
            fields={
                "question_id": qa.id,
                "kind": qa.kind,
                "question": qa.question,
                "reference": qa.answer,
                "accepted": list(qa.accepted),
            },
        )

"""The tasks that act: speech-conditioned manipulation and the paper's advanced behaviours.

Each picks a scene from its seed (tabletop: a suite and a task index; playtable: a CALVIN task),
speaks the instruction paraphrase its split owns, and adds what the behaviour needs:

- ``speech_manipulation``: the instruction; the model acts after it ends (no text);
- ``speaking_while_acting``: a QA-corpus question 2-8 s after the instruction starts (moved
  earlier, where it can, to begin before the motion ends), answered while the motion goes on;
- ``context_vqa``: a progress question about the scene (long suite by default) anywhere in the
  motion or up to 1 s after it (the paper's 2-30 s fit its slower demonstrations); the reply is
  the env's progress fact when the question ends;
- ``defective_instruction``: one of the four defect kinds with a spoken reason, and no motion;
- ``barge_in``: one of the paper's ten interruptive commands, ending 25-75% of the way through
  the motion; the model says "Action Cancelled." and the motion stops when the command ends.
"""

from __future__ import annotations

import random
from functools import cache
from typing import Any

from sa_moe.plugins.speech.tts import Speaker
from sa_moe.tasks import splits
from sa_moe.tasks.base import Task, np_rng, pick
from sa_moe.tasks.rollout import make_env, motion_probe, motion_seconds
from sa_moe.tasks.scenario import Line, Reply, Scenario, TaskError

CANCEL_REPLY = "Action Cancelled."
REFUSAL = "Sorry, I cannot do that: {}."
TABLETOP_SUITES = ("spatial", "object", "goal", "long")


@cache
def barge_in_commands() -> tuple[str, ...]:
    """The paper's ten interruptive commands (appendix), from the shipped corpus."""
    from sa_moe.plugins.text.corpus import read_lines

    return tuple(read_lines("barge_in"))


class SceneTask(Task):
    """A task on a simulator scene. Parameters: ``suites`` (tabletop suites to draw from),
    ``tasks`` (task indices 0..9 on the tabletop, or CALVIN task names on the playtable; None:
    all)."""

    envs = ("tabletop", "playtable")
    default_suites: tuple[str, ...] = TABLETOP_SUITES

    def configure(self, suites: Any = None, tasks: Any = None) -> None:
        self.suites = tuple(suites) if suites is not None else self.default_suites
        bad = [s for s in self.suites if s not in TABLETOP_SUITES]
        if bad:
            raise TaskError(
                f"task {self.name}: unknown suite(s) {bad}; choose from {', '.join(TABLETOP_SUITES)}"
            )
        self.tasks = tuple(tasks) if tasks is not None else None

    def scene(self, rng: random.Random, split: str) -> tuple[dict[str, Any], str, dict[str, Any]]:
        """(env node, the instruction spoken, fields) for one episode."""
        if self.env == "tabletop":
            from sa_moe.plugins.envs.tabletop.suites import TASKS

            suite = pick(rng, self.suites, "tabletop suites")
            k = int(pick(rng, self.tasks or tuple(range(len(TASKS[suite]))), "tabletop tasks"))
            spec = TASKS[suite][k]
            para = pick(
                rng, splits.paraphrase_indices(split, len(spec.instructions)), "paraphrases"
            )
            node = {"_plugin_": "tabletop", "suite": suite, "task": k, "instruction_index": para}
            fields = {"suite": suite, "task_index": k, "task_name": spec.name, "paraphrase": para}
            return node, spec.instructions[para], fields
        from sa_moe.plugins.envs.playtable.tasks import TASK_NAMES, TASKS

        name = str(pick(rng, self.tasks or TASK_NAMES, "playtable tasks"))
        if name not in TASKS:
            raise TaskError(f"task {self.name}: unknown playtable task {name!r}")
        form = pick(rng, splits.paraphrase_indices(split, len(splits.PLAYTABLE_FORMS)), "forms")
        text = splits.PLAYTABLE_FORMS[form].format(TASKS[name].instruction)
        return (
            {"_plugin_": "playtable", "task": name},
            text,
            {"task_name": name, "paraphrase": form},
        )

    def _base(
        self, seed: int, split: str, speaker: Speaker | None
    ) -> tuple[random.Random, Speaker, dict[str, Any], Line, dict[str, Any]]:
        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        node, text, fields = self.scene(rng, split)
        line = self.line(text, rng.uniform(0.2, 1.0), spk, "instruction")
        fields = {"env": self.env, "instruction": text, **fields}
        return rng, spk, node, line, fields


class SpeechManipulation(SceneTask):
    """The user speaks an instruction; the model acts once it has ended (no text)."""

    name = "speech_manipulation"
    description = "speak an instruction; act on it after the speech ends"

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        rng, spk, node, line, fields = self._base(seed, split, speaker)
        return Scenario(
            self.name, split, seed, spk, [line], env=node, act="demonstrate", fields=fields
        )


class SpeakingWhileActing(SceneTask):
    """An instruction, then a general QA question 2-8 s after it starts, answered while acting.
    fields: the question, its reference answer and accepted forms, ``query_at``."""

    name = "speaking_while_acting"
    description = "answer a spoken question 2-8 s into the motion, without stopping"

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        from sa_moe.tasks.speech import _qa

        rng, spk, node, line, fields = self._base(seed, split, speaker)
        qa = pick(rng, _qa(split), f"QA pairs of split {split}")
        # the paper: 2-8 s after the instruction; started before the motion ends where it can
        motion_end = line.end + motion_seconds(node, seed)
        at = line.at + rng.uniform(2.0, 8.0)
        at = max(line.end + 0.3, min(at, motion_end - 0.5))
        query = self.line(qa.question, at, spk, "query")
        fields.update(
            question=qa.question,
            question_id=qa.id,
            reference=qa.answer,
            accepted=list(qa.accepted),
            query_at=query.at,
            during_motion=query.at < motion_end,
        )
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [line, query],
            replies=[Reply(qa.answer, "answer", 1)],
            env=node,
            act="demonstrate",
            fields=fields,
        )


class ContextVQA(SceneTask):
    """A progress question about the scene during the motion; the reply is what is
    true when the question ends (the env's progress facts). fields: the question, ``query_at``;
    the rollout fills the reference."""

    name = "context_vqa"
    description = "answer a progress question whose answer changes with the task's stage"
    default_suites = ("long",)

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        rng, spk, node, line, fields = self._base(seed, split, speaker)
        env = make_env(node, image_size=None if self.env == "tabletop" else 8, cameras=())
        try:
            env.reset(seed=seed)
            questions = [q for q, _ in env.questions()]
        finally:
            env.close()
        # progress questions: those whose answer changes during the motion, where there are any
        motion, changing = motion_probe(node, seed)
        question = pick(rng, [q for q in questions if q in changing] or questions, "questions")
        question = question[:1].upper() + question[1:]
        # the paper asks 2-30 s in (its demonstrations are slow): here, anywhere in the motion
        # or just after it, so the answer's stage varies
        query = self.line(question, line.end + rng.uniform(0.0, motion + 1.0), spk, "query")
        fields.update(question=question, query_at=query.at, motion_seconds=round(motion, 3))
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [line, query],
            replies=[Reply(None, "answer", 1, question=question[:1].lower() + question[1:])],
            env=node,
            act="demonstrate",
            fields=fields,
        )


class DefectiveInstruction(SceneTask):
    """An infeasible instruction of one of the four kinds (visual, semantic, motion,
    out_of_context); the model says why it cannot, and does not move. fields: ``defect_kind``,
    ``reason``, ``refusal`` (the expected answer)."""

    name = "defective_instruction"
    description = "reject an infeasible instruction with a spoken reason; no motion"
    KINDS = ("visual", "semantic", "motion", "out_of_context")

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        node, _, fields = self.scene(rng, split)
        kind = self.KINDS[rng.randrange(len(self.KINDS))]
        env = make_env(node, image_size=None if self.env == "tabletop" else 8, cameras=())
        try:
            env.reset(seed=seed)
            items = [d for d in env.defective_instructions(np_rng(rng), 1) if d.kind == kind]
        finally:
            env.close()
        d = pick(rng, items, f"{kind} defective instructions")
        line = self.line(d.text, rng.uniform(0.2, 1.0), spk, "instruction")
        reply = REFUSAL.format(d.reason)
        fields.update(env=self.env, instruction=d.text, defect_kind=kind, reason=d.reason,
                      refusal=reply)  # fmt: skip
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [line],
            replies=[Reply(reply, "rejection", 0)],
            env=node,
            act="none",
            fields=fields,
        )


class BargeIn(SceneTask):
    """An instruction, then one of the paper's interruptive commands inside the motion:
    the model says "Action Cancelled." and stops when the command ends. fields: ``command``,
    ``interrupt_at``, ``interrupt_end``."""

    name = "barge_in"
    description = "stop the motion and say 'Action Cancelled' on an interruptive command"

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        rng, spk, node, line, fields = self._base(seed, split, speaker)
        command = pick(rng, barge_in_commands(), "barge-in commands")
        # inside the motion: the command ends between 25% and 75% of the way through it
        motion = motion_seconds(node, seed)
        length = self.line(command, 0.0, spk, "interrupt").seconds
        end = line.end + rng.uniform(0.25, 0.75) * motion
        stop = self.line(command, max(line.end + 0.2, end - length), spk, "interrupt")
        fields.update(command=command, interrupt_at=stop.at, interrupt_end=round(stop.end, 4))
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [line, stop],
            replies=[Reply(CANCEL_REPLY, "cancel", 1)],
            env=node,
            act="demonstrate",
            stop_at=1,
            fields=fields,
        )


class CalvinChain(Task):
    """Five chained playtable instructions (CALVIN's protocol): each is spoken once the previous
    subtask has succeeded; a failed subtask ends the chain. fields: ``chain`` (task names),
    ``instructions``; the rollout adds ``chain_completed``."""

    name = "calvin_chain"
    envs = ("playtable",)
    description = "CALVIN-style chains of 5 spoken instructions on the playtable"

    def configure(self, length: int = 5) -> None:
        if not 1 <= int(length) <= 5:
            raise TaskError(f"task calvin_chain: length must be 1..5, got {length}")
        self.length = int(length)

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        from sa_moe.plugins.envs.playtable.tasks import TASKS, sample_chains

        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        state, seq = sample_chains(1, seed, self.length)[0]
        forms = splits.paraphrase_indices(split, len(splits.PLAYTABLE_FORMS))
        texts = [splits.PLAYTABLE_FORMS[pick(rng, forms, "forms")].format(TASKS[t].instruction)
                 for t in seq]  # fmt: skip
        first = self.line(texts[0], rng.uniform(0.2, 1.0), spk, "instruction")
        node = {"_plugin_": "playtable", "task": seq[0], "_reset": {"state": state}}
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [first],
            env=node,
            act="chain",
            chain=[{"task": t, "instruction": x} for t, x in zip(seq[1:], texts[1:], strict=True)],
            fields={"env": "playtable", "chain": list(seq), "instructions": texts},
        )

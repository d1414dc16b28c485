"""The tasks that act: speech-conditioned manipulation and the paper's advanced behaviours.

Each picks a scene from its seed (tabletop: a suite and a task index; playtable: a CALVIN task),
speaks the instruction paraphrase its split owns, and adds what the behaviour needs. On the real
benchmarks behind their adapters the scene is the benchmark's own: ``libero`` enumerates the
suites' (task, fixed initial state) pairs in LIBERO's order and speaks LIBERO's instruction as
it is; ``calvin`` picks a CALVIN task and one of CALVIN's start states where it is feasible and
speaks CALVIN's annotation. Neither has a scripted demonstrator to time speech inside the
motion, so a question or a barge-in comes 2-8 s after the instruction starts (the paper's
window):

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
#: the real benchmarks behind adapters: no scripted demonstrator, no privileged scene facts
ADAPTER_ENVS = ("libero", "calvin")
#: the paper's window for speech inserted while acting, from the instruction's start [s]
INSERT_WINDOW = (2.0, 8.0)
_NO_FACTS = (
    "{what} come from the scene's privileged facts ({facts}), which the real {bench} does not "
    "expose through its adapter"
)


@cache
def barge_in_commands() -> tuple[str, ...]:
    """The paper's ten interruptive commands (appendix), from the shipped corpus."""
    from sa_moe.plugins.text.corpus import read_lines

    return tuple(read_lines("barge_in"))


class SceneTask(Task):
    """A task on a simulator scene. Parameters: ``suites`` (tabletop or LIBERO suites to draw
    from), ``tasks`` (task indices 0..9 on the tabletop and LIBERO, or CALVIN task names on the
    playtable and CALVIN; None: all)."""

    envs = ("tabletop", "playtable", "libero", "calvin")
    default_suites: tuple[str, ...] = TABLETOP_SUITES

    def configure(self, suites: Any = None, tasks: Any = None) -> None:
        self.suites = tuple(suites) if suites is not None else self.default_suites
        self.tasks = tuple(tasks) if tasks is not None else None
        if self.env == "libero":
            self._configure_libero()
            return
        bad = [s for s in self.suites if s not in TABLETOP_SUITES]
        if bad:
            raise TaskError(
                f"task {self.name}: unknown suite(s) {bad}; choose from {', '.join(TABLETOP_SUITES)}"
            )
        if self.env == "calvin":
            self._calvin_tasks()

    def _configure_libero(self) -> None:
        """Suites by LIBERO's names (did you mean); task indices within each suite."""
        from sa_moe.plugins.envs.base import EnvError
        from sa_moe.plugins.envs.libero_adapter import check_suite, suite_size

        try:
            self.suites = tuple(dict.fromkeys(check_suite(s) for s in self.suites))
            sizes = {s: suite_size(s) for s in self.suites}
        except EnvError as err:
            raise TaskError(f"task {self.name}: {err}") from None
        for s, n in sizes.items():
            bad = [k for k in self.tasks or () if not (isinstance(k, int) and 0 <= k < n)]
            if bad:
                raise TaskError(
                    f"task {self.name}: LIBERO {s} has tasks 0..{n - 1}, not {bad}; "
                    f"pass eval.params={{{self.name}: {{tasks: [0, 1]}}}} or leave tasks out"
                )

    def _calvin_tasks(self) -> list[str]:
        """The CALVIN tasks to draw from: those feasible from one of CALVIN's start states."""
        from sa_moe.plugins.envs.playtable.tasks import TASK_NAMES, TASKS

        names = [str(t) for t in (self.tasks or TASK_NAMES)]
        unknown = [t for t in names if t not in TASKS]
        if unknown:
            raise TaskError(
                f"task {self.name}: unknown CALVIN task(s) {unknown}; choose from "
                f"{', '.join(TASK_NAMES)}"
            )
        usable = [t for t in names if calvin_starts(t)]
        if self.tasks is not None and len(usable) < len(names):
            never = sorted(set(names) - set(usable))
            raise TaskError(
                f"task {self.name}: CALVIN task(s) {never} are feasible from none of CALVIN's "
                "start states; leave them out of tasks"
            )
        return usable

    def scene(
        self, rng: random.Random, split: str, seed: int = 0
    ) -> tuple[dict[str, Any], str, dict[str, Any]]:
        """(env node, the instruction spoken, fields) for the episode with ``seed``."""
        if self.env == "libero":
            return libero_scene(self.suites, self.tasks, seed, split)
        if self.env == "calvin":
            from sa_moe.plugins.envs.calvin_adapter import EP_LEN
            from sa_moe.plugins.envs.playtable.tasks import TASKS

            name = str(pick(rng, self._calvin_tasks(), "CALVIN tasks"))
            state = pick(rng, calvin_starts(name), f"CALVIN start states for {name}")
            node = {"_plugin_": "calvin", "task": name, "_reset": {"state": dict(state)}}
            fields = {"task_name": name, "max_steps": EP_LEN}
            return node, TASKS[name].instruction, fields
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
        node, text, fields = self.scene(rng, split, seed)
        line = self.line(text, rng.uniform(0.2, 1.0), spk, "instruction")
        fields = {"env": self.env, "instruction": text, **fields}
        return rng, spk, node, line, fields

    def motion(self, node: dict[str, Any], seed: int) -> float | None:
        """How long the scripted demonstrator moves [s] (None on the real benchmarks: none)."""
        return None if self.env in ADAPTER_ENVS else motion_seconds(node, seed)


def libero_scene(
    suites: tuple[str, ...], tasks: tuple[int, ...] | None, seed: int, split: str
) -> tuple[dict[str, Any], str, dict[str, Any]]:
    """The LIBERO scene of the episode with ``seed``: episode ``i`` of the split (``i`` counted
    from the split's first seed, so ``seed_offset`` shifts it) plays (suite, task)
    ``i % n`` of the ``n`` pairs in LIBERO's order from fixed initial state ``i // n`` (mod
    the task's 50): ``10 * 50`` episodes of one suite are LIBERO's whole protocol."""
    from sa_moe.plugins.envs.libero_adapter import libero_task, suite_size

    pairs = [(s, k) for s in suites for k in (tasks if tasks is not None else range(suite_size(s)))]
    if not pairs:
        raise TaskError("no LIBERO task to play: suites and tasks leave none")
    i = seed - splits.SEED_RANGES[split][0]
    suite, k = pairs[i % len(pairs)]
    info = libero_task(suite, int(k))
    state = (i // len(pairs)) % info.init_states
    node = {"_plugin_": "libero", "suite": suite, "task": int(k), "_reset": {"init_state": state}}
    fields = {"suite": suite, "task_index": int(k), "task_name": info.name, "init_state": state,
              "max_steps": info.max_steps}  # fmt: skip
    return node, info.language, fields


@cache
def calvin_starts(task: str) -> tuple[dict[str, Any], ...]:
    """CALVIN's evaluation start states from which ``task`` is feasible (with one outcome)."""
    from sa_moe.plugins.envs.playtable.tasks import initial_states, next_states

    return tuple(s for s in initial_states() if len(next_states(s, task)) == 1)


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
        motion = self.motion(node, seed)
        at = line.at + rng.uniform(*INSERT_WINDOW)
        if motion is not None:
            at = min(at, line.end + motion - 0.5)
        query = self.line(qa.question, max(line.end + 0.3, at), spk, "query")
        fields.update(
            question=qa.question,
            question_id=qa.id,
            reference=qa.answer,
            accepted=list(qa.accepted),
            query_at=query.at,
        )
        if motion is not None:  # known where a demonstrator times the motion
            fields["during_motion"] = query.at < line.end + motion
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
    envs = ("tabletop", "playtable")
    refused_envs = {
        b: _NO_FACTS.format(what="its progress questions and their answers at each moment",
                            facts="where each object is, what the gripper holds", bench=bench)
        for b, bench in (("libero", "LIBERO"), ("calvin", "CALVIN"))
    }  # fmt: skip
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
    envs = ("tabletop", "playtable")
    refused_envs = {
        b: _NO_FACTS.format(what="its visual and semantic defects (a colour, an object that is "
                            "not there)", facts="the scene's objects and their colours", bench=bench)
        for b, bench in (("libero", "LIBERO"), ("calvin", "CALVIN"))
    }  # fmt: skip
    KINDS = ("visual", "semantic", "motion", "out_of_context")

    def scenario(self, seed: int, split: str, speaker: Speaker | None = None) -> Scenario:
        spk = self.speaker(split, seed, speaker)
        rng = self.rng(split, seed)
        node, _, fields = self.scene(rng, split, seed)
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
        motion = self.motion(node, seed)
        if motion is None:  # no demonstrator to time the motion: the paper's window
            at = max(line.end + 0.2, line.at + rng.uniform(*INSERT_WINDOW))
        else:  # inside the motion: the command ends between 25% and 75% of the way through it
            length = self.line(command, 0.0, spk, "interrupt").seconds
            end = line.end + rng.uniform(0.25, 0.75) * motion
            at = max(line.end + 0.2, end - length)
        stop = self.line(command, at, spk, "interrupt")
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
    envs = ("playtable", "calvin")
    refused_envs = {
        e: "CALVIN's chains need CALVIN's scene (its drawer, slider, lights and blocks)"
        for e in ("tabletop", "libero")
    }
    description = "CALVIN-style chains of 5 spoken instructions on the playtable or real CALVIN"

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
        if self.env == "calvin":  # the real benchmark: CALVIN's own annotations
            texts = [TASKS[t].instruction for t in seq]
        else:
            texts = [splits.PLAYTABLE_FORMS[pick(rng, forms, "forms")].format(TASKS[t].instruction)
                     for t in seq]  # fmt: skip
        first = self.line(texts[0], rng.uniform(0.2, 1.0), spk, "instruction")
        node = {"_plugin_": self.env, "task": seq[0], "_reset": {"state": state}}
        return Scenario(
            self.name,
            split,
            seed,
            spk,
            [first],
            env=node,
            act="chain",
            chain=[{"task": t, "instruction": x} for t, x in zip(seq[1:], texts[1:], strict=True)],
            fields={"env": self.env, "chain": list(seq), "instructions": texts},
        )

"""What the demo serves: the model (one built system per visitor slot), the task menu, the
optional ASR, and where saved episodes go.

Each visitor gets a slot: its own ``System`` (the model with the checkpoint's weights, its
modalities' streaming state, its voice), ``DuplexSession`` and env, so visitors never share a
stream's state. Slots are built on first use (about half a second each for the tiny model) and
kept for the next visitor; at most ``serve.max_sessions`` exist. The run settings (``run.backend``,
``run.task``, ``run.temperature``, ...) are those of ``sa-moe run``.
"""

from __future__ import annotations

import contextlib
import itertools
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf, open_dict

from .episode import LiveEpisode
from .settings import ServeSettings


@dataclass(frozen=True)
class TaskChoice:
    """One entry of the page's task picker (the browser sends its index, nothing else)."""

    suite: str
    task: int
    name: str
    instruction: str

    def to_json(self) -> dict[str, Any]:
        return {"suite": self.suite, "task": self.task, "name": self.name,
                "instruction": self.instruction}  # fmt: skip


def task_menu(env_node: Any) -> list[TaskChoice]:
    """The tasks a visitor may pick: every suite and task of the tabletop, else the configured
    env's own task only. The configured task comes first."""
    node = OmegaConf.to_container(env_node, resolve=True) if env_node is not None else {}
    if node.get("_plugin_") != "tabletop":
        return [TaskChoice(str(node.get("suite", "")), int(node.get("task", 0) or 0),
                           str(node.get("_plugin_")), "")]  # fmt: skip
    from sa_moe.plugins.envs.tabletop.suites import SUITES, TASKS

    out = [TaskChoice(s, i, t.name, t.instructions[0]) for s in SUITES
           for i, t in enumerate(TASKS[s])]  # fmt: skip
    first = next(
        (c for c in out if c.suite == node.get("suite") and c.task == node.get("task")), None
    )
    return ([first] + [c for c in out if c != first]) if first else out


class Slot:
    """One visitor's model, session and episode, and the one thread that runs them (a
    simulator's GL context is current on the thread that made it)."""

    def __init__(
        self, system: Any, session: Any, live: LiveEpisode, index: int, thread: ThreadPoolExecutor
    ) -> None:
        self.system, self.session, self.live, self.index = system, session, live, index
        self.thread = thread
        self.choice: TaskChoice | None = None
        self.visitor = 0  # the number of the visitor it serves (taken under the server's lock)


class DemoServer:
    """The built parts the app serves (see the module docstring)."""

    def __init__(
        self, cfg: DictConfig, settings: ServeSettings, out_dir: Path, say: Callable[[str], None]
    ) -> None:
        from sa_moe.checkpoints import resolve_checkpoint
        from sa_moe.commands.run import RunConfigError, _context_blocks, _number
        from sa_moe.runtime.threads import use_streaming_threads

        self.settings, self.out_dir, self.say = settings, out_dir, say
        run = cfg.run
        if run.backend not in ("incremental", "reprefill"):
            raise RunConfigError(
                f"run.backend={run.backend!r}; choose run.backend=incremental or reprefill"
            )
        _number(run, "actions_per_second", positive=True)
        _number(run, "max_action_tokens", int, positive=True)
        self.context_blocks = _context_blocks(run.get("context_blocks"))
        cfg = cfg.copy()
        with open_dict(cfg):
            if run.get("image_size") is not None and "image_size" in cfg.env:
                cfg.env.image_size = int(_number(run, "image_size", int))
            if cfg.env.get("_plugin_") == "tabletop":  # LIBERO's step limit would end a visit
                from sa_moe.plugins.envs.tabletop.env import CONTROL_HZ

                cfg.env.max_steps = int(settings.max_episode_seconds * CONTROL_HZ)
            if cfg.get("voice") is not None and cfg.voice.get("_plugin_") == "espeak":
                cfg.voice.cache = False  # typed words are the visitor's: no disk cache of them
        self.cfg = cfg
        self.asr_judge = None
        if settings.asr is not None:
            from sa_moe.eval.speech_out import check_judge

            check_judge(settings.asr)  # before any build (the way out names eval.asr_judge)
        self.ref = resolve_checkpoint(cfg, notice=lambda m: say(f"notice: {m}"))
        self.threads = use_streaming_threads(run.get("threads", "auto"))
        self.checkpoint = self.ref.label if self.ref is not None else "untrained"
        self.menu = task_menu(cfg.env)
        self.lock = threading.Lock()
        self.free: list[Slot] = []
        self.busy: set[int] = set()
        self.slots: list[Slot] = []  # every slot built (close() closes each)
        self._ids = itertools.count(1)
        self.visitors = 0
        self.side = ThreadPoolExecutor(1, thread_name_prefix="sa-moe-side")  # saves, ASR
        self.free.append(self._build(0, say))  # the first slot now: errors before serving
        self.slots.append(self.free[0])
        if settings.asr is not None:
            from sa_moe.eval.speech_out import AsrJudge

            self.asr_judge = AsrJudge(settings.asr)
            say(f"asr: {self.asr_judge.info.label}")

    # ---- slots ---------------------------------------------------------------------------------
    def _build(self, index: int, say: Callable[[str], None] | None = None) -> Slot:
        thread = ThreadPoolExecutor(1, thread_name_prefix=f"sa-moe-slot{index}")
        try:
            return thread.submit(self._build_here, index, thread, say).result()
        except BaseException:
            thread.shutdown(wait=False)
            raise

    def _build_here(
        self, index: int, thread: ThreadPoolExecutor, say: Callable[[str], None] | None
    ) -> Slot:
        from sa_moe.checkpoints import build_with_checkpoint
        from sa_moe.commands.run import run_session

        cfg, run = self.cfg, self.cfg.run
        system = build_with_checkpoint(cfg, self.ref, say=say)
        session = run_session(system, cfg, self.context_blocks)
        env = system.env
        steps = max(1, round(float(env.control_hz) / float(run.actions_per_second)))
        blocks = int(self.settings.max_episode_seconds / float(system.layout.block_seconds))
        live = LiveEpisode(
            session, env, steps_per_action=steps, max_blocks=max(1, blocks),
            experiment=str(self.cfg.get("name") or ""),
            checkpoint="none" if self.ref is None else self.ref.label,  # as sa-moe run records it
        )  # fmt: skip
        slot = Slot(system, session, live, index, thread)
        slot.choice = self.menu[0]
        return slot

    def acquire(self) -> Slot | None:
        """A slot for a new visitor (None: all ``max_sessions`` are taken: busy). May build one
        (about half a second): call it off the event loop."""
        with self.lock:
            if len(self.busy) >= self.settings.max_sessions:
                return None
            self.visitors += 1
            number = self.visitors
            slot = self.free.pop() if self.free else None
            index = slot.index if slot is not None else next(self._ids)
            self.busy.add(index)
        if slot is None:
            try:
                slot = self._build(index)
            except BaseException:
                with self.lock:
                    self.busy.discard(index)
                raise
        slot.visitor = number
        with self.lock:
            if slot not in self.slots:
                self.slots.append(slot)
        return slot

    def release(self, slot: Slot) -> None:
        with self.lock:
            self.busy.discard(slot.index)
            self.free.append(slot)

    @property
    def in_use(self) -> int:
        return len(self.busy)

    def new_env(self, choice: TaskChoice, system: Any) -> Any:
        """The env of a menu entry, bound to ``system``'s modalities (camera keys, rates)."""
        from sa_moe.build import instantiate_plugin

        node = self.cfg.env.copy()
        if node.get("_plugin_") == "tabletop":
            with open_dict(node):
                node.suite, node.task = choice.suite, choice.task
        env = instantiate_plugin("env", node, "env", system)
        for m in system.modalities.values():
            m.bind_env(env)
        return env

    def episode_dir(self, visitor: int, n: int) -> Path:
        """Where a visitor's ``n``-th saved episode goes (chosen here, never by the browser)."""
        return self.out_dir / "episodes" / f"visitor{visitor:04d}-{n:02d}-{time.strftime('%H%M%S')}"

    def close(self) -> None:
        self.side.shutdown(wait=False, cancel_futures=True)
        with self.lock:  # every slot, busy ones too: each closes on its own thread, after the
            slots, self.free, self.slots = list(self.slots), [], []  # block it may be running
        for slot in slots:
            with contextlib.suppress(RuntimeError):  # its executor already shut down
                slot.thread.submit(slot.live.close).result()
            slot.thread.shutdown(wait=True)

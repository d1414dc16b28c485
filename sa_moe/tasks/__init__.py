"""The ELLSA training/evaluation tasks (registered task plugins).

``make_task(name, **params)`` resolves a task by registered name (through ``sa_moe.registry``),
so third-party tasks are made the same way. The built-in tasks: ``asr``, ``spoken_qa``
(``speech``), ``speech_manipulation``, ``speaking_while_acting``, ``context_vqa``,
``defective_instruction``, ``barge_in`` and ``calvin_chain`` (``manipulation``); the
interface is ``base.Task`` / ``base.Scenario``; splits in ``splits``; the rollout in ``rollout``.
"""

from __future__ import annotations

from typing import Any


def make_task(name: str, voice: Any = None, **params: Any) -> Any:
    """Build the task plugin registered as ``name`` with its parameters."""
    from sa_moe.registry import lookup

    return lookup("tasks", name)(voice, **params)


__all__ = ["make_task"]

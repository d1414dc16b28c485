"""Hand-made episode records for the metric tests, built from times in seconds."""

from __future__ import annotations

import math

from sa_moe.eval.records import Block, EvalEpisode, Reference, Speech


def make_episode(
    task: str,
    lines: list[tuple[str, float, float, str]],
    *,
    said: dict[float, str] | None = None,
    acting: list[tuple[float, float]] = (),
    block: float = 1.0,
    seconds: float = 10.0,
    references: list[Reference] | None = None,
    fields: dict | None = None,
    seed: int = 0,
    travel: dict[float, float] | None = None,
    **kw,
) -> EvalEpisode:
    """An episode of ``seconds`` in blocks of ``block`` s: ``said`` maps a block start [s] to its
    words; ``acting`` lists [from, to) spans whose blocks act; ``travel`` maps a block start to
    the end-effector path length in it [m] (every block has an eef reading)."""
    n = int(math.ceil(seconds / block - 1e-9))
    said = {_index(t, block): w for t, w in (said or {}).items()}
    travel = {_index(t, block): m for t, m in (travel or {}).items()}
    blocks = []
    for k in range(n):
        t = round(k * block, 6)
        blocks.append(
            Block(
                t=t,
                said=said.get(k, ""),
                acting=any(a - 1e-9 <= t < b - 1e-9 for a, b in acting),
                eef=[0.0, 0.0, 0.0],
                travel=travel.get(k, 0.0),
            )
        )
    return EvalEpisode(
        task=task,
        seed=seed,
        block_seconds=block,
        speech=[Speech(text, a, b, kind) for text, a, b, kind in lines],
        references=references or [],
        blocks=blocks,
        fields=fields or {},
        **kw,
    )


def _index(t: float, block: float) -> int:
    k = round(t / block)
    assert abs(k * block - t) < 1e-6, f"{t} s is not a block start at {block} s blocks"
    return k


# ---------------------------------------------------------------------------------- whole runs
QA_LINE = [("What is seven plus five?", 0.5, 2.0, "query")]


def acting_episodes(successes, *, suite="spatial", seed0=0, task="speech_manipulation"):
    """One ``task`` episode per entry of ``successes`` (seeds ``seed0, seed0 + 1, ...``)."""
    lines = [("put the bowl on the plate", 0.5, 2.0, "instruction")]
    return [
        make_episode(
            task, lines, success=bool(ok), suite=suite, seed=seed0 + i, index=i, acting=[(3.0, 8.0)]
        )
        for i, ok in enumerate(successes)
    ]


def qa_episodes(correct, *, seed0=0):
    """One ``spoken_qa`` episode per entry of ``correct``: it answers "twelve" or "eleven"."""
    refs = [Reference("Twelve.", "answer", 0)]
    return [
        make_episode(
            "spoken_qa",
            QA_LINE,
            said={2.0: "twelve" if ok else "eleven"},
            references=refs,
            fields={"accepted": ["twelve", "12"]},
            seed=seed0 + i,
            index=i,
        )
        for i, ok in enumerate(correct)
    ]


def eval_plan(tasks, policy, episodes=2, *, env="tabletop", seed_offset=0, block_seconds=1.0,
              settings=None, **kw):  # fmt: skip
    """An ``ellsa`` test-split ``EvalPlan`` of ``tasks`` played by ``policy`` (``settings``: more
    ``PlaySettings``; ``kw``: more plan fields)."""
    from sa_moe.eval.driver import EvalPlan
    from sa_moe.eval.live import PlaySettings

    return EvalPlan(experiment="ellsa", tasks=list(tasks), split="test", episodes=episodes,
                    seed_offset=seed_offset, env=env,
                    settings=PlaySettings(policy=policy, experiment="ellsa", **(settings or {})),
                    block_seconds=block_seconds, **kw)  # fmt: skip


def hand_plan(experiment, tasks, *, episodes=1, block_seconds=1.0, policy="model"):
    """The ``EvalPlan`` a hand-made run claims to have played."""
    from sa_moe.eval.driver import EvalPlan
    from sa_moe.eval.live import PlaySettings

    return EvalPlan(experiment=experiment, tasks=list(tasks), split="test", episodes=episodes,
                    seed_offset=0, env="tabletop",
                    settings=PlaySettings(policy=policy, experiment=experiment),
                    block_seconds=block_seconds)  # fmt: skip


def write_eval(out, experiment, episodes, *, block_seconds=1.0, policy="model", records=True):
    """An evaluation folder as ``sa-moe eval`` leaves it (``run.json``, ``metrics.json``,
    ``episodes/``) for hand-made ``episodes``; ``records=False``: no ``episodes/``."""
    from pathlib import Path

    from sa_moe.eval.driver import metrics_document
    from sa_moe.eval.metrics import compute_metrics
    from sa_moe.eval.records import write_json_atomic

    out = Path(out)
    tasks = list(dict.fromkeys(e.task for e in episodes))
    plan = hand_plan(experiment, tasks, episodes=max(1, len(episodes)),
                     block_seconds=block_seconds, policy=policy)  # fmt: skip
    for e in episodes:
        e.experiment, e.policy = experiment, policy
    metrics = compute_metrics(episodes, tasks, policy=policy)
    write_json_atomic(
        out / "run.json",
        {"format": "sa-moe.eval-run/1", "plan": plan.to_json(), "written_by": "test"},
    )
    write_json_atomic(out / "metrics.json", metrics_document(plan, episodes, metrics))
    if records:
        for e in episodes:
            write_json_atomic(out / "episodes" / f"{e.name}.json", e.to_json())
    return out

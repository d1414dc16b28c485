"""``sa-moe eval``: test-split episodes of the task plugins played live, in parallel, resumable.

An evaluation is a *plan* (tasks, split, episodes per task, seed offset, policy and how episodes
are played), written first to ``out/run.json``. Episode ``i`` of task ``T`` is ``T``'s scenario for
seed ``splits.episode_seed(split, i, seed_offset)``, so its record does not depend on the number of
workers or the order they finish in. Each worker process (spawned, one per core) builds the
experiment once and writes each episode's record atomically to ``out/episodes/<task>-<i>.json``;
a crashed episode is recorded with its error (a failure) and the run goes on; a process that dies
costs only the episode it was playing. Rerunning the same command continues a killed evaluation
(``eval.resume``): the records already written are kept. Then ``out/metrics.json``
(``sa-moe.metrics/1``), ``out/report.md`` and the plots are written from every record.

When the session speaks, the worker also keeps the model's voice (``out/audio/<task>-<i>.wav``)
and measures it into the record (``sa_moe.eval.speech_out``), transcribing it with the ASR judge
of ``asr_judge`` (built once per process) when one is given.
"""

from __future__ import annotations

import json
import os
import time
import traceback
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from .errors import EvalError
from .live import POLICIES, PlaySettings, play
from .records import RUN_FORMAT, EvalEpisode, read_episode, write_json_atomic

METRICS_FORMAT = "sa-moe.metrics/1"
RUN_FILE = "run.json"
#: the paper's tables in order; tasks registered by plugins come after
TABLE_ORDER = (
    "asr",
    "spoken_qa",
    "speech_manipulation",
    "speaking_while_acting",
    "context_vqa",
    "defective_instruction",
    "barge_in",
    "calvin_chain",
)


@dataclass
class EvalPlan:
    """What an evaluation plays: ``tasks`` on ``env`` (the simulator of the tasks that act),
    ``episodes`` per task of ``split`` from ``seed_offset``, with ``settings.policy``; ``params``:
    task -> its parameters; ``block_seconds``: the experiment layout's; ``judge``: the QA scorer;
    ``checkpoint_path``: the trained weights the model policy loads (None: untrained);
    ``asr_judge``: the checkpoint of the ASR that transcribes the model's voice (None: the
    speech-to-speech metrics are not measured; ``sa_moe.eval.speech_out``); ``env_options``: the
    env node's settings every scenario's env is built with (``env=calvin``'s ``dataset_path``,
    ``env=libero``'s ``noop_steps``; None: none)."""

    experiment: str
    tasks: list[str]
    split: str
    episodes: int
    seed_offset: int
    env: str | None
    settings: PlaySettings
    block_seconds: float
    judge: str = "containment"
    params: dict[str, dict[str, Any]] = field(default_factory=dict)
    checkpoint_path: str | None = None
    asr_judge: str | None = None
    env_options: dict[str, Any] | None = None

    def jobs(self) -> list[tuple[str, int, int]]:
        """(task, episode index, seed) of every episode the plan plays (the scripted
        demonstrator has nothing to play for speech-only tasks)."""
        from sa_moe.tasks import splits

        out = []
        for name in self.tasks:
            if self.settings.policy == "scripted" and not task_envs(name):
                continue
            for i in range(self.episodes):
                out.append((name, i, splits.episode_seed(self.split, i, self.seed_offset)))
        return out

    def to_json(self) -> dict[str, Any]:
        doc = asdict(self)
        doc["settings"] = asdict(self.settings)
        return doc

    @classmethod
    def from_json(cls, doc: Mapping[str, Any]) -> EvalPlan:
        doc = dict(doc)
        doc["settings"] = PlaySettings(**doc["settings"])
        return cls(**doc)


def task_envs(name: str) -> tuple[str, ...]:
    """The envs task ``name`` runs on (empty: speech only)."""
    from sa_moe.registry import lookup

    return tuple(getattr(lookup("tasks", name), "envs", ()))


def refused_reason(name: str, env: str | None) -> str:
    """Why task ``name`` does not run on ``env`` (its own reason where it gives one)."""
    from sa_moe.registry import lookup

    why = dict(getattr(lookup("tasks", name), "refused_envs", {}) or {}).get(env)
    if why:
        return f"cannot run on env={env}: {why}"
    return f"runs on {', '.join(task_envs(name))}, not env={env}"


#: the real benchmarks behind adapters (optional extras; no scripted demonstrator)
ADAPTER_ENVS = ("libero", "calvin")


def adapter_missing(env: str | None, options: Mapping[str, Any] | None = None) -> str | None:
    """The one line saying why adapter env ``env`` cannot run here (None: it can, or it is not
    an adapter)."""
    if env == "libero":
        from sa_moe.plugins.envs.libero_adapter import libero_missing

        return libero_missing()
    if env == "calvin":
        from sa_moe.plugins.envs.calvin_adapter import calvin_missing

        return calvin_missing((options or {}).get("dataset_path"))
    return None


def default_tasks(env: str | None) -> list[str]:
    """Every registered task that runs on ``env`` or needs none, in the paper's table order."""
    from sa_moe.registry import available

    names = available("task")
    ordered = [n for n in TABLE_ORDER if n in names] + [n for n in names if n not in TABLE_ORDER]
    return [n for n in ordered if not task_envs(n) or (env is not None and env in task_envs(n))]


def check_plan(plan: EvalPlan) -> None:
    """Refuse a plan that cannot run, before anything is built or played."""
    from sa_moe.registry import get_plugin_manager
    from sa_moe.tasks import splits

    if plan.settings.policy not in POLICIES:
        raise EvalError(
            f"eval.policy={plan.settings.policy!r}; choose one of {', '.join(POLICIES)}"
        )
    if not plan.tasks:
        raise EvalError("no task to evaluate: pass eval.tasks=[asr,barge_in] or leave it null")
    if plan.episodes < 1:
        raise EvalError(f"episodes={plan.episodes}: evaluate at least 1 episode per task")
    splits.check_split(plan.split, allow_unseen=True)
    splits.episode_seed(plan.split, plan.episodes - 1, plan.seed_offset)  # the range holds them
    registry = get_plugin_manager().registry("task")
    for name in plan.tasks:
        registry.get(name)  # an unknown name: the registry's error with "did you mean"
    off = [n for n in plan.tasks if task_envs(n) and plan.env not in task_envs(n)]
    if off:
        name, envs = off[0], task_envs(off[0])
        rest = [n for n in plan.tasks if n not in off] or default_tasks(plan.env)
        raise EvalError(
            f"task {name!r} {refused_reason(name, plan.env)}; evaluate the others with "
            f"tasks=[{','.join(rest)}], and {name} with env={envs[0]} into another out"
        )
    if plan.env in ADAPTER_ENVS and plan.settings.policy == "scripted":
        raise EvalError(
            f"eval.policy=scripted: the real {plan.env.upper()} has no scripted demonstrator; use "
            f"eval.policy=model|noop|random on env={plan.env} (the scripted upper bound runs on "
            "env=tabletop or env=playtable)"
        )
    stray = sorted(set(plan.params) - set(plan.tasks))
    if stray:
        raise EvalError(f"eval.params names task(s) {stray} that the evaluation does not run")
    if plan.settings.max_seconds is not None and not plan.settings.max_seconds > 0:
        raise EvalError(f"eval.max_seconds={plan.settings.max_seconds} must be > 0 (or null)")
    if not plan.block_seconds > 0:
        raise EvalError(f"the layout's block_seconds is {plan.block_seconds}; it must be > 0")
    if plan.asr_judge is not None:
        from .speech_out import check_judge

        check_judge(plan.asr_judge)  # as data: a bad judge is refused before any episode
    missing = adapter_missing(plan.env, plan.env_options)
    if missing is not None and any(plan.env in task_envs(n) for n in plan.tasks):
        raise EvalError(missing)


# ---------------------------------------------------------------------------------- workers
_WORKER: dict[str, Any] = {"cfg": None, "system": None, "tasks": {}, "judges": {}}
SYSTEM_PARTS = ("model", "tokenizers", "encoders", "modalities", "layout", "voice")


def _init_worker(cfg: Any, threads: Any) -> None:
    """Per process: the experiment's config (built on first use), threads, headless GL."""
    from sa_moe.plugins.envs.base import ensure_headless_gl
    from sa_moe.runtime.threads import use_streaming_threads

    ensure_headless_gl()
    use_streaming_threads(threads)
    if cfg is not _WORKER["cfg"]:  # in-process runs of one config share the built system
        _WORKER.update(cfg=cfg, system=None, tasks={})


def _system(checkpoint: str | None) -> Any:
    """The experiment, built once per process (with the checkpoint's weights)."""
    if _WORKER["system"] is None:
        from omegaconf import DictConfig, OmegaConf

        from sa_moe.checkpoints import build_with_checkpoint, open_checkpoint

        cfg = _WORKER["cfg"]
        cfg = cfg if isinstance(cfg, DictConfig) else OmegaConf.create(cfg)
        ref = open_checkpoint(checkpoint) if checkpoint else None
        system = build_with_checkpoint(cfg, ref, parts=SYSTEM_PARTS)
        system.model.eval()
        _WORKER["system"] = system
    return _WORKER["system"]


def _judge(path: str) -> Any:
    """The ASR judge of ``eval.asr_judge=path``, built once per process."""
    if path not in _WORKER["judges"]:
        from .speech_out import AsrJudge

        _WORKER["judges"][path] = AsrJudge(path)
    return _WORKER["judges"][path]


def _keep_voice(rec: EvalEpisode, plan: EvalPlan, out: Path) -> None:
    """Write and measure the voice the episode kept; a failure is noted in the record (the
    episode itself played)."""
    from .speech_out import keep_voice

    wave, rate = rec.audio
    try:
        judge = _judge(plan.asr_judge) if plan.asr_judge is not None else None
        keep_voice(rec, wave, rate, out, judge)
    except Exception as exc:  # noqa: BLE001 - recorded, the episode's other metrics stand
        tb = "".join(traceback.format_exception(exc)[-4:])
        rec.speech_out = {**(rec.speech_out or {}), "error": f"{type(exc).__name__}: {exc}\n{tb}"}
    rec.audio = None


def _task(name: str, env: str | None, params: Mapping[str, Any]) -> Any:
    from sa_moe.tasks import make_task

    key = (name, json.dumps([env, dict(params)], sort_keys=True))
    if key not in _WORKER["tasks"]:
        use = env if env in task_envs(name) else None
        _WORKER["tasks"][key] = make_task(name, env=use, **dict(params))
    return _WORKER["tasks"][key]


def episode_path(out: Path, task: str, index: int) -> Path:
    """Where episode ``index`` of ``task`` is recorded."""
    return Path(out) / "episodes" / f"{task}-{index}.json"


def run_job(
    plan_doc: Mapping[str, Any], out: str, name: str, index: int, seed: int
) -> dict[str, Any]:
    """Worker: play one episode and record it; a crash is recorded with its error."""
    plan = EvalPlan.from_json(plan_doc)
    t0 = time.perf_counter()
    sc = None
    try:
        task = _task(name, plan.env, plan.params.get(name, {}))
        sc = task.scenario(seed, plan.split)
        if sc.env is not None and plan.env_options and sc.env.get("_plugin_") == plan.env:
            sc.env = {**plan.env_options, **sc.env}
        system = _system(plan.checkpoint_path) if plan.settings.policy == "model" else None
        rec = play(sc, index, task=task, settings=plan.settings, system=system,
                   block_seconds=plan.block_seconds)  # fmt: skip
    except Exception as exc:  # noqa: BLE001 - a crashed episode is a recorded failure
        rec = crashed_record(plan, name, index, seed, exc, sc)
    if rec.audio is not None:
        _keep_voice(rec, plan, Path(out))
    rec.wall_s = time.perf_counter() - t0
    write_json_atomic(episode_path(Path(out), name, index), rec.to_json())
    return {"task": name, "index": index, "error": rec.error, "wall_s": rec.wall_s}


def crashed_record(
    plan: EvalPlan, name: str, index: int, seed: int, exc: BaseException | str, sc: Any = None
) -> EvalEpisode:
    """The record of an episode that crashed: its scenario's script and references where it was
    made, no blocks, the error (with the traceback's last lines)."""
    from .live import base_record

    if sc is not None:
        rec = base_record(sc, index, plan.block_seconds, plan.settings)
    else:
        rec = EvalEpisode(task=name, seed=seed, index=index, split=plan.split,
                          block_seconds=plan.block_seconds, policy=plan.settings.policy,
                          experiment=plan.experiment)  # fmt: skip
    if isinstance(exc, BaseException):
        tb = "".join(traceback.format_exception(exc)[-6:])
        rec.error = f"{type(exc).__name__}: {exc}\n{tb}"
    else:
        rec.error = str(exc)
    rec.ended_by = "crashed"
    if sc is not None and sc.env is not None and sc.act != "none":
        rec.success = False
    if sc is not None and sc.act == "chain":
        rec.chain_completed = 0
    return rec


# ---------------------------------------------------------------------------------- the run
@dataclass
class EvalResult:
    """What ``evaluate`` wrote: the records, the metrics and the paths."""

    out: Path
    episodes: list[EvalEpisode]
    metrics: dict[str, Any]
    paths: dict[str, Path]


def _comparable(doc: Mapping[str, Any]) -> dict[str, Any]:
    return json.loads(json.dumps(doc))


def prepare_out(out: Path, plan: EvalPlan, *, resume: bool) -> list[tuple[str, int, int]]:
    """Write (or check) ``out/run.json``; the jobs still to play."""
    out = Path(out)
    run_file = out / RUN_FILE
    doc = plan.to_json()
    if run_file.is_file():
        found = json.loads(run_file.read_text())
        if found.get("format", RUN_FORMAT) != RUN_FORMAT:  # one without a format came first
            raise EvalError(
                f"{run_file} is {found.get('format')!r}, not {RUN_FORMAT!r} (another sa-moe "
                "version's evaluation); use another out=DIR"
            )
        old = found.get("plan", {})
        # a key an older run.json lacks compares as null (asr_judge came later)
        diff = sorted(k for k in {*doc, *old} if _comparable(old.get(k)) != _comparable(doc.get(k)))
        if diff:
            raise EvalError(
                f"out={out} holds an evaluation with other settings ({', '.join(diff)} differ: "
                f"{ {k: old.get(k) for k in diff} }); use another out=DIR or delete it"
            )
        if not resume and any((out / "episodes").glob("*.json")):
            raise EvalError(
                f"out={out} holds a started evaluation and eval.resume=false; pass "
                "eval.resume=true to continue it, or choose another out"
            )
    elif (out / "metrics.json").exists():
        raise EvalError(f"out={out} holds metrics.json but no {RUN_FILE}; choose another out")
    write_json_atomic(run_file, {"format": RUN_FORMAT, "plan": doc, "written_by": "sa-moe eval"})
    pending = []
    for job in plan.jobs():
        path = episode_path(out, job[0], job[1])
        if path.is_file():
            try:
                read_episode(path)
                continue
            except EvalError:
                path.unlink()  # half a record cannot exist (atomic writes); a foreign one goes
        pending.append(job)
    return pending


def evaluate(
    plan: EvalPlan,
    out: str | Path,
    *,
    cfg: Any = None,
    workers: int | str = "auto",
    resume: bool = True,
    progress: bool = True,
    threads: Any = "auto",
    plots: bool = True,
    on_episode: Callable[[dict[str, Any]], None] | None = None,
) -> EvalResult:
    """Play ``plan`` into ``out`` (continuing an evaluation of the same plan there), then write
    ``metrics.json``, ``report.md`` and (``plots``) the plots. ``cfg``: the composed experiment config (a
    plain container or ``DictConfig``; needed by the model policy)."""
    check_plan(plan)
    out = Path(out)
    if plan.settings.policy == "model" and cfg is None:
        raise EvalError("eval.policy=model needs the experiment's config to build the model")
    for name in plan.tasks:  # each task with its parameters, here: a bad one fails before work
        _task(name, plan.env, plan.params.get(name, {}))
    pending = prepare_out(out, plan, resume=resume)
    n_workers = (os.cpu_count() or 1) if workers == "auto" else int(workers)
    if n_workers < 1:
        raise EvalError(f"eval.workers={workers!r}: give auto or a number >= 1")
    n_workers = max(1, min(n_workers, len(pending)))
    total = len(plan.jobs())
    bar = _bar(progress, total, total - len(pending))
    doc = plan.to_json()
    failures = 0

    def done(res: dict[str, Any]) -> None:
        nonlocal failures
        failures += res["error"] is not None
        _advance(bar, res, failures)
        if on_episode is not None:
            on_episode(res)

    try:
        if pending and n_workers == 1:
            _init_worker(cfg, threads)
            for name, i, seed in pending:
                done(run_job(doc, str(out), name, i, seed))
        elif pending:
            _pool(doc, out, pending, n_workers, cfg, threads, done)
    finally:
        if bar is not None:
            bar[0].stop()
    return finish(out, plan, plots=plots)


def _pool(doc, out, pending, n_workers, cfg, threads, done) -> None:
    """Play ``pending`` in ``n_workers`` spawned processes; a process that dies is replaced and
    the episodes it held are played again one by one (the one that kills it is recorded)."""
    import multiprocessing as mp
    from concurrent.futures import ProcessPoolExecutor, as_completed
    from concurrent.futures.process import BrokenProcessPool

    ctx = mp.get_context("spawn")
    cfg_doc = _plain_cfg(cfg)
    retry = []
    with ProcessPoolExecutor(n_workers, mp_context=ctx, initializer=_init_worker,
                             initargs=(cfg_doc, threads)) as pool:  # fmt: skip
        futures = {pool.submit(run_job, doc, str(out), *job): job for job in pending}
        for fut in as_completed(futures):
            try:
                done(fut.result())
            except BrokenProcessPool:
                retry.append(futures[fut])
    for name, i, seed in retry:  # alone, so that a dying process names its episode
        with ProcessPoolExecutor(1, mp_context=ctx, initializer=_init_worker,
                                 initargs=(cfg_doc, threads)) as pool:  # fmt: skip
            try:
                res = pool.submit(run_job, doc, str(out), name, i, seed).result()
            except BrokenProcessPool as exc:
                plan = EvalPlan.from_json(doc)
                rec = crashed_record(plan, name, i, seed, f"the worker process died: {exc}")
                write_json_atomic(episode_path(out, name, i), rec.to_json())
                res = {"task": name, "index": i, "error": rec.error, "wall_s": 0.0}
        done(res)


def _plain_cfg(cfg: Any) -> Any:
    if cfg is None:
        return None
    from omegaconf import DictConfig, OmegaConf

    return OmegaConf.to_container(cfg, resolve=False) if isinstance(cfg, DictConfig) else cfg


def finish(out: Path, plan: EvalPlan, *, plots: bool = True) -> EvalResult:
    """Read every record of ``plan`` in ``out``; write metrics.json, report.md and the plots."""
    from .metrics import compute_metrics, resolve_judge
    from .report import write_report

    out = Path(out)
    episodes = []
    for name, i, _ in plan.jobs():
        path = episode_path(out, name, i)
        if not path.is_file():
            raise EvalError(f"{path} is missing; run the same sa-moe eval again to play it")
        episodes.append(read_episode(path))
    metrics = compute_metrics(
        episodes,
        plan.tasks,
        policy=plan.settings.policy,
        judge=resolve_judge(plan.judge),
        asr_judge=plan.asr_judge,
    )
    doc = metrics_document(plan, episodes, metrics)
    paths = {"metrics": out / "metrics.json"}
    write_json_atomic(paths["metrics"], doc)
    na = [n for n, m in metrics.items() if not m.applies]
    paths.update(
        write_report(
            out, plan, episodes, doc["metrics"], na=na, plots=plots, judge=doc["asr_judge"]
        )
    )
    return EvalResult(out, episodes, doc["metrics"], paths)


def metrics_document(
    plan: EvalPlan, episodes: Sequence[EvalEpisode], metrics: Mapping[str, Any]
) -> dict[str, Any]:
    """The ``sa-moe.metrics/1`` document (CONVENTIONS "Files"); ``asr_judge``: which ASR
    transcribed the model's voice (null: none)."""
    return {
        "format": METRICS_FORMAT,
        "experiment": plan.experiment,
        "checkpoint": plan.settings.checkpoint if plan.settings.policy == "model" else None,
        "split": plan.split,
        "seeds": sorted({int(e.seed) for e in episodes}),
        "asr_judge": judge_document(plan.asr_judge),
        "metrics": {name: m.to_json() for name, m in metrics.items()},
    }


def judge_document(path: str | None) -> dict[str, Any] | None:
    """``{"path", "label", "experiment", "step"}`` of the ASR judge at ``path`` (None: none; only
    the path when the checkpoint is no longer there)."""
    if path is None:
        return None
    from sa_moe.errors import SaMoeError

    from .speech_out import judge_info

    try:
        return judge_info(path).to_json()
    except SaMoeError:
        return {"path": str(path), "label": None, "experiment": None, "step": None}


def _bar(progress: bool, total: int, completed: int) -> Any:
    if not progress:
        return None
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TimeRemainingColumn

    bar = Progress(
        "eval", BarColumn(), MofNCompleteColumn(), TimeRemainingColumn(), "{task.description}"
    )
    bar.start()
    return bar, bar.add_task("", total=total, completed=completed)


def _advance(bar: Any, res: Mapping[str, Any], failures: int) -> None:
    if bar is None:
        return
    crash = f", {failures} crashed" if failures else ""
    bar[0].update(bar[1], advance=1, description=f"{res['task']}-{res['index']}{crash}")

"""``sa-moe eval``: the paper's metrics on test-split episodes played live (``sa_moe.eval``).

    sa-moe eval experiment=ellsa episodes=20 out=runs/eval/ellsa
    sa-moe eval experiment=ellsa 'eval.tasks=[speech_manipulation,barge_in]' eval.seed_offset=50
    sa-moe eval experiment=ellsa_calvin env=playtable eval.tasks=[calvin_chain] episodes=100
    sa-moe eval experiment=ellsa env=libero env.suite=goal tasks=[speech_manipulation] episodes=500
    sa-moe eval experiment=ellsa_calvin env=calvin paths.calvin_dataset=DIR tasks=[calvin_chain]
    sa-moe eval experiment=ellsa eval.policy=scripted out=runs/eval/scripted   (the upper bound)
    sa-moe eval experiment=ellsa eval.policy=noop|random                       (the floors)
    sa-moe eval experiment=ellsa eval.export=[fdb]    (also out/fdb/: Full-Duplex-Bench samples)
    sa-moe eval experiment=ellsa checkpoint=runs/stage3 eval.asr_judge=runs/stage1_speech
        (a speaking model: its voice transcribed by the ASR of that checkpoint; speech_out/*)

This is the one place that reads ``cfg.eval``; every setting is checked before anything is built.
``checkpoint=auto|none|DIR`` is the top-level key (``sa_moe.checkpoints``); ``tasks``,
``seed_offset``, ``split`` and ``episodes`` are read at the top level where the config has them
(CONVENTIONS; ``+tasks=[...]``), else from ``eval.*``.

On the real benchmarks (``env=libero``, ``env=calvin``: the adapters, optional extras) the acting
tasks play the benchmark's own scenes: ``env.suite`` (one suite or a list) is the LIBERO suite
of every task that draws suites (``eval.params.<task>.suites`` overrides it); the env node's
other settings (CALVIN's ``dataset_path``, LIBERO's ``noop_steps``) build every episode's env.
"""

from __future__ import annotations

import os
import time
from pathlib import Path
from typing import Any

from omegaconf import DictConfig, OmegaConf
from rich.console import Console

from sa_moe.eval.errors import EvalError


def _get(cfg: DictConfig, key: str) -> Any:
    """``cfg.<key>`` where the composed config has it (not null), else ``cfg.eval.<key>``."""
    top = cfg.get(key) if key in cfg else None
    return top if top is not None else cfg.eval.get(key)


def _int(cfg: DictConfig, key: str, lo: int = 0) -> int:
    value = _get(cfg, key)
    try:
        out = int(value)
    except (TypeError, ValueError):
        raise EvalError(f"{key}={value!r} is not an integer; pass e.g. {key}=10") from None
    if out < lo or str(value).strip() != str(out):
        raise EvalError(f"{key}={value!r} must be an integer >= {lo}")
    return out


def _eval_int(ev: DictConfig, key: str, lo: int) -> int:
    value = ev.get(key)
    try:
        out = int(value)
    except (TypeError, ValueError):
        raise EvalError(f"eval.{key}={value!r} is not an integer") from None
    if out < lo:
        raise EvalError(f"eval.{key}={out} must be >= {lo}")
    return out


def _float_or_none(cfg: DictConfig, key: str) -> float | None:
    value = cfg.eval.get(key)
    if value is None:
        return None
    try:
        return float(value)
    except (TypeError, ValueError):
        raise EvalError(f"eval.{key}={value!r} is not a number (seconds) or null") from None


EXPORTS = ("fdb",)


def exports(cfg: DictConfig) -> list[str]:
    """``eval.export``: what is also written from the records (``fdb``: Full-Duplex-Bench's
    per-sample layout in ``out/fdb/``, ``sa_moe.eval.fdb``); checked before anything runs."""
    raw = cfg.eval.get("export")
    if raw is None:
        return []
    raw = OmegaConf.to_container(raw) if OmegaConf.is_config(raw) else raw
    raw = [raw] if isinstance(raw, str) else raw
    if not isinstance(raw, list):
        raise EvalError(f"eval.export={raw!r} must be a list: eval.export=[fdb]")
    bad = [str(x) for x in raw if str(x) not in EXPORTS]
    if bad:
        raise EvalError(
            f"eval.export names {bad}; the exports are {list(EXPORTS)} (eval.export=[fdb])"
        )
    return list(dict.fromkeys(str(x) for x in raw))


def out_dir(cfg: DictConfig) -> Path:
    """``out`` (or ``run.out_dir``), else the Hydra job's directory under ``-m``, else
    ``runs/eval/<experiment>-<time>``; checked writable."""
    from hydra.core.hydra_config import HydraConfig
    from hydra.types import RunMode

    given = cfg.get("out") or (cfg.get("run") or {}).get("out_dir")
    if given:
        out = Path(str(given))
    elif HydraConfig.initialized() and HydraConfig.get().mode == RunMode.MULTIRUN:
        out = Path(HydraConfig.get().runtime.output_dir)
    else:
        out = Path(f"runs/eval/{cfg.get('name')}-{time.strftime('%Y%m%d-%H%M%S')}")
    probe = out
    while not probe.exists() and probe != probe.parent:
        probe = probe.parent
    if probe.exists() and not probe.is_dir():
        raise EvalError(f"out={str(out)!r}: {str(probe)!r} is a file; choose another out=")
    if not os.access(probe, os.W_OK):
        raise EvalError(f"out={str(out)!r}: {str(probe)!r} is not writable; choose another out=")
    return out


def plan_from_config(cfg: DictConfig, console: Console) -> Any:
    """The ``EvalPlan`` of a composed config (checked; nothing built yet)."""
    from sa_moe.eval.driver import EvalPlan, check_plan, default_tasks
    from sa_moe.eval.live import PlaySettings
    from sa_moe.eval.metrics import resolve_judge

    ev = cfg.eval
    if not cfg.get("name"):
        raise EvalError("sa-moe eval needs an experiment: pass experiment=<name>")
    asr_judge = ev.get("asr_judge")
    if asr_judge is not None and not isinstance(asr_judge, str):
        raise EvalError(
            f"eval.asr_judge={asr_judge!r} is not a path; give the directory of an ASR checkpoint "
            "(eval.asr_judge=runs/stage1_speech) or null"
        )
    env = str(cfg.env._plugin_) if cfg.get("env") is not None else None
    raw = _get(cfg, "tasks")
    if raw is None:
        tasks = default_tasks(env)
    elif isinstance(raw, str):
        tasks = [raw]
    else:
        raw = OmegaConf.to_container(raw) if OmegaConf.is_config(raw) else raw
        if not isinstance(raw, list):
            raise EvalError(f"tasks={raw!r} must be a list: eval.tasks=[asr,barge_in]")
        tasks = [str(t) for t in raw]
    policy = str(ev.policy)
    params = OmegaConf.to_container(ev.params) if ev.get("params") else {}
    if not isinstance(params, dict):
        raise EvalError(f"eval.params={params!r} must map task -> parameters")
    data_params = cfg.get("data", {}).get("params") if cfg.get("data") is not None else None
    if ev.get("params") is None and data_params:  # eval.params={} plays the tasks' defaults
        # the scenes a model was trained on (data.params, the same node shape): a pipeline or a
        # user passes the training command's overrides, and the evaluation plays those scenes
        data_params = OmegaConf.to_container(data_params)
        if not isinstance(data_params, dict):
            raise EvalError(f"data.params={data_params!r} must map task -> parameters")
        params = {k: v for k, v in data_params.items() if k in tasks}
        if params:
            console.print(f"notice: the tasks' parameters come from data.params: {params}")
    explicit = {str(k): dict(v or {}) for k, v in params.items()}  # env.suite does not override
    env_options = None
    if env in ("libero", "calvin"):
        params, env_options = _adapter_params(cfg, env, tasks, params, explicit)
    settings = PlaySettings(
        policy=policy,
        image_size=_eval_int(ev, "image_size", 8),
        actions_per_second=float(ev.actions_per_second),
        backend=str(ev.backend),
        temperature=float(ev.temperature),
        max_action_tokens=_eval_int(ev, "max_action_tokens", 1),
        context_blocks=None
        if ev.get("context_blocks") is None
        else _eval_int(ev, "context_blocks", 1),
        max_seconds=_float_or_none(cfg, "max_seconds"),
        experiment=str(cfg.name),
        checkpoint=None,
    )
    if settings.backend not in ("incremental", "reprefill"):
        raise EvalError(f"eval.backend={settings.backend!r}; choose incremental or reprefill")
    resolve_judge(str(ev.judge))
    plan = EvalPlan(
        experiment=str(cfg.name),
        tasks=tasks,
        split=str(_get(cfg, "split") or "test"),
        episodes=_int(cfg, "episodes", 1),
        seed_offset=_int(cfg, "seed_offset", 0),
        env=env,
        settings=settings,
        block_seconds=float(cfg.layout.block_seconds),
        judge=str(ev.judge),
        params={str(k): dict(v or {}) for k, v in params.items()},
        asr_judge=asr_judge,
        env_options=env_options,
    )
    check_plan(plan)  # a bad eval.asr_judge is refused here, before anything is built
    return plan


#: env node keys that name the scene (the tasks pick scenes) or are eval's (eval.image_size)
SCENE_KEYS = ("_plugin_", "suite", "task", "image_size")


def _adapter_params(
    cfg: DictConfig, env: str, tasks: list[str], params: dict, explicit: dict
) -> tuple[dict, dict | None]:
    """(the tasks' parameters, the env options) on a real benchmark's adapter: ``env.suite``
    becomes the suites of every task that draws suites (unless ``eval.params`` names them; an
    unknown suite is refused with a "did you mean"), the node's other keys build its env."""
    from sa_moe.eval.driver import task_envs
    from sa_moe.plugins.envs.base import EnvError
    from sa_moe.registry import lookup

    node = OmegaConf.to_container(cfg.env, resolve=True)
    params = {str(k): dict(v or {}) for k, v in params.items()}
    if env == "libero":
        from sa_moe.plugins.envs.libero_adapter import check_suite

        raw = node.get("suite") or "spatial"
        raw = [raw] if isinstance(raw, str) else list(raw)
        try:
            suites = list(dict.fromkeys(check_suite(s) for s in raw))
        except EnvError as err:
            raise EvalError(f"env.suite: {err}") from None
        for name in tasks:
            if env in task_envs(name) and hasattr(lookup("tasks", name), "default_suites"):
                if "suites" not in explicit.get(name, {}):
                    params[name] = {**params.get(name, {}), "suites": suites}
    options = {k: v for k, v in node.items() if k not in SCENE_KEYS and v is not None}
    return params, options or None


def eval_command(cfg: DictConfig, console: Console | None = None) -> Any:
    """Check the settings, play the plan into ``out``, print the headline numbers."""
    from dataclasses import replace

    from sa_moe.eval.driver import evaluate

    console = console or Console(width=140)
    plan = plan_from_config(cfg, console)
    export = exports(cfg)
    out = out_dir(cfg)
    if plan.settings.policy == "model":  # checked (as data) before anything is built
        from sa_moe.checkpoints import resolve_checkpoint

        ref = resolve_checkpoint(
            cfg, notice=lambda msg: console.print(f"notice: {msg}", highlight=False)
        )
        label = "none" if ref is None else ref.label
        path = None if ref is None else str(ref.path)
        plan = replace(
            plan, settings=replace(plan.settings, checkpoint=label), checkpoint_path=path
        )
        voice = cfg.get("speech_output") or (ref.config.get("speech_output") if ref else None)
        if voice and plan.asr_judge is None:
            console.print(
                f"notice: the model speaks ({voice.get('_plugin_')}) but eval.asr_judge=null: its "
                "voice is kept (out/audio/) and its MCD measured, but no WER or speech-to-speech "
                "QA; pass eval.asr_judge=DIR (an ASR checkpoint, e.g. a speech_alone stage-1 out)",
                highlight=False,
            )
        elif not voice and plan.asr_judge is not None:
            console.print(
                f"notice: eval.asr_judge={plan.asr_judge} but the model has no speech_output: "
                "nothing to transcribe (speech_output=embedded, or a stage-3 checkpoint, speaks)",
                highlight=False,
            )
    if plan.split == "train":
        console.print(
            "notice: evaluating on the training split (seen seeds, speakers and questions)"
        )
    workers = cfg.eval.workers
    jobs = len(plan.jobs())
    console.print(
        f"[bold]eval[/] {plan.experiment} policy={plan.settings.policy} split={plan.split}: "
        f"{jobs} episode(s) of {', '.join(plan.tasks)} -> {out}",
        highlight=False,
    )
    result = evaluate(
        plan,
        out,
        cfg=cfg if plan.settings.policy == "model" else None,
        workers=workers,
        resume=bool(cfg.eval.resume),
        progress=bool(cfg.eval.progress),
        threads=cfg.eval.get("threads", "auto"),
        plots=bool(cfg.eval.get("plots", True)),
    )
    head = [
        (n, m)
        for n, m in result.metrics.items()
        if m["value"] is not None and not n.startswith("cost/latency_") and "/" in n
    ]
    for name, m in head[:24]:
        from sa_moe.eval.report import format_value

        console.print(f"  {name:40s} {format_value(name, m)}", highlight=False)
    if "fdb" in export:
        from sa_moe.eval.fdb import export_fdb

        samples = export_fdb(out, result.episodes)
        result.paths["fdb"] = out / "fdb"
        count = ", ".join(f"{len(v)} {k}" for k, v in sorted(samples.items())) or "no sample"
        console.print(f"fdb: {out / 'fdb'} ({count})", highlight=False)
    for k in ("metrics", "report"):
        console.print(f"{k}: {result.paths[k]}")
    return result

"""The ``sa-moe`` command: a thin dispatcher.

    sa-moe plugins [--kind KIND] [--no-autoload]   every registered plugin by kind, with its package
    sa-moe describe experiment=ellsa [size=tiny]   build the model; print experts and routing
    sa-moe describe -m experiment=ellsa,ellsa_sva  Hydra multirun (any launcher, e.g. submitit)
    sa-moe config experiment=ellsa_sva             print the composed config (YAML)
    sa-moe run experiment=ellsa env=tabletop       a duplex session against a simulator
    sa-moe serve experiment=ellsa env=tabletop     the live demo in the browser (serve.port=8765)
    sa-moe data generate task=asr episodes=50 out=DIR   task episodes as a LeRobot v3.0 dataset
    sa-moe data describe DIR | sa-moe data import PATH out=DIR
    sa-moe eval experiment=ellsa episodes=10 out=DIR   the paper's metrics on test episodes
    sa-moe report RUN_DIR... [out=DIR]             evaluations side by side
    sa-moe export CKPT out=DIR                     a checkpoint as Hugging Face experts + parts
    sa-moe pipeline experiment=ellsa size=tiny out=DIR   data, stages 1-3, export, eval (resumable)

Subcommands after ``plugins`` take Hydra overrides; each is a function ``(cfg) -> None`` in
``COMMANDS`` that Hydra calls once per job, so new subcommands are one dict entry. An sa-moe error
(``sa_moe.errors.SaMoeError``) is printed as one line naming the thing, the value and the way out,
and the command exits 1; ``--debug`` (or ``HYDRA_FULL_ERROR=1``) shows the traceback instead.
Plugin problems (a broken or clashing plugin) are printed once, before any command runs.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from collections.abc import Callable, Sequence

from omegaconf import DictConfig, OmegaConf
from rich.console import Console
from rich.table import Table

from sa_moe.errors import SaMoeError
from sa_moe.registry import DISABLE_AUTOLOAD_ENV, KINDS, PluginManager, get_plugin_manager


def _console() -> Console:
    """Tables fit the terminal (160 columns when there is none)."""
    return Console(width=None if sys.stdout.isatty() else 160, soft_wrap=False)


def print_problems(manager: PluginManager, file=None) -> None:
    """Each plugin problem as one unwrapped line (``problem: ...``)."""
    for problem in manager.problems:
        print(f"problem: {problem}", file=file or sys.stderr)


# ---------------------------------------------------------------------------- plugins
def plugins_table(manager: PluginManager, kinds: Sequence[str] = KINDS) -> Table:
    """A rich table of every registered name: kind, name, package, target, description."""
    table = Table(title="sa-moe plugins", show_lines=False)
    for col in ("kind", "name", "package", "target", "description"):
        table.add_column(col, overflow="fold")
    for kind in kinds:
        reg = manager.registry(kind)
        for entry in reg.entries():
            table.add_row(
                kind,
                entry.name,
                entry.package,
                entry.target_name,
                str(entry.meta.get("description", "")),
            )
        for name, err in reg.conflicts.items():
            table.add_row(kind, name, f"{err.first} | {err.second}", "CONFLICT", str(err))
    return table


def cmd_plugins(argv: Sequence[str]) -> int:
    """``sa-moe plugins``: list registered plugins, the loaded plugin modules and any problems."""
    parser = argparse.ArgumentParser(prog="sa-moe plugins", description=cmd_plugins.__doc__)
    parser.add_argument("--kind", choices=KINDS, action="append", help="only these kinds")
    parser.add_argument("--json", action="store_true", help="print one JSON document instead")
    parser.add_argument(
        "--no-autoload",
        action="store_true",
        help=f"skip third-party entry points (like {DISABLE_AUTOLOAD_ENV}=1)",
    )
    args = parser.parse_args(list(argv))
    manager = get_plugin_manager(autoload_entry_points=False if args.no_autoload else None)
    if args.json:
        doc = {
            "plugins": {
                kind: [
                    {"name": e.name, "package": e.package, "target": e.target_name,
                     "description": str(e.meta.get("description", ""))}
                    for e in manager.registry(kind).entries()
                ]
                for kind in (args.kind or KINDS)
            },
            "modules": [{"plugin": i.name, "package": i.package, "origin": i.origin}
                        for i in manager.plugins],
            "problems": [str(p) for p in manager.problems],
        }  # fmt: skip
        print(json.dumps(doc, indent=2))
        return 1 if manager.problems else 0
    console = _console()
    console.print(plugins_table(manager, args.kind or KINDS))
    loaded = Table(title="plugin modules")
    for col in ("plugin", "package", "origin"):
        loaded.add_column(col)
    for info in manager.plugins:
        loaded.add_row(info.name, info.package, info.origin)
    console.print(loaded)
    searchpath = manager.config_searchpath()
    if searchpath:
        sp = Table(title="config search path (from plugins)")
        sp.add_column("plugin")
        sp.add_column("path")
        for entry in searchpath:
            sp.add_row(entry.provider, entry.path)
        console.print(sp)
    print_problems(manager, sys.stdout)
    return 1 if manager.problems else 0


# ---------------------------------------------------------------------------- describe
def describe(cfg: DictConfig, console: Console | None = None) -> None:
    """Build ``cfg`` (model, layout, encoders) and print experts, geometry, params, routing."""
    from sa_moe.build import build, parameter_counts

    console = console or _console()
    system = build(cfg, parts=("model", "tokenizers", "encoders", "modalities", "layout"))
    counts = parameter_counts(system)
    console.print(
        f"[bold]experiment[/] {cfg.get('name')}   [bold]size[/] {cfg.size.name}   "
        f"[bold]dtype[/] {cfg.size.dtype}",
        highlight=False,
    )
    experts = Table(title="experts (route id = row)")
    for col in ("id", "name", "from", "model", "hidden", "mlp", "vocab", "rope", "params"):
        experts.add_column(
            col, justify="right" if col in ("id", "hidden", "mlp", "vocab", "params") else "left"
        )
    for i, (name, expert) in enumerate(system.experts.items()):
        node = cfg.experts[name]
        c = expert.config
        rope = getattr(c, "rope_parameters", None) or {}
        experts.add_row(
            str(i),
            name,
            str(node.get("_plugin_") or node.get("source")),
            str(c.model_type),
            str(expert.hidden_size),
            str(getattr(c, "intermediate_size", "")),
            str(expert.vocab_size),
            f"{rope.get('rope_type', 'default')} theta={rope.get('rope_theta', '?'):g}"
            if rope
            else "",
            f"{counts[name]:,}",
        )
    console.print(experts)
    g = system.model.geometry
    console.print(
        f"[bold]shared geometry[/] layers={g.num_hidden_layers} heads={g.num_attention_heads} "
        f"kv_heads={g.num_key_value_heads} head_dim={g.head_dim}   "
        f"[bold]total params[/] {sum(counts[n] for n in system.experts):,}",
        highlight=False,
    )
    parts = [("tokenizer", n, o, cfg.tokenizers[n]) for n, o in system.tokenizers.items()]
    parts += [("encoder", n, o, cfg.encoders[n]) for n, o in system.encoders.items()]
    parts += [("modality", n, o, cfg.modalities[n]) for n, o in system.modalities.items()]
    if parts:
        table = Table(title="tokenizers, encoders and modalities (params not counted above)")
        for col in ("kind", "name", "plugin", "class", "params"):
            table.add_column(col, justify="right" if col == "params" else "left")
        for kind, name, obj, node in parts:
            n = counts.get(f"{kind}:{name}")
            table.add_row(
                kind, name, str(node.get("_plugin_")), type(obj).__name__, f"{n:,}" if n else "-"
            )
        console.print(table)
    if system.modalities:
        pipes = Table(title="modality pipelines (in order; -> encodes, <- decodes)")
        for col in ("modality", "segments", "pipeline"):
            pipes.add_column(col, overflow="fold")
        for name, mod in system.modalities.items():
            segs = [sg.name for sg in system.layout.all_segments if sg.modality == name]
            pipes.add_row(name, " ".join(segs) or "-", mod.describe())
        console.print(pipes)
    layout = system.layout
    if layout is None:
        console.print("no layout in this config (the routing table needs `layout`)")
        return
    routing = Table(
        title=f"routing per segment: layout {layout.name!r}, {layout.block_seconds:g} s blocks, "
        f"mode {layout.mode}"
    )
    for col in (
        "tag",
        "segment",
        "modality",
        "io",
        "expert",
        "route",
        "budget",
        "boundary ids",
        "history",
    ):
        routing.add_column(col)
    ids = system.token_ids
    for seg in layout.all_segments:
        table = ids.by_expert[seg.expert]
        routing.add_row(
            str(layout.tag(seg.name)),
            seg.name,
            seg.modality,
            seg.io,
            seg.expert,
            str(layout.expert_index(seg.expert)),
            "-" if seg.budget is None else f"{seg.budget} {seg.unit}",
            " ".join(f"{t}={table[t]}" for t in seg.special_tokens),
            "all" if seg.history is None else f"{seg.history} blocks",
        )
    console.print(routing)


def show_config(cfg: DictConfig) -> None:
    """Print the composed config as YAML (interpolations left as written)."""
    print(OmegaConf.to_yaml(cfg))


def run(cfg: DictConfig) -> None:
    """``sa-moe run experiment=ellsa env=tabletop``: a duplex session against a simulator."""
    from sa_moe.commands.run import run_command

    run_command(cfg, _console())


def serve(cfg: DictConfig) -> None:
    """``sa-moe serve experiment=ellsa env=tabletop``: the live full-duplex demo in the browser."""
    from sa_moe.commands.serve import serve_command

    serve_command(cfg, _console())


def data(cfg: DictConfig) -> None:
    """``sa-moe data generate|describe|import``: episode datasets."""
    from sa_moe.commands.data import DATA_COMMANDS

    DATA_COMMANDS[str(cfg.data.command)](cfg, _console())


def train(cfg: DictConfig) -> None:
    """``sa-moe train experiment=X train=tiny|stage1|stage2|stage3 out=DIR``: a training run."""
    from sa_moe.commands.train import train_command

    train_command(cfg, _console())


def export(cfg: DictConfig) -> None:
    """``sa-moe export CKPT out=DIR``: merge LoRA, write HF experts + parts (safetensors)."""
    from sa_moe.commands.export import export_command

    export_command(cfg, _console())


def export_argv(rest: Sequence[str]) -> list[str]:
    """``export [CKPT] overrides`` -> Hydra overrides (CKPT becomes ``checkpoint=``; several
    become a list, which the command refuses naming them)."""
    paths = [a for a in rest if "=" not in a and not a.startswith("-")]
    given = [f"'{os.path.abspath(p)}'" for p in paths]
    ckpt = [f"checkpoint={given[0]}" if len(given) == 1 else f"checkpoint=[{','.join(given)}]"]
    return (ckpt if given else []) + [a for a in rest if a not in paths]


def pipeline(cfg: DictConfig) -> None:
    """``sa-moe pipeline experiment=X size=S out=DIR``: data -> stages 1-3 -> export -> eval."""
    from sa_moe.commands.pipeline import pipeline_command

    pipeline_command(cfg, _console())


def evaluate(cfg: DictConfig) -> None:
    """``sa-moe eval experiment=X eval.tasks=[...] episodes=N out=DIR``: the paper's metrics."""
    from sa_moe.commands.eval import eval_command

    eval_command(cfg, _console())


def cmd_report(argv: Sequence[str]) -> int:
    """``sa-moe report RUN_DIR... [out=DIR]``: evaluations side by side (no Hydra config)."""
    from sa_moe.commands.report import report_command

    try:
        report_command(argv, _console())
    except SaMoeError as exc:
        print(f"sa-moe report: {type(exc).__name__}: {exc}", file=sys.stderr)
        return 1
    return 0


COMMANDS: dict[str, Callable[[DictConfig], None]] = {
    "describe": describe,
    "config": show_config,
    "run": run,
    "serve": serve,
    "data": data,
    "train": train,
    "export": export,
    "eval": evaluate,
    "pipeline": pipeline,
}
DATA_SUBCOMMANDS = ("generate", "describe", "import", "cache")


def data_argv(rest: Sequence[str]) -> list[str] | str:
    """``data SUB [PATH] overrides`` -> Hydra overrides (or the usage error as a string)."""
    if not rest or rest[0] not in DATA_SUBCOMMANDS:
        from sa_moe.registry.errors import did_you_mean

        got = rest[0] if rest else ""
        return f"sa-moe data: give a subcommand, one of {', '.join(DATA_SUBCOMMANDS)}" + (
            f" ({did_you_mean(got, DATA_SUBCOMMANDS)})" if got else ""
        )
    out = [f"data.command={rest[0]}"]
    paths = [a for a in rest[1:] if "=" not in a and not a.startswith("-")]
    if len(paths) > 1:
        return f"sa-moe data {rest[0]}: one PATH at most, got {paths}"
    for p in paths:
        out.append(f"data.path='{os.path.abspath(p)}'")
    out += [a for a in rest[1:] if a not in paths]
    return out


# Hydra settings for commands that only print: no output dirs or log files for a single run.
_QUIET = [
    "hydra.output_subdir=null",
    "hydra.run.dir=.",
    "hydra/job_logging=none",
    "hydra/hydra_logging=none",
]


def run_hydra_command(name: str, argv: Sequence[str]) -> int:
    """Run ``COMMANDS[name]`` under Hydra with ``argv`` (overrides, ``-m``, ``--cfg``, ...)."""
    import hydra

    from sa_moe.registry.hydra_searchpath import register_searchpath_plugin

    register_searchpath_plugin()
    command = COMMANDS[name]
    debug = "--debug" in argv or os.environ.get("HYDRA_FULL_ERROR") == "1"
    argv = [a for a in argv if a != "--debug"]
    print_problems(get_plugin_manager())
    errors: list[SaMoeError] = []

    @hydra.main(config_path="pkg://sa_moe.conf", config_name="config", version_base="1.3")
    def task(cfg: DictConfig) -> None:
        try:
            command(cfg)
        except SaMoeError as exc:
            if debug:
                raise
            errors.append(exc)

    old = sys.argv
    given = {a.split("=", 1)[0] for a in argv}
    quiet = [q for q in _QUIET if q.split("=", 1)[0] not in given]
    sys.argv = [f"sa-moe {name}", *argv, *quiet]
    full = os.environ.get("HYDRA_FULL_ERROR")
    if debug:  # Hydra then re-raises the original exception, traceback and all
        os.environ["HYDRA_FULL_ERROR"] = "1"
    try:
        task()
    finally:
        sys.argv = old
        if full is None:
            os.environ.pop("HYDRA_FULL_ERROR", None)
    for exc in errors:
        print(f"sa-moe {name}: {type(exc).__name__}: {exc}", file=sys.stderr)
    if errors:
        print("(the traceback: add --debug)", file=sys.stderr)
    return 1 if errors else 0


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``sa-moe`` console script."""
    argv = list(sys.argv[1:] if argv is None else argv)
    usage = f"usage: sa-moe {{plugins,{','.join(COMMANDS)}}} [args]\n\n{__doc__}"
    if not argv or argv[0] in ("-h", "--help"):
        print(usage)
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name == "plugins":
        try:
            return cmd_plugins(rest)
        except SaMoeError as exc:
            print(f"sa-moe plugins: {type(exc).__name__}: {exc}", file=sys.stderr)
            return 1
    if name == "report":
        return cmd_report(rest)
    if name == "data":
        parsed = data_argv(rest)
        if isinstance(parsed, str):
            print(parsed, file=sys.stderr)
            return 2
        return run_hydra_command(name, parsed)
    if name == "export":
        rest = export_argv(rest)
    if name in COMMANDS:
        return run_hydra_command(name, rest)
    from sa_moe.registry.errors import did_you_mean

    print(
        f"sa-moe: unknown command {name!r}; {did_you_mean(name, ['plugins', *COMMANDS])}\n{usage}",
        file=sys.stderr,
    )
    return 2


if __name__ == "__main__":
    sys.exit(main())

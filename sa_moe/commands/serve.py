"""``sa-moe serve``: the live full-duplex demo in the browser (``sa_moe.serve``, docs/serve.md).

    sa-moe serve experiment=ellsa env=tabletop [checkpoint=auto] [serve.port=8765] [serve.asr=DIR]

Settings are checked (``serve.*``, the run settings it shares with ``sa-moe run``, the output
directory, the ASR checkpoint) before the model is built; saved episodes go to
``out/episodes/`` (default ``runs/serve/<experiment>-<time>/``).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from omegaconf import DictConfig
from rich.console import Console

from sa_moe.errors import SaMoeError


class ServeError(SaMoeError, ValueError):
    """``sa-moe serve`` cannot start (names the thing, the value and the way out)."""


def serve_out_dir(cfg: DictConfig) -> Path:
    """``out`` (default ``runs/serve/<experiment>-<time>``), checked writable (nothing is
    created until an episode is saved)."""
    from sa_moe.commands import out_dir

    return out_dir(cfg, "serve", cfg.name, ServeError)


def build_server(cfg: DictConfig, say: Any = print) -> Any:
    """The checked settings and the ``DemoServer`` (the model built) for ``cfg``."""
    from sa_moe.serve.server import DemoServer
    from sa_moe.serve.settings import serve_settings

    if cfg.get("env") is None:
        raise ServeError("sa-moe serve needs an env: add env=tabletop (or env=playtable)")
    if cfg.get("name") is None:
        raise ServeError("sa-moe serve needs an experiment: add experiment=ellsa")
    settings = serve_settings(cfg.get("serve"))
    out = serve_out_dir(cfg)
    return DemoServer(cfg, settings, out, say)


def serve_command(cfg: DictConfig, console: Console | None = None) -> None:
    """Build the model, then serve the page and its WebSocket until Ctrl-C."""
    try:
        import uvicorn

        from sa_moe.serve.app import create_app
    except ImportError as exc:
        raise ServeError(
            f"sa-moe serve needs its web server packages ({exc.name} is missing): "
            "pip install 'sa-moe[serve]'"
        ) from None
    console = console or Console()

    def say(msg: str) -> None:
        console.print(msg, highlight=False, markup=False, soft_wrap=True)

    server = build_server(cfg, say)
    s = server.settings
    app = create_app(server)
    say(
        f"sa-moe serve: {cfg.name} ({server.checkpoint}) on {cfg.env.get('_plugin_')}, "
        f"{s.max_sessions} visitor(s) at once, {server.threads} thread(s), saves in "
        f"{server.out_dir}/episodes"
    )
    if not s.local:
        say(f"warning: listening on {s.host}, reachable from other machines; the token guards it")
    if s.token_generated:
        say("access token generated for this run (serve.token or $SA_MOE_SERVE_TOKEN sets one)")
    say(f"open {s.url()}")
    limit = int(s.max_audio_seconds * 16000 * 2) + 64
    try:
        uvicorn.run(
            app,
            host=s.host,
            port=s.port,
            log_level="warning",
            ws_max_size=max(limit, 4096),
            ws_ping_interval=20,
            ws_ping_timeout=20,
            timeout_graceful_shutdown=2,
        )
    finally:
        server.close()

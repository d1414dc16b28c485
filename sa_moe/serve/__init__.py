"""``sa-moe serve``: a live full-duplex demo in the browser (docs/serve.md).

A visitor speaks into the microphone (or types), hears the model's voice and watches the
simulator act, block by block. ``settings`` checks ``serve.*``; ``server`` builds the model per
visitor slot; ``app`` is the Starlette app and the per-visitor pacing; ``protocol`` the messages;
``pacing`` the mic stream's accounting; ``episode`` one visitor's session and env; ``static/``
the page (plain JS, no build step).
"""

from __future__ import annotations

from typing import Any

__all__ = ["create_app", "DemoServer", "serve_settings"]


def __getattr__(name: str) -> Any:  # the web server packages load only when used
    if name == "create_app":
        from .app import create_app

        return create_app
    if name == "DemoServer":
        from .server import DemoServer

        return DemoServer
    if name == "serve_settings":
        from .settings import serve_settings

        return serve_settings
    raise AttributeError(name)

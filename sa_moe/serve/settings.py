"""``serve.*``: the server's settings, checked before anything is built.

Safe by default: the server binds to loopback. Any other address needs ``serve.allow_remote=true``
and an access token (``serve.token``, else ``$SA_MOE_SERVE_TOKEN``, else one is generated and
printed with the URL). Limits on visitors, message sizes and rates are plain numbers here.
"""

from __future__ import annotations

import ipaddress
import os
import secrets
from dataclasses import dataclass, field
from typing import Any

from sa_moe.errors import SaMoeError

TOKEN_ENV = "SA_MOE_SERVE_TOKEN"
LOOPBACK_NAMES = ("localhost", "127.0.0.1", "::1")
#: real-time visitors on 2 cores at p90 RTF <= 0.25 each (benchmarks/serve.py, docs/serve.md)
SESSIONS_PER_2_CORES = 2


class ServeConfigError(SaMoeError, ValueError):
    """A ``serve.*`` setting that cannot work (names the key, the value and the way out)."""


def is_loopback(host: str) -> bool:
    """Whether ``host`` names this machine only (``localhost``, 127.0.0.0/8, ``::1``)."""
    h = str(host).strip("[]").lower()
    if h == "localhost":
        return True
    try:
        return ipaddress.ip_address(h).is_loopback
    except ValueError:
        return False


def default_sessions(cores: int | None = None) -> int:
    """``serve.max_sessions=auto``: what these CPUs hold in real time (measured on 2 cores)."""
    n = cores if cores is not None else (os.cpu_count() or 1)
    return max(1, n * SESSIONS_PER_2_CORES // 2)


@dataclass
class ServeSettings:
    """The checked ``serve`` node (see ``sa_moe/conf/config.yaml`` for each key)."""

    host: str = "127.0.0.1"
    port: int = 8765
    allow_remote: bool = False
    token: str | None = None
    token_generated: bool = False
    origins: tuple[str, ...] = ()
    max_sessions: int = 1
    asr: str | None = None
    grace_s: float = 0.3
    max_lag_s: float = 2.0
    max_episode_seconds: float = 600.0
    max_audio_seconds: float = 2.0
    max_messages_per_second: float = 20.0
    max_saves: int = 20
    extra: dict[str, Any] = field(default_factory=dict)

    @property
    def local(self) -> bool:
        return is_loopback(self.host)

    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        query = f"/?token={self.token}" if self.token else "/"
        return f"http://{host}:{self.port}{query}"


def _num(node: Any, key: str, kind: type, lo: float, hint: str) -> Any:
    value = node.get(key)
    if value is None:  # not given: the default
        value = getattr(ServeSettings, key)
    try:
        out = kind(value)
        ok = not isinstance(value, bool) and out >= lo and (kind is float or float(value) == out)
    except (TypeError, ValueError):
        ok = False
    if not ok:
        raise ServeConfigError(f"serve.{key}={value!r}: give {hint}")
    return out


def serve_settings(node: Any, environ: dict[str, str] | None = None) -> ServeSettings:
    """The ``serve`` config node as ``ServeSettings``; refuses what cannot work or is unsafe."""
    environ = os.environ if environ is None else environ
    node = node or {}
    host = str(node.get("host") or "127.0.0.1")
    port = _num(node, "port", int, 0, "a TCP port 0..65535 (0: any free one), e.g. serve.port=8765")
    if port > 65535:
        raise ServeConfigError(f"serve.port={port}: give a TCP port 0..65535")
    allow = node.get("allow_remote", False)
    if not isinstance(allow, bool):
        raise ServeConfigError(f"serve.allow_remote={allow!r}: give true or false")
    token = node.get("token") or environ.get(TOKEN_ENV) or None
    source = "serve.token" if node.get("token") else f"${TOKEN_ENV}"
    if token is not None:
        token = str(token)
        if len(token) < 16 or not token.isascii() or not token.isprintable() or " " in token:
            raise ServeConfigError(
                f"{source}: {len(token)} characters; give at least 16 printable ASCII "
                f"characters without spaces (e.g. python -c 'import secrets; "
                f"print(secrets.token_urlsafe(24))'), or leave it out"
            )
    generated = False
    if not is_loopback(host):
        if not allow:
            raise ServeConfigError(
                f"serve.host={host!r} is reachable from other machines; the demo streams a "
                "microphone and runs a model for whoever connects: add serve.allow_remote=true "
                f"(an access token is then required: serve.token or ${TOKEN_ENV}, else one is "
                "generated and printed), or bind to serve.host=127.0.0.1"
            )
        if token is None:
            token, generated = secrets.token_urlsafe(24), True
    origins = node.get("origins") or ()
    if isinstance(origins, str) or not all(isinstance(o, str) for o in origins):
        raise ServeConfigError(
            f"serve.origins={origins!r}: give a list of page origins, e.g. "
            "serve.origins=[https://demo.example.org]"
        )
    origins = tuple(o.rstrip("/") for o in origins)
    bad = [
        o
        for o in origins
        if not o.startswith(("http://", "https://")) or "/" in o.split("://", 1)[1]
    ]
    if bad:
        raise ServeConfigError(
            f"serve.origins: {bad} are not origins; give scheme://host[:port] (no path)"
        )
    sessions = node.get("max_sessions", "auto")
    if sessions in (None, "auto"):
        sessions = default_sessions()
    else:
        sessions = _num(node, "max_sessions", int, 1, "auto or a number of visitors >= 1")
    asr = node.get("asr")
    if asr is not None and (not isinstance(asr, str) or not asr.strip()):
        raise ServeConfigError(f"serve.asr={asr!r}: give an ASR checkpoint directory or null")
    s = ServeSettings(
        host=host,
        port=port,
        allow_remote=allow,
        token=token,
        token_generated=generated,
        origins=origins,
        max_sessions=sessions,
        asr=asr,
        grace_s=_num(node, "grace_s", float, 0.0, "seconds >= 0 (e.g. 0.3)"),
        max_lag_s=_num(node, "max_lag_s", float, 0.0, "seconds >= 0 (e.g. 2)"),
        max_episode_seconds=_num(node, "max_episode_seconds", float, 1.0, "seconds >= 1"),
        max_audio_seconds=_num(node, "max_audio_seconds", float, 0.01, "seconds > 0 (e.g. 2)"),
        max_messages_per_second=_num(
            node, "max_messages_per_second", float, 1.0, "a rate >= 1 (e.g. 20)"
        ),
        max_saves=_num(node, "max_saves", int, 0, "a number of saves per visitor >= 0"),
    )
    return s

"""The console's websocket accepts only pages of its own origin (or the configured public ones).

viser's websocket accepts any ``Origin`` and offers no hook for it, so another web page open in
a student's browser could connect to the console and press its buttons. The console therefore
wraps the websocket server viser starts (``websockets.asyncio.server.serve``): an upgrade request
whose ``Origin`` is not allowed is answered ``403 Forbidden`` before viser sees it. Requests with
no ``Origin`` (not from a browser page: tests, tools) are let through only when
``allow_no_origin`` is set; browsers always send one.
"""

from __future__ import annotations

import http
import logging
from collections.abc import Sequence
from urllib.parse import urlsplit

import websockets.asyncio.server
from websockets.datastructures import Headers
from websockets.http11 import Response

log = logging.getLogger(__name__)


def normalise(origin: str) -> str:
    """``scheme://host[:port]`` with the default port left out, lowercase; '' if not an origin."""
    parts = urlsplit(origin.strip())
    if parts.scheme not in ("http", "https") or not parts.hostname:
        return ""
    port = parts.port
    default = {"http": 80, "https": 443}[parts.scheme]
    host = parts.hostname.lower()
    host = f"[{host}]" if ":" in host else host
    return f"{parts.scheme}://{host}" + (f":{port}" if port and port != default else "")


def allowed_origins(host: str, port: int, public: Sequence[str] = ()) -> set[str]:
    """The console's own origins (its bind address, and localhost for a loopback bind) and ``public``."""
    hosts = {host}
    if host in ("127.0.0.1", "localhost", "::1"):
        hosts |= {"127.0.0.1", "localhost"}
    out = {normalise(f"http://{h}:{port}") for h in hosts}
    out |= {normalise(p) for p in public}
    out.discard("")
    return out


def install(allowed: set[str], allow_no_origin: bool = True) -> None:
    """From now on, websocket servers started in this process refuse upgrades from other origins.

    Call it before creating the viser server (its server thread starts the websocket server).
    """
    original = getattr(websockets.asyncio.server.serve, "helilab_original", websockets.asyncio.server.serve)

    def serve(handler, *args, process_request=None, **kwargs):
        def check(connection, request):
            if request.headers.get("Upgrade", "").lower() == "websocket":
                origin = request.headers.get("Origin")
                if origin is None and allow_no_origin:
                    pass
                elif origin is None or normalise(origin) not in allowed:
                    log.warning("refused a websocket from origin %r", (origin or "")[:100])
                    return Response(http.HTTPStatus.FORBIDDEN, "Forbidden", Headers(),
                                    b"this console accepts connections from its own pages only\n")
            return process_request(connection, request) if process_request is not None else None

        return original(handler, *args, process_request=check, **kwargs)

    serve.helilab_original = original      # type: ignore[attr-defined]
    websockets.asyncio.server.serve = serve

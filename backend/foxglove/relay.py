"""The public port of ``helilab foxglove``: both names of the Foxglove WebSocket protocol accepted.

The ``foxglove-sdk`` server accepts only the subprotocol ``foxglove.sdk.v1`` and answers HTTP
400 to a client offering only ``foxglove.websocket.v1``, the name in the ws-protocol spec
(what ``@foxglove/ws-protocol``'s ``FoxgloveClient`` offers, as do older Studio and Lichtblick
builds). The two are one protocol under two names, so this relay listens on the public address,
passes every connection to the SDK's server on a loopback port, and in the opening handshake
alone renames the offer to ``foxglove.sdk.v1`` (when the client does not offer it) and the
server's choice back to the name the client offered. After the handshake it copies bytes both
ways unchanged.

A handshake larger than :data:`MAX_HEAD` bytes, or slower than :data:`HANDSHAKE_TIMEOUT_S`, is
dropped; at most :data:`MAX_CLIENTS` connections at once.
"""

from __future__ import annotations

import logging
import socket
import threading

log = logging.getLogger(__name__)

SDK_NAME = "foxglove.sdk.v1"
SPEC_NAME = "foxglove.websocket.v1"
HEADER = b"sec-websocket-protocol"
MAX_HEAD = 16_384              # bytes of an HTTP handshake's head
HANDSHAKE_TIMEOUT_S = 10.0
MAX_CLIENTS = 32
CHUNK = 65_536


def _header_lines(head: bytes) -> list[bytes]:
    return head.split(b"\r\n")


def offered(head: bytes) -> list[str]:
    """The subprotocols a client's handshake offers, in its order (every ``Sec-WebSocket-Protocol`` line)."""
    names: list[str] = []
    for line in _header_lines(head)[1:]:
        name, sep, value = line.partition(b":")
        if sep and name.strip().lower() == HEADER:
            names += [v.strip().decode("latin-1") for v in value.split(b",") if v.strip()]
    return names


def _replace_protocol(head: bytes, name: str) -> bytes:
    """``head`` with its ``Sec-WebSocket-Protocol`` lines replaced by one naming ``name``."""
    lines = _header_lines(head)
    kept = [ln for ln in lines[1:] if ln.partition(b":")[0].strip().lower() != HEADER or not ln.partition(b":")[1]]
    at = next((i for i, ln in enumerate(kept) if ln == b""), len(kept))
    kept.insert(at, b"Sec-WebSocket-Protocol: " + name.encode())
    return b"\r\n".join([lines[0], *kept])


def rewrite_request(head: bytes) -> tuple[bytes, bool]:
    """(the head to pass to the SDK's server, whether it was renamed).

    Renamed only when the client offers the spec's name and not the SDK's; anything else passes
    as it came (and the SDK's server accepts or refuses it).
    """
    names = offered(head)
    if SDK_NAME in names or SPEC_NAME not in names:
        return head, False
    return _replace_protocol(head, SDK_NAME), True


def rewrite_response(head: bytes) -> bytes:
    """The SDK server's handshake answer with its choice renamed to the spec's name (if it chose)."""
    if SDK_NAME not in offered(head):
        return head
    return _replace_protocol(head, SPEC_NAME)


def _read_head(sock: socket.socket) -> tuple[bytes, bytes]:
    """(the HTTP head up to and with its blank line, the bytes read after it); ValueError if too large."""
    buf = b""
    while b"\r\n\r\n" not in buf:
        if len(buf) > MAX_HEAD:
            raise ValueError(f"a handshake head over {MAX_HEAD} bytes")
        data = sock.recv(4096)
        if not data:
            raise ConnectionError("closed during the handshake")
        buf += data
    end = buf.index(b"\r\n\r\n") + 4
    return buf[:end], buf[end:]


def _pump(src: socket.socket, dst: socket.socket) -> None:
    """Copy ``src`` to ``dst`` until either closes; then close both ways."""
    try:
        while data := src.recv(CHUNK):
            dst.sendall(data)
    except OSError:
        pass
    for s in (src, dst):
        try:
            s.shutdown(socket.SHUT_RDWR)
        except OSError:
            pass


class SubprotocolRelay:
    """Binds ``host:port`` (0: any free port); :meth:`start` relays each client to ``127.0.0.1:upstream``.

    Raises :class:`OSError` when the address cannot be bound.
    """

    def __init__(self, host: str, port: int) -> None:
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._listener = socket.create_server((host, port), family=family)
        self._listener.settimeout(0.5)
        self.port: int = self._listener.getsockname()[1]
        self.upstream = 0
        self._stop = threading.Event()
        self._clients = threading.BoundedSemaphore(MAX_CLIENTS)
        self._thread = threading.Thread(target=self._accept_loop, name="helilab-foxglove-relay", daemon=True)

    def start(self, upstream: int) -> None:
        """Accept clients (queued in the listen backlog until now), each relayed to ``upstream``."""
        self.upstream = upstream
        self._thread.start()

    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                conn, _ = self._listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            if not self._clients.acquire(blocking=False):
                conn.close()
                continue
            threading.Thread(target=self._serve, args=(conn,), name="helilab-foxglove-client", daemon=True).start()

    def _serve(self, conn: socket.socket) -> None:
        upstream: socket.socket | None = None
        try:
            conn.settimeout(HANDSHAKE_TIMEOUT_S)
            head, rest = _read_head(conn)
            head, renamed = rewrite_request(head)
            upstream = socket.create_connection(("127.0.0.1", self.upstream), HANDSHAKE_TIMEOUT_S)
            upstream.sendall(head + rest)
            answer, after = _read_head(upstream)
            conn.sendall((rewrite_response(answer) if renamed else answer) + after)
            conn.settimeout(None)
            upstream.settimeout(None)
            back = threading.Thread(target=_pump, args=(upstream, conn), daemon=True)
            back.start()
            _pump(conn, upstream)
            back.join()
        except (OSError, ValueError) as exc:
            log.debug("foxglove client dropped: %s", exc)
        finally:
            for s in (conn, upstream):
                if s is not None:
                    s.close()
            self._clients.release()

    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        if self._thread.is_alive():
            self._thread.join(2.0)

"""A TCP proxy a test puts on a link between two routers, to cut the link and restore it."""

from __future__ import annotations

import socket
import threading


class LinkProxy:
    """Forwards ``listen`` (host, port) to ``upstream``; :meth:`cut` drops every connection and stops
    listening (the routers see the link close), :meth:`restore` listens again; ``stalled`` swallows
    every byte with the connections left open (a cable pulled: only the routers' lease notices)."""

    def __init__(self, listen: tuple[str, int], upstream: tuple[str, int]) -> None:
        self.listen, self.upstream = listen, upstream
        self._conns: list[socket.socket] = []
        self._lock = threading.Lock()
        self._server: socket.socket | None = None
        self.accepted = 0
        self.stalled = False              # a silent link: bytes swallowed, connections left open
        self.restore()

    def restore(self) -> None:
        srv = socket.socket()
        srv.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        srv.bind(self.listen)
        srv.listen(8)
        self._server = srv
        threading.Thread(target=self._accept, args=(srv,), daemon=True).start()

    def _accept(self, srv: socket.socket) -> None:
        while True:
            try:
                down, _ = srv.accept()
            except OSError:
                return
            if srv is not self._server:          # accepted as the link was cut
                down.close()
                return
            try:
                up = socket.create_connection(self.upstream, timeout=2.0)
            except OSError:
                down.close()
                continue
            up.settimeout(None)
            for sock in (down, up):               # as Zenoh's own links: no Nagle delay on small messages
                sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            with self._lock:
                self._conns += [down, up]
                self.accepted += 1
            for a, b in ((down, up), (up, down)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        try:
            while data := src.recv(65536):
                if not self.stalled:
                    dst.sendall(data)
        except OSError:
            pass
        for s in (src, dst):
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass

    def cut(self) -> None:
        srv, self._server = self._server, None
        if srv is not None:
            try:
                srv.shutdown(socket.SHUT_RDWR)       # wakes the accepting thread (close alone does not)
            except OSError:
                pass
            srv.close()
        with self._lock:
            conns, self._conns = self._conns, []
        for s in conns:
            try:
                s.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            s.close()

    def close(self) -> None:
        self.cut()

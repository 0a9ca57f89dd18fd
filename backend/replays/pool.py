"""The replay service's pool: a small fixed set of slots, each a port (and its address) where one
``helilab replay`` of a recording runs with its own console.

A user's replay claims a slot (their previous replay, if any, gives its slot up: one replay a
user); the service fetches the recording into its own folder under a name it makes
(``<rig>-slot<N>.mcap``), then starts ``helilab replay`` as its child, whose console signs its
browsers in and shows the recording to its owner and staff only (:mod:`app.web.watchers`). The
replay stops by itself once nobody has had its console open for the idle limit (``--idle-exit``);
:meth:`ReplaySlots.reap`, called by the service's loop, then frees its slot and deletes its file,
and :meth:`ReplaySlots.close` stops every replay when the service stops. Nothing here touches
the bus: :mod:`backend.replays.service` serves the pool on it.
"""

from __future__ import annotations

import logging
import os
import signal
import subprocess
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable

from backend.bus.keys import REPLAY_PREFIX, check_rig
from backend.launch.processes import child_argv, child_env, options, serving, stop_child

log = logging.getLogger(__name__)

MAX_SLOTS = 16
READY_TIMEOUT_S = 90.0          # a loaded lab machine starts Python (and a console) slowly


@dataclass
class Slot:
    """One replay slot: its number (1..), port and address, and what runs there now."""

    number: int
    port: int
    url: str
    owner: str = ""                         # who holds it ("" free)
    generation: int = 0                     # counts the claims: a stale claim's work is dropped
    proc: subprocess.Popen | None = None
    file: Path | None = None

    @property
    def rig(self) -> str:
        """The replay's rig name on the bus (the lab's ACL lets a replay use ``replay-…`` names only)."""
        return f"{REPLAY_PREFIX}slot{self.number}"


@dataclass(frozen=True)
class ReplaySettings:
    """What each replay is started with: the lab router, the access file, the consoles' address,
    the idle limit, the log level and the addresses a proxy serves the consoles under."""

    connect: tuple[str, ...]
    lab_config: str | None
    host: str = "127.0.0.1"
    idle_s: float = 120.0
    log_level: str = "info"
    public_origins: tuple[str, ...] = ()    # the lab's one address, when a proxy serves the slots


def replay_argv(slot: Slot, file: Path, owner: str, sign_in_at: str, s: ReplaySettings) -> list[str]:
    """``helilab replay``'s command line for ``slot``: paused at the start until its viewer's Play (as
    every replay starts), its console at the slot's port, signing browsers in at the lab rig
    ``sign_in_at``, for ``owner`` (and staff) only."""
    argv = child_argv("helilab", "replay", str(file), "--name", slot.rig, "--port", str(slot.port), "--host", s.host,
                      "--sign-in-at", check_rig(sign_in_at), "--viewer", owner,
                      "--idle-exit", f"{s.idle_s:g}", log_level=s.log_level)
    return argv + options(connect=s.connect, lab_config=s.lab_config, public_origin=s.public_origins)


class ReplaySlots:
    """The pool (see the module text). ``slots``: (port, address) of each; ``folder``: the service's
    own folder for the fetched recordings; ``launch``: starts a replay from its argv (a test's own)."""

    def __init__(self, slots: list[tuple[int, str]], folder: Path, settings: ReplaySettings,
                 launch: Callable[[list[str]], subprocess.Popen] | None = None) -> None:
        if len(slots) > MAX_SLOTS:
            raise ValueError(f"at most {MAX_SLOTS} replay slots, got {len(slots)}")
        self.slots = [Slot(i + 1, int(port), url) for i, (port, url) in enumerate(slots)]
        self.folder, self.settings = Path(folder), settings
        self.launch = launch or (lambda argv: subprocess.Popen(argv, env=child_env()))   # dies with the service
        self._lock = threading.Lock()
        self._starting: set[str] = set()         # users whose replay is being started now
        # a start fetches a recording and waits for a console (a minute or more on a loaded machine):
        # on threads of its own, never Zenoh's, which serve the other requests
        self._starter = ThreadPoolExecutor(max_workers=2, thread_name_prefix="helilab-replay")
        if self.slots:
            self.folder.mkdir(parents=True, exist_ok=True, mode=0o700)
            for old in self.folder.glob("*-slot*.mcap"):       # left by a service that was killed
                if old.is_file() and not old.is_symlink():
                    old.unlink()

    def submit(self, owner: str, start: Callable[..., None], *args: Any) -> bool:
        """Run ``start(*args)``, one user's replay start, on the replays' own threads; False (nothing
        run) while that user's previous start still runs. What it raises is logged, never lost. What
        it returns, if callable, runs once the user may start again (the start's last word: whoever
        hears it may ask at once)."""
        with self._lock:
            if owner in self._starting:
                return False
            self._starting.add(owner)

        def run() -> None:
            last = None
            try:
                last = start(*args)
            except Exception:                    # noqa: BLE001: the start's own fault, said in the log
                log.exception("the replay start of %s failed", owner)
            finally:
                with self._lock:
                    self._starting.discard(owner)
            if callable(last):
                last()

        self._starter.submit(run)
        return True

    def claim(self, owner: str) -> tuple[Slot, int, bool] | None:
        """A slot for ``owner``: the one they hold (its replay stopped: one a user), else a free one,
        else None (all busy). Returns (slot, generation of this claim, whether it replaced theirs)."""
        with self._lock:
            slot = next((s for s in self.slots if s.owner == owner), None)
            replaced = slot is not None
            if slot is None:
                slot = next((s for s in self.slots if not s.owner), None)
            if slot is None:
                return None
            proc, file = slot.proc, slot.file
            slot.owner, slot.proc, slot.file = owner, None, None
            slot.generation += 1
            gen = slot.generation
        self._end(proc, file)
        return slot, gen, replaced

    def start(self, slot: Slot, gen: int, rig: str, content: bytes) -> bool:
        """Write the recording ``content`` (of the lab rig ``rig``) to the slot's file and start its
        replay; False when the claim was given up meanwhile (nothing started)."""
        path = self.folder / f"{check_rig(rig)}-slot{slot.number}.mcap"
        with self._lock:
            if slot.generation != gen:
                return False
            owner = slot.owner
        if path.is_symlink() or path.exists():
            path.unlink()                        # this slot's previous file (its replay has stopped)
        fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
        with os.fdopen(fd, "wb") as fh:
            fh.write(content)
        proc = self.launch(replay_argv(slot, path, owner, rig, self.settings))
        with self._lock:
            if slot.generation == gen:
                slot.proc, slot.file = proc, path
                log.info("replay %d of %s for %s at %s", slot.number, path.name, owner, slot.url)
                return True
        self._end(proc, path)                    # given up while it started
        return False

    def running(self, slot: Slot, gen: int) -> bool:
        """Whether this claim's replay still runs (or is being started)."""
        with self._lock:
            return slot.generation == gen and bool(slot.owner) and (slot.proc is None or slot.proc.poll() is None)

    def wait_ready(self, slot: Slot, gen: int, timeout: float = READY_TIMEOUT_S,
                   closed: Callable[[], bool] = lambda: False) -> bool:
        """Wait until the slot's replay console serves (polled on its own port); False when its
        replay stopped, the claim moved on, ``closed()`` or ``timeout``."""
        host = self.settings.host if self.settings.host not in ("0.0.0.0", "::", "") else "127.0.0.1"
        probe = f"http://{'[' + host + ']' if ':' in host else host}:{slot.port}"
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not closed():
            if not self.running(slot, gen):
                return False
            if serving(probe):
                return True
            time.sleep(0.2)
        return False

    def release(self, slot: Slot, gen: int) -> None:
        """Give this claim's slot up: its replay stopped, its file deleted."""
        with self._lock:
            if slot.generation != gen or not slot.owner:
                return
            proc, file = slot.proc, slot.file
            slot.owner, slot.proc, slot.file = "", None, None
        self._end(proc, file)

    def reap(self) -> list[Slot]:
        """Free the slots whose replay has stopped (its console was left alone, or failed); the freed."""
        freed: list[tuple[Slot, Any, Path | None]] = []
        with self._lock:
            for s in self.slots:
                if s.owner and s.proc is not None and s.proc.poll() is not None:
                    freed.append((s, s.proc, s.file))
                    log.info("replay %d of %s ended (exit code %s)", s.number, s.owner, s.proc.returncode)
                    s.owner, s.proc, s.file = "", None, None
        for _, proc, file in freed:
            self._end(proc, file)
        return [s for s, _, _ in freed]

    def stop(self, number: int, gen: int, owner: str) -> bool:
        """Stop ``owner``'s replay in slot ``number`` (1..) of the claim ``gen``; False (nothing stopped)
        unless that claim is theirs."""
        slot = self.slots[number - 1] if 1 <= number <= len(self.slots) else None
        with self._lock:
            if slot is None or slot.generation != gen or slot.owner != owner or not owner:
                return False
        self.release(slot, gen)
        return True

    def table(self) -> list[dict[str, Any]]:
        """Each slot as the service lists it: its number, address, holder ("" free) and claim."""
        with self._lock:
            return [{"slot": s.number, "url": s.url, "owner": s.owner, "claim": s.generation} for s in self.slots]

    def busy(self) -> int:
        """How many slots are held."""
        with self._lock:
            return sum(1 for s in self.slots if s.owner)

    def close(self) -> None:
        """Stop every replay (all signalled at once, then each awaited) and delete their files."""
        self._starter.shutdown(wait=False, cancel_futures=True)
        with self._lock:
            ending = [(s.proc, s.file) for s in self.slots if s.owner]
            for s in self.slots:
                s.owner, s.proc, s.file = "", None, None
                s.generation += 1
        for proc, _ in ending:
            if proc is not None and proc.poll() is None:
                proc.send_signal(signal.SIGINT)  # the replay stops its console and ends
        for proc, file in ending:
            self._end(proc, file)

    @staticmethod
    def _end(proc: subprocess.Popen | None, file: Path | None) -> None:
        if proc is not None:
            stop_child(proc)
        if file is not None:
            try:
                file.unlink()
            except FileNotFoundError:
                pass

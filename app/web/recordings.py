"""My recordings: the sessions recorded under this user's own leases (a TA's: all), downloaded
from the browser as MCAP, CSV or MAT.

The recorder lists and serves its files over the bus (``backend.bus.record_files``); the console
filters the list by the signed-in user and serves only files of that list, whatever a page asks.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Iterable
from typing import Any

import viser

from app.web.roles import Account

log = logging.getLogger(__name__)

try:
    from backend.bus import record_files
except ImportError:            # a recorder without the file service: the panel says so
    record_files = None

FORMATS = ("mcap", "csv", "mat")
MAX_DOWNLOAD = 512 * 2**20
NONE = "(none)"


def mine(files: list[dict[str, Any]], account: Account | None) -> list[dict[str, Any]]:
    """The files ``account`` may download: its own leases' (by ``operator``), all for staff and open labs."""
    ok = [f for f in files if isinstance(f, dict) and isinstance(f.get("name"), str)]
    if account is None or account.staff:
        return ok
    return [f for f in ok if f.get("operator") == account.name]


def download_name(name: str, fmt: str, content: bytes) -> str:
    """``<stem>.<fmt>``; CSV comes as a zip of one file per channel when the recorder sends one."""
    stem = name[:-5] if name.endswith(".mcap") else name
    ext = "zip" if fmt == "csv" and content[:2] == b"PK" else fmt
    return f"{stem}.{ext}"


def describe(f: dict[str, Any]) -> str:
    try:
        when = time.strftime("%Y-%m-%d %H:%M", time.localtime(float(f.get("start", 0))))
        return (f"{f['name']}: {when}, {float(f.get('duration_s', 0)):.0f} s, "
                f"{float(f.get('size', 0)) / 1e6:.1f} MB, by {str(f.get('operator') or '?')[:40]}")
    except (TypeError, ValueError, OverflowError, OSError):
        return str(f.get("name"))[:120]


class OwnNames:
    """Which of the recorder's file names one browser's user may see (the recorder's status names
    every file; a student sees only those of their own leases, staff and an open console all).

    :meth:`visible` filters at once by what is known and, when the names changed, asks the
    recorder's listing again on the pool (one request at a time); the next refresh shows it.
    """

    def __init__(self, link: Any, pool: Any, account: Account | None) -> None:
        self.link, self.pool, self.account = link, pool, account
        self._own: frozenset[str] = frozenset()
        self._asked: tuple[str, ...] | None = None
        self._busy = threading.Lock()

    def visible(self, names: Iterable[str]) -> list[str]:
        """``names`` (in order) that this user may see."""
        names = [n for n in names if isinstance(n, str)]
        if self.account is None or self.account.staff:
            return names
        if tuple(names) != self._asked and record_files is not None and self._busy.acquire(blocking=False):
            self._asked = tuple(names)
            self.pool.submit(self._load)
        return [n for n in names if n in self._own]

    def _load(self) -> None:
        try:
            files = record_files.list_files(self.link.session, self.link.rig, timeout=5.0)
            self._own = frozenset(f["name"] for f in mine(files, self.account))
        except (ValueError, TimeoutError) as exc:
            log.info("no recordings listed for %s: %s", self.account.name if self.account else "?", exc)
            self._asked = None               # asked again at the next refresh
        finally:
            self._busy.release()


class RecordingsPanel:
    """The "Recordings" folder of one browser: Refresh, pick a file, download it in a format."""

    def __init__(self, client: viser.ClientHandle, link: Any, pool: Any, account: Account | None) -> None:
        self.client, self.link, self.pool, self.account = client, link, pool, account
        self.files: dict[str, dict[str, Any]] = {}
        gui = client.gui
        self.folder = gui.add_folder("Recordings", order=6, expand_by_default=False)
        with self.folder:
            refresh = gui.add_button("Refresh list")
            refresh.on_click(lambda _: self.pool.submit(self.load))
            self.pick = gui.add_dropdown("File", options=(NONE,), initial_value=NONE)
            self.about = gui.add_markdown("")
            self.pick.on_update(lambda _: self._about())
            fmt = gui.add_button_group("Download", options=tuple(f.upper() for f in FORMATS))
            fmt.on_click(lambda ev: self.pool.submit(self.download, self.pick.value, ev.target.value.lower()))
            self.message = gui.add_markdown("")

    def _about(self) -> None:
        f = self.files.get(self.pick.value)
        self.about.content = describe(f) if f else ""

    def load(self) -> None:
        """Ask the recorder for its files and keep this user's (pool thread)."""
        if record_files is None:
            self.message.content = "this lab's recorder does not list its files yet"
            return
        try:
            files = mine(record_files.list_files(self.link.session, self.link.rig, timeout=5.0), self.account)
        except (ValueError, TimeoutError) as exc:
            self.message.content = f"no list: {str(exc)[:200]}"
            return
        self.files = {f["name"]: f for f in files}
        names = tuple(self.files) or (NONE,)
        self.pick.options = names
        self.pick.value = names[-1]
        self.message.content = f"{len(files)} recording(s)" + ("" if self.account is None or self.account.staff
                                                               else " made under your leases")
        self._about()

    def download(self, name: str, fmt: str) -> None:
        """Send ``name`` in ``fmt`` to this browser, if it is one of this user's files (pool thread)."""
        if fmt not in FORMATS or name not in self.files or record_files is None:
            self.message.content = "pick one of your recordings first"
            return
        self.message.content = f"fetching {name} as {fmt.upper()} ..."
        try:
            content = record_files.fetch_file(self.link.session, self.link.rig, name, fmt, max_bytes=MAX_DOWNLOAD)
        except (ValueError, TimeoutError) as exc:
            self.message.content = f"download failed: {str(exc)[:200]}"
            return
        self.client.send_file_download(download_name(name, fmt, content), content, save_immediately=True)
        self.message.content = f"sent {download_name(name, fmt, content)} ({len(content) / 1e6:.1f} MB)"

    def remove(self) -> None:
        self.folder.remove()

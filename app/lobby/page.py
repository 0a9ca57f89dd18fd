"""One signed-in browser's lobby: the rig cards and their filter, the TA overview, the recordings.

Built only after the browser signed in (a page that never signs in has none of it, and so
receives no rig state). A recording of the list may also be replayed in a console of its own,
started by the lab's replay service (:mod:`app.lobby.replays` asks it), which only this user and
staff may watch. GUI callbacks only hand work to the pool; every action is checked here
against the account (a student's forged click on a TA button does nothing) and again by the
lease authority from the session token.
"""

from __future__ import annotations

import html
import logging
import time
from typing import Any, Callable

import viser

from app.lobby.state import FILTERS, RigView, card_html, matches, overview_html
from app.web.recordings import FORMATS, MAX_DOWNLOAD, download_name
from app.web.roles import Account
from app.web.ta import EXTEND_S, audit_table

log = logging.getLogger(__name__)

try:
    from backend.bus import record_files
except ImportError:            # pragma: no cover - the recorder's file service is part of the bus layer
    record_files = None

LEASE_ACTIONS = ("Kill", "End", "Extend 5 min", "Hand to next", "Clear")   # Clear: a quarantined rig
NONE = "(none)"
SAID_AS_IS = ("busy", "starting", "console")      # the replay service's refusals a user reads as they are


def recording_label(r: dict[str, Any]) -> str:
    return f"{str(r.get('rig', ''))[:40]}/{str(r.get('file', ''))[:120]}"


class RigCard:
    """One rig's folder on one page: the card and its queue buttons."""

    def __init__(self, gui: Any, rig: str, order: float, on_queue: Callable[[str, str], None]) -> None:
        self.rig = rig
        self.folder = gui.add_folder(rig, order=order)
        with self.folder:
            self.html = gui.add_html("")
            buttons = gui.add_button_group(f"Queue {rig}", options=("Join queue", "Leave queue"))
            buttons.on_click(lambda ev: on_queue(rig, "join" if ev.target.value == "Join queue" else "leave"))
        self.shown = ""
        self.visible = True

    def show(self, content: str, visible: bool) -> None:
        if content != self.shown:
            self.html.content = self.shown = content
        if visible != self.visible:
            self.folder.visible = self.visible = visible


class LobbyPage:
    """The signed-in lobby of one browser. ``lab`` is the :class:`~app.lobby.LabLink`."""

    def __init__(self, client: viser.ClientHandle, account: Account, lab: Any, pool: Any, rigs: list[str],
                 sign_out: Callable[[], None], replays: Any = None) -> None:
        self.client, self.account, self.lab, self.pool = client, account, lab, pool
        self.replays = replays                              # the lab's replay service (ReplayDesk), or None
        self.replay: tuple[int, int, float] | None = None   # this page's replay: (slot, claim, when it was ready)
        self.starting = False                               # this page's replay start runs
        self.play: Any = None
        self.filter = "all"
        self.closed = False
        self.recordings: dict[str, dict[str, Any]] = {}
        gui = client.gui
        self.head = gui.add_markdown(f"**helilab lobby** · signed in as {account.name} ({account.role})", order=-100)
        self.handles: list[Any] = [self.head]
        out = gui.add_button("Sign out", order=-99)
        out.on_click(lambda _: pool.submit(sign_out))
        show = gui.add_button_group("Show", options=tuple(f.capitalize() for f in FILTERS), order=-98)
        show.on_click(lambda ev: self.set_filter(ev.target.value.lower()))
        self.shown_filter = gui.add_markdown("showing all rigs", order=-97)
        self.message = gui.add_markdown("", order=-96)
        self.handles += [out, show, self.shown_filter, self.message]
        self.cards = {r: RigCard(gui, r, i, self._queue) for i, r in enumerate(rigs)}
        self.handles += [c.folder for c in self.cards.values()]
        self.overview = self.audit = None
        self._audit_seq = -1
        if account.staff:
            self._build_overview(gui, rigs)
        self._build_recordings(gui)

    # --- the cards ----------------------------------------------------------------------
    def set_filter(self, which: str) -> None:
        if which in FILTERS:
            self.filter = which
            self.shown_filter.content = f"showing {which} rigs"

    def _queue(self, rig: str, do: str) -> None:
        self.pool.submit(self.queue, rig, do)

    def queue(self, rig: str, do: str) -> None:
        """Join or leave ``rig``'s queue (pool thread)."""
        if do not in ("join", "leave") or rig not in self.cards:
            return
        reply = self.lab.request(rig, self.account.token, do)
        if reply.get("ok"):
            place = reply.get("place")
            self.message.content = (f"{rig}: " + ("you left the queue" if do == "leave" else
                                    "the rig is yours: open its console within a minute" if reply.get("lease", {}).get("operator")
                                    == self.account.name else f"you are number {place} in the queue"))
        else:
            self.message.content = f"{rig}: refused: {str((reply.get('error') or {}).get('message', ''))[:200]}"

    def refresh(self, views: list[RigView], audit: tuple[int, list[dict[str, Any]]]) -> None:
        """Draw this frame's state (the lobby's loop thread)."""
        if self.closed:
            return
        self._refresh_replay()
        me = self.account.name
        with self.client.atomic():
            for v in views:
                card = self.cards.get(v.rig)
                if card is not None:
                    card.show(card_html(v, me), matches(v, self.filter, me))
            if self.overview is not None:
                content = overview_html(views)
                if content != self.overview.content:
                    self.overview.content = content
                seq, entries = audit
                if seq != self._audit_seq:
                    self._audit_seq = seq
                    self.audit.content = audit_table(entries, limit=20)

    def _refresh_replay(self) -> None:
        """The Replay button once the service says there are slots; this page's replay ended."""
        if self.play is not None and self.play.visible != (self.replays.slots > 0):
            self.play.visible = self.replays.slots > 0
        if self.replay is not None and self.replays.ended(*self.replay):
            self.replay = None
            self.replay_link.content = ""
            self.rec_message.content = "the replay has ended (nobody had its console open)"

    # --- the TA overview ----------------------------------------------------------------
    def _build_overview(self, gui: Any, rigs: list[str]) -> None:
        self.ta_folder = gui.add_folder("Teaching assistant: all rigs", order=-90)
        with self.ta_folder:
            self.overview = gui.add_html("")
            kill_all = gui.add_button("KILL ALL", color="red")
            kill_all.on_click(lambda _: self.pool.submit(self.kill_all))
            for rig in rigs:
                row = gui.add_button_group(f"{rig} lease", options=LEASE_ACTIONS)
                row.on_click(lambda ev, rig=rig: self.pool.submit(self.lease_action, rig, ev.target.value))
            self.ta_message = gui.add_markdown("")
            gui.add_markdown("**Audit trail** (live)")
            self.audit = gui.add_html("<div>no entries</div>")
        self.handles.append(self.ta_folder)

    def _staff(self) -> bool:
        if not self.account.staff:
            log.warning("a TA action from %s (%s) was refused", self.account.name, self.account.role)
        return self.account.staff

    def kill_all(self) -> None:
        """Kill every rig at once (pool thread): the kills first, then the audit requests."""
        if not self._staff():
            return
        rigs = list(self.cards)
        for rig in rigs:
            self.lab.kill(rig)
        for rig in rigs:
            self.lab.request(rig, self.account.token, "kill")
        self.ta_message.content = f"killed {len(rigs)} rigs: {', '.join(rigs)}"

    def lease_action(self, rig: str, which: str) -> None:
        """Kill, end, extend, hand ``rig`` to the next in its queue, or clear its quarantine (pool thread)."""
        if not self._staff() or rig not in self.cards or which not in LEASE_ACTIONS:
            return
        token = self.account.token
        if which == "Kill":
            self.lab.kill(rig)
            reply, done = self.lab.request(rig, token, "kill"), f"{rig} killed"
        elif which == "End":
            reply, done = self.lab.request(rig, token, "end"), f"{rig}: lease ended, the rig lands"
        elif which == "Extend 5 min":
            reply, done = self.lab.request(rig, token, "extend", seconds=EXTEND_S), f"{rig}: lease extended by 5 min"
        elif which == "Clear":
            reply, done = self.lab.request(rig, token, "clear"), f"{rig} cleared: it is offered again"
        else:
            queue = self.lab.queue_of(rig)
            if not queue:
                self.ta_message.content = f"{rig}: nobody is queued"
                return
            reply = self.lab.request(rig, token, "hand_to", user=queue[0])
            done = f"{rig} goes to {queue[0]} once it has landed and passed its check"
        err = reply.get("error") or {}
        self.ta_message.content = done if reply.get("ok") else f"{rig}: refused: {str(err.get('message', ''))[:200]}"

    # --- recordings ---------------------------------------------------------------------
    def _build_recordings(self, gui: Any) -> None:
        folder = gui.add_folder("Recordings", order=100, expand_by_default=False)
        with folder:
            refresh = gui.add_button("Refresh recordings")
            refresh.on_click(lambda _: self.pool.submit(self.load_recordings))
            self.pick = gui.add_dropdown("Recording", options=(NONE,), initial_value=NONE)
            fmt = gui.add_button_group("Download as", options=tuple(f.upper() for f in FORMATS))
            fmt.on_click(lambda ev: self.pool.submit(self.download, self.pick.value, ev.target.value.lower()))
            if self.replays is not None:                 # shown once the replay service says it has slots
                self.play = gui.add_button("Replay", hint="play it in a console of its own, for you (and the TAs) only",
                                           visible=self.replays.slots > 0)
                self.play.on_click(lambda _: self.pool.submit(self.ask_replay, self.pick.value))
            self.rec_message = gui.add_markdown("")
            self.replay_link = gui.add_html("")
        self.handles.append(folder)

    def load_recordings(self) -> None:
        """The lab index's sessions this user may see (the lease authority filters by role; pool thread)."""
        reply = self.lab.request(next(iter(self.cards)), self.account.token, "recordings")
        if not reply.get("ok"):
            self.rec_message.content = f"no list: {str((reply.get('error') or {}).get('message', ''))[:200]}"
            return
        rows = [r for r in reply.get("recordings") or [] if isinstance(r, dict) and r.get("rig") in self.cards
                and isinstance(r.get("file"), str)]
        if not self.account.staff:              # the authority's filter, held here too
            rows = [r for r in rows if r.get("operator") == self.account.name]
        self.recordings = {recording_label(r): r for r in rows}
        names = tuple(self.recordings) or (NONE,)
        self.pick.options = names
        self.pick.value = names[0]
        self.rec_message.content = f"{len(rows)} recording(s)" + ("" if self.account.staff else
                                                                  " made under your leases")

    def download(self, label: str, fmt: str) -> None:
        """Send one of this user's listed recordings to the browser (pool thread)."""
        r = self.recordings.get(label)
        if r is None or fmt not in FORMATS or record_files is None:
            self.rec_message.content = "pick one of your recordings first"
            return
        self.rec_message.content = f"fetching {label} as {fmt.upper()} ..."
        try:
            content = record_files.fetch_file(self.lab.session, r["rig"], r["file"], fmt, max_bytes=MAX_DOWNLOAD)
        except (ValueError, TimeoutError) as exc:
            self.rec_message.content = f"download failed: {str(exc)[:200]}"
            return
        name = download_name(r["file"], fmt, content)
        self.client.send_file_download(name, content, save_immediately=True)
        self.rec_message.content = f"sent {name} ({len(content) / 1e6:.1f} MB)"

    def ask_replay(self, label: str) -> None:
        """Replay was pressed (pool thread): its start runs on the replay desk's own threads, one at a
        time for a page (and for a user: the service refuses a second while the first starts)."""
        if self.replays is None:
            return
        if self.starting:
            self.rec_message.content = "your replay is being started: wait for its link"
            return
        self.starting = True
        self.replays.submit(self.start_replay, label)

    def start_replay(self, label: str) -> None:
        """Ask the replay service to replay one of this user's listed recordings (a thread of the
        desk's), say how it goes and link to its console once it serves."""
        try:
            r = self.recordings.get(label)
            rig = next((k for k in self.cards if r is not None and k == r.get("rig")), None)
            if r is None or rig is None or self.replays is None:
                self.rec_message.content = "pick one of your recordings first"
                return
            final = self.replays.start(self.account.name, self.account.token, rig, r["file"],
                                       lambda reply: self._replay_progress(label, reply), closed=lambda: self.closed)
            if not self.closed:
                self._replay_said(label, final)
        finally:
            self.starting = False

    def _replay_progress(self, label: str, reply: dict[str, Any]) -> None:
        if reply.get("state") == "fetching":
            self.replay = None                           # a previous replay of this page's is replaced
            self.replay_link.content = ""
            self.rec_message.content = f"fetching {label} for its replay ..." + (
                " (your previous replay was stopped)" if reply.get("replaced") else "")
        elif reply.get("state") == "starting":
            self.rec_message.content = f"starting the replay of {label} ..."

    def _replay_said(self, label: str, final: dict[str, Any]) -> None:
        """The service's last reply: the link to the console, or why there is none."""
        err = final.get("error") if isinstance(final.get("error"), dict) else {}
        code, why = str(err.get("code", "")), str(err.get("message", ""))[:300]
        if not final.get("ok"):
            if code != "moved":                          # the claim moved on meanwhile: nothing to say
                self.rec_message.content = why if code in SAID_AS_IS else f"replay failed: {why[:200]}"
            return
        slot, claim, url = final.get("slot"), final.get("claim"), str(final.get("url", ""))
        if not isinstance(slot, int) or not isinstance(claim, int) or not url.startswith(("http://", "https://")):
            self.rec_message.content = "replay failed: the replay service's answer is not one"
            return
        self.replay = (slot, claim, time.monotonic())
        href = html.escape(url, quote=True)
        self.replay_link.content = (f'<a class="helilab-replay-link" href="{href}" target="_blank" rel="noopener" '
                                    f'style="font:13px sans-serif">Open the replay of {html.escape(label)}</a>')
        idle = final.get("idle_s")
        idle = f"{idle:g}" if isinstance(idle, (int, float)) and not isinstance(idle, bool) else "?"
        self.rec_message.content = (f"the replay is ready (slot {slot}): only you and the TAs may watch it "
                                    "(it asks for your sign-in unless the lab has one address), and it ends once "
                                    f"nobody has had it open for {idle} s")

    def close(self) -> None:
        self.closed = True
        for h in self.handles:
            try:
                h.remove()
            except Exception:          # the browser left meanwhile
                log.debug("handle already gone")

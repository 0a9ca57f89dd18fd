"""The way into the console: a browser that has not signed in gets this form and nothing else.

A page first offers the session token it keeps in its localStorage (``{"resume": token}``);
without one, or when the lease authority no longer knows it, the page gets the form: name and
password, or an invite (the toolkit cannot read the page's address, so the invite link or its
token is pasted). Every answer goes to the lease authority (``access/signin``) over the bus;
the console never opens the lab's database. The token travels only inside the websocket and the
page's storage, never in a URL.
"""

from __future__ import annotations

import logging
import threading
from typing import Any, Callable
from urllib.parse import parse_qs, urlsplit

import viser

from app.web.roles import Account

log = logging.getLogger(__name__)

TOKEN_KEY = "helilab-session"
MAX_NAME, MAX_PASSWORD, MAX_INVITE = 100, 300, 2000


def invite_token(text: str) -> str:
    """The token of a pasted invite: the whole link (``...?invite=TOKEN``) or the token alone."""
    text = text.strip()[:MAX_INVITE]
    if "invite=" in text:
        found = parse_qs(urlsplit(text).query).get("invite") or parse_qs(text.split("?", 1)[-1]).get("invite")
        return found[0].strip() if found else ""
    return text


def signin_body(name: str, password: str, invite: str, client: str) -> dict[str, Any] | str:
    """The ``access/signin`` query for what the form holds, or a message saying what is missing."""
    token = invite_token(invite)
    if token:
        return {"invite": token, "client": client}
    name = name.strip()
    if not name or not password:
        return "enter your name and password (or paste an invite link)"
    if len(name) > MAX_NAME or len(password) > MAX_PASSWORD:
        return "wrong name or password"
    return {"name": name, "password": password, "client": client}


class SignInForm:
    """The form's widgets on one browser (client-scoped)."""

    def __init__(self, client: viser.ClientHandle, on_submit: Callable[[], None]) -> None:
        gui = client.gui
        self.form = gui.add_form("Sign in", order=-200)
        with self.form:
            self.title = gui.add_markdown("**helilab**: sign in to watch or fly the rig")
            self.name = gui.add_text("Name", initial_value="")
            self.password = gui.add_text("Password", initial_value="")
            self.invite = gui.add_text("Invite", initial_value="", hint="paste the invite link you were sent")
            self.button = gui.add_button("Sign in", color="blue")
            self.message = gui.add_markdown("")
            # the toolkit has no password box: the field's characters are drawn as discs
            uuid = self.password._impl.uuid
            self.mask = gui.add_html(f'<style>div:has(> div > * > label[for="{uuid}"]) input '
                                     '{ -webkit-text-security: disc; }</style>')
        self.button.on_click(lambda _: on_submit())
        self.form.on_submit(lambda _: on_submit())

    def say(self, text: str) -> None:
        self.message.content = text

    def remove(self) -> None:
        self.form.remove()


class Gate:
    """One browser's sign-in: resume, the form, and sign-out back to the form.

    ``enter(account)`` builds the signed-in console, ``leave()`` takes it down; both are called
    from pool threads, never from a toolkit callback directly.
    """

    def __init__(self, client: viser.ClientHandle, link: Any, pool: Any, enter: Callable[[Account], None],
                 leave: Callable[[], None]) -> None:
        self.client, self.link, self.pool = client, link, pool
        self.enter, self.leave = enter, leave
        self.account: Account | None = None
        self.form: SignInForm | None = None
        self.closed = False
        self._lock = threading.Lock()
        self._busy = False

    @property
    def who(self) -> str:
        return f"browser {self.client.client_id}"

    def start(self) -> None:
        """Resume the page's stored session, or show the form."""
        try:
            token = self.client.local_storage.get_item(TOKEN_KEY, timeout=5.0)
        except (TimeoutError, RuntimeError):
            token = None
        if token:
            reply = self.link.signin({"resume": str(token)[:200], "client": self.who})
            if reply.get("ok") and reply.get("user"):
                self._signed_in(Account.of(reply["user"], str(token)[:200]))
                return
            if (reply.get("error") or {}).get("code") == "token":       # ended or expired: forget it
                self.client.local_storage.remove_item(TOKEN_KEY)
                self._show_form("your session ended: sign in again")
            else:                     # the lease authority is busy or restarting: the token may still be good
                self._show_form("the lab did not answer: reload the page, or sign in again")
            return
        self._show_form("")

    def _show_form(self, message: str) -> None:
        if self.closed:
            return
        if self.form is None:
            self.form = SignInForm(self.client, lambda: self.pool.submit(self.submit))
        self.form.say(message)

    def submit(self) -> None:
        """The form was sent (pool thread): ask the lease authority."""
        form = self.form
        with self._lock:
            if form is None or self._busy or self.account is not None:
                return
            self._busy = True
        try:
            body = signin_body(form.name.value, form.password.value, form.invite.value, self.who)
            if isinstance(body, str):
                form.say(body)
                return
            form.say("signing in ...")
            reply = self.link.signin(body)
            if not reply.get("ok") or not reply.get("token"):
                err = reply.get("error") or {}
                form.say(str(err.get("message") or "sign-in failed")[:300])
                form.password.value = ""
                return
            token = str(reply["token"])[:200]
            self.client.local_storage.set_item(TOKEN_KEY, token)
            form.password.value = ""
            self._signed_in(Account.of(reply.get("user") or {}, token))
        finally:
            self._busy = False

    def _signed_in(self, account: Account) -> None:
        if self.closed:
            return
        self.account = account
        if self.form is not None:
            self.form.remove()
            self.form = None
        log.info("%s signed in as %s (%s)", self.who, account.name, account.role)
        self.enter(account)

    def sign_out(self) -> None:
        """End the session (pool thread) and return to the form."""
        account, self.account = self.account, None
        if account is None:
            return
        self.leave()            # the lease authority hears the browser go while the token is valid
        self.link.signin({"signout": account.token})
        self.client.local_storage.remove_item(TOKEN_KEY)
        self._show_form("signed out")

    def expired(self) -> None:
        """The lease authority no longer knows this page's token: back to the form."""
        if self.account is None:
            return
        self.account = None
        self.client.local_storage.remove_item(TOKEN_KEY)
        self.leave()
        self._show_form("your session ended: sign in again")

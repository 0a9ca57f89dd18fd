"""Queries on the bus, both sides: the one error reply, asking a queryable, serving one.

=========================  ==================================================================
reply                      what goes back
=========================  ==================================================================
an answer                  a Zenoh reply: the handler's JSON object (``{"ok": true, ...}``),
                           or the bytes and attachment of a :class:`Raw` answer
a refusal                  a Zenoh error reply ``{"ok": false, "error": {"code", "field",
                           "message"}}`` (:func:`error_reply`), its code one of
                           :data:`~backend.errors.CODES`
=========================  ==================================================================

:func:`serve` declares a queryable whose payload is decoded with the bounds of
:func:`~backend.bus.messages.parse_bounded` before its handler sees it; a :class:`LabError` the
handler raises becomes its error reply, anything else is logged and answered ``internal``.
:func:`ask` sends a query and returns the answer's JSON object or raises :class:`LabError`
with the refusal's code, field and message (:class:`NoAnswer`, ``timeout``, when nobody answers);
an asker that reads every reply of a query (a stream of them, or on a callback) decodes each with
:func:`decode_reply`, as :func:`ask` decodes its one.
"""

from __future__ import annotations

import json
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any, Union

import zenoh

from backend.bus.messages import MAX_QUERY_BYTES, MAX_QUERY_DEPTH, MessageError, parse_bounded, to_json
from backend.errors import CODES, LabError

__all__ = ["CODES", "LabError", "NoAnswer", "Raw", "answer", "ask", "ask_sample", "decode_answer", "decode_error",
           "decode_reply", "error_reply", "reply_error",
           "respond", "serve"]

log = logging.getLogger(__name__)
ASK_TIMEOUT_S = 5.0
MAX_REPLY_BYTES = 4 * 2**20      # an answer larger than this is refused (code ``reply``)
MAX_ERROR_BYTES = 16384          # an error reply is read up to this much
MAX_MESSAGE = 2000               # characters of a message, and of a field, an error reply carries
MAX_FIELD = 80


class NoAnswer(LabError):
    """Nobody answered a query in time (or the bus refused to send it)."""

    code = "timeout"


@dataclass(frozen=True)
class Raw:
    """An answer that is not JSON: ``payload`` bytes and an optional ``attachment``."""

    payload: bytes
    attachment: bytes | None = None


Handler = Callable[[dict[str, Any]], Union[dict[str, Any], Raw]]


def error_reply(err: LabError) -> dict[str, Any]:
    """The one error reply: ``{"ok": false, "error": {"code", "field", "message"}}``."""
    return {"ok": False, "error": {"code": str(err.code), "field": str(err.field)[:MAX_FIELD],
                                   "message": str(err.message)[:MAX_MESSAGE]}}


def reply_error(query: zenoh.Query, err: LabError, encoding: zenoh.Encoding | None = None) -> None:
    """Send ``err`` as the Zenoh error reply to ``query``."""
    query.reply_err(to_json(error_reply(err)), encoding=encoding)


def decode_error(data: bytes, who: str) -> LabError:
    """The :class:`LabError` an error reply carries; one that breaks the shape is code ``reply``."""
    try:
        err = json.loads(data[:MAX_ERROR_BYTES])["error"]
        code, message = str(err["code"])[:40], str(err["message"])[:MAX_MESSAGE]
        field = str(err.get("field") or "")[:MAX_FIELD]
    except (ValueError, KeyError, TypeError, AttributeError):
        return LabError(f"{who} sent an error reply that is not JSON: {data[:80]!r}", code="reply")
    return LabError.decoded(code, message, field)


def ask_sample(session: zenoh.Session, key: str, body: dict[str, Any] | None = None,
               timeout: float = ASK_TIMEOUT_S, who: str = "the service") -> zenoh.Sample:
    """The first answer to a query on ``key`` (``body`` as JSON, None: no payload), as a sample.

    Raises
    ------
    LabError
        the refusal's code, field and message; :class:`NoAnswer` (``timeout``) when nothing came
        within ``timeout`` [s], naming ``who``
    """
    if not math.isfinite(timeout) or timeout <= 0:
        raise ValueError(f"timeout must be a positive number of seconds, got {timeout!r}")
    payload = to_json(body) if body is not None else None
    try:
        for reply in session.get(key, payload=payload, timeout=timeout):
            if reply.ok is None:
                raise decode_error(reply.err.payload.to_bytes(), who)
            return reply.ok
    except zenoh.ZError as exc:
        log.warning("%s: %s", key, exc)
        raise NoAnswer(f"{who} could not be asked: {str(exc).split(' at ', 1)[0][:200]}") from None
    raise NoAnswer(f"{who} did not answer")


def decode_answer(data: bytes, who: str = "the service", max_bytes: int = MAX_REPLY_BYTES) -> dict[str, Any]:
    """The JSON object of an answer's payload, or :class:`LabError`: an answer that is no JSON object,
    or larger than ``max_bytes``, is code ``reply``; one that says ``"ok": false`` its own error."""
    if len(data) > max_bytes:
        raise LabError(f"{who} answered {len(data)} bytes, more than {max_bytes}", code="reply")
    try:
        obj = json.loads(data)
    except (ValueError, RecursionError):
        raise LabError(f"{who} answered with something that is not JSON: {data[:80]!r}", code="reply") from None
    if not isinstance(obj, dict):
        raise LabError(f"{who} answered with JSON that is not an object", code="reply")
    if obj.get("ok") is False:
        raise decode_error(data, who)
    return obj


def decode_reply(reply: zenoh.Reply, who: str = "the service", max_bytes: int = MAX_REPLY_BYTES) -> dict[str, Any]:
    """One reply of a query as :func:`ask` reads it (for an asker that reads several, or on a callback):
    an answer's JSON object (:func:`decode_answer`), or the :class:`LabError` an error reply carries."""
    if reply.ok is None:
        raise decode_error(reply.err.payload.to_bytes(), who)
    return decode_answer(reply.ok.payload.to_bytes(), who, max_bytes)


def ask(session: zenoh.Session, key: str, body: dict[str, Any] | None = None, timeout: float = ASK_TIMEOUT_S,
        who: str = "the service", max_bytes: int = MAX_REPLY_BYTES) -> dict[str, Any]:
    """The JSON object answering a query on ``key``, or :class:`LabError` (see :func:`ask_sample`
    and :func:`decode_answer`)."""
    return decode_answer(ask_sample(session, key, body, timeout, who).payload.to_bytes(), who, max_bytes)


def answer(payload: bytes, handler: Handler, what: str, max_bytes: int = MAX_QUERY_BYTES,
           max_depth: int = MAX_QUERY_DEPTH, finite: bool = False) -> tuple[bool, bytes, bytes | None]:
    """The reply to one query payload: (ok, payload, attachment). Never raises.

    The payload is decoded within ``max_bytes`` and ``max_depth`` (``finite`` refuses NaN and
    infinity, :func:`~backend.bus.messages.parse_bounded`); a refusal is ``malformed``, a
    :class:`LabError` of the handler its own code, any other exception ``internal`` (logged).
    """
    # each refusal is encoded inside its except clause: an exception kept past it would hold the
    # query's frame (through its traceback) and so delay the query's end until a garbage collection
    try:
        result = handler(parse_bounded(payload, what, max_bytes, max_depth, finite))
        if isinstance(result, Raw):
            return True, result.payload, result.attachment
        return True, to_json(result), None
    except LabError as exc:
        return False, to_json(error_reply(exc)), None
    except RecursionError:
        return False, to_json(error_reply(MessageError(f"{what}: the request nests too deeply"))), None
    except Exception as exc:  # a reply must always go out
        log.exception("%s request failed", what)
        return False, to_json(error_reply(LabError(f"{type(exc).__name__}: {str(exc)[:200]}", code="internal"))), None


def respond(query: zenoh.Query, handler: Handler, what: str, encoding: zenoh.Encoding | None = None,
            key: str | None = None, **limits: Any) -> None:
    """Answer ``query`` through ``handler`` (:func:`answer`), on ``key`` (default the query's). Never raises."""
    try:
        payload, most = query.payload, limits.get("max_bytes", MAX_QUERY_BYTES)
        if payload is not None and len(payload) > most:       # refused before it is copied
            ok, data, attachment = False, to_json(error_reply(MessageError(
                f"{what}: payload of {len(payload)} bytes exceeds {most}"))), None
        else:
            ok, data, attachment = answer(payload.to_bytes() if payload is not None else b"", handler, what,
                                          **limits)
        if ok:
            query.reply(key or query.key_expr, data, encoding=encoding, attachment=attachment)
        else:
            query.reply_err(data, encoding=encoding)
    except Exception:
        log.exception("could not reply to a %s query", what)


def serve(session: zenoh.Session, key: str, handler: Handler, what: str,
          encoding: zenoh.Encoding | None = None, **limits: Any) -> Any:
    """Declare the queryable ``key`` answered by ``handler`` (:func:`respond`); its handle."""
    def on_query(query: zenoh.Query) -> None:
        try:
            respond(query, handler, what, encoding, key, **limits)
        finally:
            query.drop()          # the reply is final: the asker need not wait for its timeout

    return session.declare_queryable(key, on_query)

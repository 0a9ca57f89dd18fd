"""``helilab backend``: the configuration service, which starts and feeds the loop process.

The service answers the ``config`` and ``design`` queryables: it validates and designs off the
loop (in this process), hands a finished :class:`~backend.lab_design.LabDesign` to the loop,
which swaps it in between two ticks, and replies once the loop says it is applied. A rejected
change replies with the error and leaves the loop flying on its last good design.

It also serves the calibration wizard (``calibration``, :mod:`backend.runtime.calibration`):
its measurements are made here from the loop's telemetry, and a saved calibration's design
reaches the loop exactly as a configuration change does.

Query payloads (JSON): none on ``config`` -> the active configuration and design (a ``set``
there is refused: reads and writes are different keys, so the router can keep writes to the
console); ``{"set": patch}`` on ``config/set`` -> apply, where leases are enforced only with the
lease's ``epoch`` and ``lease`` key; ``{"preview": patch}`` on ``design`` -> design and predicted
step responses, nothing applied. Replies: ``{"ok": true, "config": .., "design": .., "applied_seq": ..}`` or the bus's one
error reply (:mod:`backend.bus.replies`, through ``reply_err``) ``{"ok": false, "error": {"code",
"field", "message"}}``.
"""

from __future__ import annotations

import collections
import logging
import multiprocessing as mp
import signal
import threading
import time
from dataclasses import replace
from typing import Any

import zenoh

from backend.bus import keys
from backend.bus.commands import LEASE_KEY_SUFFIX, LeaseCheck
from backend.bus.design_wire import design_to_dict
from backend.bus.messages import MessageError, encoding, to_json
from backend.bus.replies import LabError, answer, serve
from backend.bus.session import open_session
from backend.control.config import ConfigError, LabConfig
from backend.control.designs import DesignCache, LabDesign, design_lab
from backend.control.predict import step_responses
from backend.runtime.calibration import Calibrator
from backend.runtime.intake import CommandIntake
from backend.runtime.outbox import Outbox
from backend.runtime.process import loop_main
from backend.runtime.shm import Block
from backend.runtime.spec import LoopSpec
from plant.params import HeliParams

log = logging.getLogger(__name__)
APPLY_TIMEOUT_S = 2.0
LOOP_START_S = 60.0          # the loop process imports and builds its plant: slow on a loaded machine
PREVIEWS_KEPT = 16
REPLY_ENCODING = encoding("json", "ConfigReply")
CALIBRATION_ENCODING = encoding("json", "CalibrationReply")
REPORT_CONFIG = LabConfig().to_dict()     # "Reset to report": the report's values


class ConfigService:
    """Owns the active design; designs requested changes and hands them to the loop."""

    def __init__(self, design: LabDesign, control: Any, measurement_var: Any, publish_change: Any) -> None:
        self.design, self.control = design, control
        self.measurement_var, self.publish_change = measurement_var, publish_change
        self._lock = threading.Lock()
        self._request = 0
        self._sent: dict[int, LabDesign] = {}   # designs handed to the loop, by request
        self.cache = DesignCache()
        # configurations previewed lately -> (design, its reply): Apply after a preview designs nothing
        self._previewed: collections.OrderedDict[LabConfig, tuple[LabDesign, dict[str, Any]]] = \
            collections.OrderedDict()
        self._previews_lock = threading.Lock()
        self.version = 0
        self.lease: LeaseCheck | None = None    # set (fed by access/lease) where leases are enforced

    def current(self) -> dict[str, Any]:
        d = self.design
        return {"ok": True, "version": self.version, "config": d.config.to_dict(),
                "design": design_to_dict(d), "step": step_responses(d, d.config.mode), "report": REPORT_CONFIG}

    def _designed(self, patch: Any) -> tuple[LabDesign, dict[str, Any]]:
        """The design of ``patch`` on the active configuration, and its wire form (reused if previewed)."""
        if not isinstance(patch, dict):
            raise ConfigError("set", "the patch must be a JSON object")
        cfg = self.design.config.updated(patch)
        if cfg.rate_hz != self.design.config.rate_hz:
            raise ConfigError("rate_hz", "the loop rate is fixed while the loop runs; restart to change it")
        with self._previews_lock:
            hit = self._previewed.get(cfg)
            if hit is not None:
                self._previewed.move_to_end(cfg)
                return hit
        d = design_lab(self.design.params, cfg, self.measurement_var, self.cache)
        wire = {"config": cfg.to_dict(), "design": design_to_dict(d), "step": step_responses(d, cfg.mode)}
        to_json(wire)      # a design that cannot be sent is a bug: found here, before anything is applied
        with self._previews_lock:
            self._previewed[cfg] = (d, wire)
            while len(self._previewed) > PREVIEWS_KEPT:
                self._previewed.popitem(last=False)
        return d, wire

    def preview(self, patch: Any) -> dict[str, Any]:
        _, wire = self._designed(patch)
        return {"ok": True, **wire}

    def apply(self, patch: Any) -> dict[str, Any]:
        """Design, hand to the loop, wait for it to be applied (raises on a bad patch)."""
        with self._lock:
            self._catch_up()
            d, wire = self._designed(patch)
            return self._install(d, wire, patch)

    def design_for(self, params: HeliParams) -> LabDesign:
        """The active configuration designed for another rig (a calibration's), off the loop."""
        return design_lab(params, self.design.config, self.measurement_var, self.cache)

    def install(self, design: LabDesign, patch: dict[str, Any]) -> dict[str, Any]:
        """Hand a finished design (a recalibrated rig) to the loop and wait for it, as :meth:`apply`."""
        wire = {"config": design.config.to_dict(), "design": design_to_dict(design),
                "step": step_responses(design, design.config.mode)}
        to_json(wire)
        with self._lock:
            self._catch_up()
            with self._previews_lock:
                self._previewed.clear()          # previews were designed for the rig as it was
            return self._install(design, wire, patch)

    def loop_request(self, kind: str) -> tuple[str, int, Any]:
        """Ask the loop for ``kind`` between two ticks (``zero``); its reply ``(kind, seq, message)``."""
        with self._lock:
            self._catch_up()
            self._request += 1
            req = self._request
            self.control.send((kind, req))
            deadline = time.monotonic() + APPLY_TIMEOUT_S
            while time.monotonic() < deadline:
                if self.control.poll(max(0.0, deadline - time.monotonic())):
                    got_kind, got, value = self.control.recv()
                    if self._follow(got_kind, got, value):
                        continue
                    if got == req:
                        return (got_kind, value if got_kind != "refused" else -1,
                                value if got_kind == "refused" else "")
            return ("refused", -1, "the loop did not answer in time")

    def _catch_up(self) -> None:
        while self.control.poll(0):          # late acknowledgements first: patch what flies
            self._follow(*self.control.recv())

    def _install(self, d: LabDesign, wire: dict[str, Any], patch: Any) -> dict[str, Any]:
        self._request += 1
        req = self._request
        self._sent[req] = d
        self.control.send(("design", d, req))
        deadline = time.monotonic() + APPLY_TIMEOUT_S
        while time.monotonic() < deadline:
            if self.control.poll(max(0.0, deadline - time.monotonic())):
                kind, got, seq = self.control.recv()
                if self._follow(kind, got, seq) and got == req:
                    out = {"ok": True, "version": self.version, **wire, "report": REPORT_CONFIG,
                           "applied_seq": seq}
                    self.publish_change({"version": self.version, "applied_seq": seq,
                                         "patch": patch, **wire, "report": REPORT_CONFIG})
                    return out
        raise LabError("the loop did not apply the design in time", code="timeout")

    def _follow(self, kind: str, got: Any, seq: int) -> bool:
        """Take the loop's acknowledgement of request ``got``: the service's design follows what
        the loop flies, even when the acknowledgement came after its request timed out."""
        if kind != "applied" or got not in self._sent:
            return False
        self.design = self._sent.pop(got)
        self.version += 1
        return True

    def request(self, body: dict[str, Any], kind: str) -> dict[str, Any]:
        """The reply to one decoded query on ``kind`` (``config``, ``config/set`` or ``design``);
        raises :class:`LabError` for a refusal (nothing applied)."""
        if kind == "design":
            return self.preview(body.get("preview", body.get("set", {})))
        if kind == "config/set":
            return self.set(body)
        if "set" in body:
            raise MessageError("config: a read, never a change: send {'set': patch} to config/set "
                               "(the lease holder's console does)", "set")
        if not body:
            return self.current()
        raise MessageError(f"config: expected {{}}, got keys {sorted(body)[:8]}")

    def set(self, body: dict[str, Any]) -> dict[str, Any]:
        """``config/set``: ``{"set": patch}``, with the lease's ``epoch`` and ``lease`` key where enforced."""
        extra = set(body) - {"set", "epoch", "lease"}
        if "set" not in body or extra:
            raise MessageError(f"config/set: expected {{'set': patch, 'epoch', 'lease'}}, got keys {sorted(body)[:8]}")
        why = self.lease.refusal(body.get("epoch"), body.get("lease")) if self.lease is not None else ""
        if why:
            raise LabError(f"only the holder of the rig's lease may change its configuration: {why}", "lease",
                           "no_lease")
        return self.apply(body["set"])

    def answer(self, payload: bytes, kind: str = "config") -> tuple[bool, bytes]:
        """The reply to one query payload on ``kind`` (see :meth:`request`): (ok, JSON bytes). Never raises.

        Bad input gets its documented code (``malformed`` for a payload that is not a bounded
        JSON object); ``internal`` is left for bugs, and then nothing was applied.
        """
        ok, data, _ = answer(payload, lambda body: self.request(body, kind), "config")
        return ok, data


def answer_calibration(calibrator: Calibrator, payload: bytes) -> tuple[bool, bytes]:
    """The reply to one calibration request: (ok, JSON bytes). Never raises."""
    ok, data, _ = answer(payload, calibrator.answer, "calibration")
    return ok, data


def serve_config(session: zenoh.Session, k: keys.RigKeys, service: ConfigService) -> tuple[Any, ...]:
    """The rig's ``config`` (read), ``config/set`` (apply) and ``design`` (preview) queryables,
    answered by ``service``."""
    return tuple(serve(session, key, lambda body, kind=kind: service.request(body, kind), "config", REPLY_ENCODING)
                 for key, kind in ((k.config, "config"), (k.config_set, "config/set"), (k.design, "design")))


def run_backend(spec: LoopSpec, measurement_var: Any, stop: threading.Event | None = None) -> int:
    """Start the loop process and serve configuration until SIGINT/SIGTERM or ``stop``.

    The service owns the loop's shared memory: it takes in the commands (:class:`CommandIntake`),
    drains what the loop publishes onto the bus (:class:`Outbox`) and holds the rig's ``alive``
    token while the loop runs.
    """
    stop = stop or threading.Event()
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.set())
    block = Block.create(spec.rig)
    proc, parent, priority = start_loop(replace(spec, shm_path=str(block.path)), block)
    with open_session(spec.mode, spec.listen, spec.connect, spec.auth) as session:
        k = keys.RigKeys(spec.rig)
        changed = session.declare_publisher(k.config_changed, encoding=encoding("json", "ConfigChanged"))
        service = ConfigService(spec.design, parent, measurement_var, lambda obj: changed.put(to_json(obj)))
        queryables = serve_config(session, k, service)
        events = session.declare_publisher(k.event, encoding=encoding("json", "Event"))
        calibrator = Calibrator(service, spec.rig_file, lambda obj: events.put(to_json(obj)))
        queryables += (serve(session, k.calibration, calibrator.answer, "calibration", CALIBRATION_ENCODING),)
        intake = CommandIntake(block, k, LeaseCheck(spec.lease_secret, spec.rig) if spec.leases else None)
        service.lease = intake.lease
        outbox = Outbox(block, session, k, calibrator.on_telemetry, intake.pump).start()
        lease_sub = None
        if spec.leases:                      # the key of each epoch made once, as it is heard
            lease_sub = session.declare_subscriber(k.key(LEASE_KEY_SUFFIX),
                                                   lambda s: intake.heard_lease(s.payload.to_bytes()[:65536]))
        intake.attach(session)
        token = session.liveliness().declare_token(k.alive)
        log.info("rig %r flying at %g Hz on the %s plant, scheduling %s", spec.rig,
                 spec.design.config.rate_hz, spec.plant, priority)
        try:
            while not stop.is_set() and proc.is_alive():
                stop.wait(0.2)
                calibrator.tick()
        finally:
            token.undeclare()
            for q in queryables:
                q.undeclare()
            if lease_sub is not None:
                lease_sub.undeclare()
            stop_loop(proc)
            outbox.stop()                     # what the loop published last (its stopped status) too
            intake.close()
    return 0 if proc.exitcode in (0, -signal.SIGTERM, None) else 1


def start_loop(spec: LoopSpec, block: Block) -> tuple[Any, Any, str]:
    """The loop process, started on ``block`` (removed from the file system once the loop has
    mapped it, so that a crash leaves nothing behind): (process, its connection, its priority)."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe()
    proc = ctx.Process(target=loop_main, args=(spec, child), name=f"helilab-loop-{spec.rig}")
    try:
        proc.start()
        child.close()             # the loop's end is the loop's: its death closes the connection
        if not parent.poll(LOOP_START_S):
            proc.terminate()
            raise RuntimeError("the loop process did not start")
        started = parent.recv()
    except EOFError:
        proc.join(5.0)
        raise RuntimeError(f"the loop process failed as it started (exit code {proc.exitcode}): "
                           "its log says why") from None
    finally:
        block.unlink()
    return proc, parent, started[1]


def stop_loop(proc: Any) -> None:
    if proc.is_alive():
        proc.terminate()          # SIGTERM: the loop writes 0 V and stops cleanly
        proc.join(5.0)
    if proc.is_alive():
        proc.kill()

"""``helilab foxglove``: Foxglove's own WebSocket server (the ``foxglove-sdk`` package) fed from a rig's bus.

- Every recordable bus key of the rig is a channel, with the schema and encoding a recording
  gives it (:func:`backend.bus.schemas.channel_spec`), plus the 3D panel's ``helilab/<rig>/tf``
  and ``helilab/<rig>/scene`` (:mod:`backend.foxglove.rig`); the server listens to the bus only
  while a client subscribes to something.
- The lab's configuration and design are Foxglove parameters (:mod:`backend.foxglove.params`),
  refreshed from ``config/changed``. Setting one needs ``allow_tuning``: the set goes to the
  configuration service as a patch on ``config/set`` (the console's path and validation), and a
  refusal comes back as a Foxglove status message with the service's error. On a lab with
  sign-in (and so leases) tuning is refused at start: a change is the lease holder's, through
  the console (:func:`backend.foxglove.params.check_tuning`).
- A replay rig's pause, seek and speed are Foxglove playback control (``replay/cmd``).
- The public port is :mod:`backend.foxglove.relay`'s, which accepts the protocol under both its
  names (``foxglove.websocket.v1``, ``foxglove.sdk.v1``) in front of the SDK's loopback server.
- Nothing arms, kills or flies: the server advertises no client publishing.

Zenoh and Foxglove callbacks only enqueue or read cached state; a data thread logs to the
channels, a control thread talks to the services.
"""

from __future__ import annotations

import json
import logging
import queue
import threading
import time
from typing import Any

import foxglove
import zenoh
from foxglove import Channel, Context, Parameter, Schema, StatusLevel
from foxglove.websocket import (Capability, PlaybackCommand, PlaybackControlRequest, PlaybackState,
                                ServerListener, WebSocketServer)

from backend.bus import keys
from backend.bus.messages import MessageError, to_json
from backend.bus.replies import LabError, NoAnswer, ask
from backend.bus.schemas import ChannelSpec, channel_spec
from backend.foxglove import playback
from backend.foxglove.params import ParameterError, check_tuning, lab_parameters, patch_from
from backend.foxglove.relay import SubprotocolRelay
from backend.foxglove.rig import SCENE_SPEC, TF_SPEC, rig_channels
from plant.params import HeliParams

log = logging.getLogger(__name__)

QUERY_TIMEOUT_S = 5.0
QUEUE_LIMIT = 20_000       # bus samples waiting for the data thread; beyond: dropped and counted
PENDING_S = 1.0            # a playback request's state holds this long against statuses sent before it


class ServeError(RuntimeError):
    """The WebSocket server could not start (its port taken, a bad address)."""

    user_facing = True   # the command prints it and exits 2


class RigBridge(ServerListener):
    """A rig's bus served to Foxglove clients on ``host:port`` (0: any free port); ``signed_in``: the
    lab signs its processes in (and its rigs obey leases), where ``allow_tuning`` is refused."""

    def __init__(self, session: zenoh.Session, rig: str, prm: HeliParams, host: str = "127.0.0.1", port: int = 8765,
                 allow_tuning: bool = False, signed_in: bool = False) -> None:
        check_tuning(allow_tuning, signed_in)
        self.session, self.keys, self.allow_tuning = session, keys.RigKeys(rig), allow_tuning
        self.ctx = Context()
        self._derive = rig_channels(prm, rig)
        self._channels: dict[str, tuple[Channel, Any]] = {}
        self._data: queue.Queue = queue.Queue(QUEUE_LIMIT)
        self._control: queue.SimpleQueue = queue.SimpleQueue()
        self._params: dict[str, Parameter] = {}
        self._config: dict[str, Any] = {}
        self.dropped = 0
        self.sent = 0
        self._stop = threading.Event()
        try:
            reply = self._query_config(None)
        except (MessageError, ValueError):
            reply = None
        replay = reply.get("replay") if reply else None
        self.replay: dict[str, Any] | None = replay if playback.status_ok(replay) else None
        if reply:
            self._take_reply(reply)
        self._t0 = self._replay_at = time.time_ns()
        self._stamp_floor = 0
        self._pending: tuple[dict[str, Any], int, bool] | None = None     # (predicted, sent [ns], seeks)
        caps = [Capability.Parameters]       # time: a replay's position (a live rig's log time is the clock)
        time_range = None
        if self.replay is not None:
            caps += [Capability.PlaybackControl, Capability.Time]
            time_range = (self._t0, self._t0 + int(float(self.replay.get("duration", 0.0)) * 1e9))
        try:       # the SDK's server on loopback, behind the relay that takes both protocol names
            self.relay = SubprotocolRelay(host, port)
        except OSError as exc:
            raise ServeError(f"cannot serve Foxglove on {host}:{port} ({exc}): pick another --port") from exc
        try:
            self.server: WebSocketServer = foxglove.start_server(
                name=f"helilab {rig}", host="127.0.0.1", port=0, capabilities=caps, server_listener=self,
                context=self.ctx, playback_time_range=time_range)
        except RuntimeError as exc:
            self.relay.close()
            raise ServeError(f"cannot start Foxglove's server ({exc})") from exc
        self.relay.start(self.server.port)
        self._threads = [threading.Thread(target=self._data_loop, name="helilab-foxglove-data", daemon=True),
                         threading.Thread(target=self._control_loop, name="helilab-foxglove-control", daemon=True)]
        for t in self._threads:
            t.start()
        for sfx in keys.SUFFIXES.values():            # every recordable key is a channel from the start
            if channel_spec(sfx) is not None:
                self._channel(self.keys.key(sfx), None)
        self._channel(self._derive.tf_topic, TF_SPEC)
        self._channel(self._derive.scene_topic, SCENE_SPEC)
        # the bus itself only while someone subscribes (an idle server costs nothing); the
        # configuration and a replay's position always, for the parameters and the playback range
        self._subscriptions: set[tuple[int, int]] = set()
        self._sub_all: Any = None
        self._subs = [session.declare_subscriber(self.keys.config_changed,
                                                 lambda x: self._control.put(("changed", x.payload.to_bytes()))),
                      session.declare_subscriber(self.keys.replay_status,
                                                 lambda x: self._control.put(("replay", x.payload.to_bytes())))]

    @property
    def port(self) -> int:
        """The public port (the relay's)."""
        return self.relay.port

    # ---- bus -> channels (data thread) ------------------------------------------------------

    def _on_sample(self, sample: zenoh.Sample) -> None:
        try:
            self._data.put_nowait((str(sample.key_expr), sample.payload.to_bytes(), time.time_ns()))
        except queue.Full:
            self.dropped += 1

    def _log_time(self, now: int) -> int:
        """Wall clock [ns], or on a replay rig the position in the recording after the range's start.

        The replay reports its position at 10 Hz; between reports it advances at the replay's
        speed (at most 0.2 s past the last report, never past the end).
        """
        r = self.replay
        if r is None:
            return now
        pos = playback.position(r, (now - self._replay_at) / 1e9)
        ns = max(self._t0 + int(pos * 1e9), self._stamp_floor)   # never back in time, except by a seek
        self._stamp_floor = ns
        return ns

    def _channel(self, topic: str, spec: ChannelSpec | None) -> tuple[Channel, Any] | None:
        ch = self._channels.get(topic)
        if ch is None:
            spec = spec or channel_spec(keys.suffix(topic))
            if spec is None:
                return None
            schema = Schema(name=spec.schema_name, encoding=spec.schema_encoding, data=spec.schema_data)
            ch = self._channels[topic] = (Channel(topic, schema=schema, message_encoding=spec.message_encoding,
                                                  context=self.ctx), spec.transform)
        return ch

    def _publish(self, topic: str, payload: bytes, ns: int, spec: ChannelSpec | None = None) -> None:
        ch = self._channel(topic, spec)
        if ch is None:
            return
        channel, transform = ch
        try:
            data = transform(payload) if transform else payload
        except ValueError:
            self.dropped += 1
            return
        channel.log(data, log_time=ns)
        self.sent += 1

    def _data_loop(self) -> None:
        while not self._stop.is_set():
            try:
                key, payload, now = self._data.get(timeout=0.2)
            except queue.Empty:
                continue
            ns = self._log_time(now)
            try:
                self._publish(key, payload, ns)
                for topic, spec, data, dns in self._derive(key, payload, ns):
                    self._publish(topic, data, dns, spec)
            except Exception as exc:     # one bad payload must not stop the stream
                self.dropped += 1
                log.debug("dropped a payload on %s: %s", key, exc)

    # ---- configuration and replay (control thread) ------------------------------------------

    def _query_config(self, patch: dict[str, Any] | None) -> dict[str, Any] | None:
        """The configuration service's reply (``{"set": patch}`` on ``config/set`` when given); raises
        :class:`MessageError` ``code: message (field)`` on a refusal, and on no answer to a patch."""
        try:
            if patch is None:
                return ask(self.session, self.keys.config, None, QUERY_TIMEOUT_S, "the configuration service")
            return ask(self.session, self.keys.config_set, {"set": patch}, QUERY_TIMEOUT_S,
                       "the configuration service")
        except NoAnswer:
            if patch is None:
                return None
            raise MessageError("timeout: the configuration service did not answer") from None
        except LabError as exc:
            raise MessageError(f"{exc.code}: {exc.message}" + (f" ({exc.field})" if exc.field else "")) from None

    def _take_reply(self, reply: dict[str, Any]) -> None:
        config, design = reply.get("config"), reply.get("design")
        if isinstance(config, dict) and isinstance(design, dict):
            self._config = config
            self._params = lab_parameters(config, design)

    def _control_loop(self) -> None:
        while not self._stop.is_set():
            try:
                kind, arg = self._control.get(timeout=0.5)
            except queue.Empty:
                if not self._params:
                    try:
                        reply = self._query_config(None)
                    except MessageError:
                        reply = None
                    if reply:
                        self._take_reply(reply)
                continue
            try:
                if kind == "changed":
                    self._take_reply(json.loads(arg))
                    self.server.publish_parameter_values(list(self._params.values()))
                elif kind == "replay":
                    self._on_replay_status(json.loads(arg))
                elif kind == "set":
                    self._set(arg)
                elif kind == "playback":
                    self._playback(arg)
                elif kind == "subscribe":
                    self._follow(*arg)
            except (MessageError, ParameterError, ValueError) as exc:
                log.info("foxglove request refused: %s", exc)
                self.server.publish_status(str(exc), StatusLevel.Error)
            except Exception as exc:     # a malformed bus payload: keep serving
                log.warning("foxglove: %s ignored: %s", kind, exc)

    def _follow(self, client: int, channel: int, subscribed: bool) -> None:
        """Keep the bus subscription while any client subscribes to any channel."""
        (self._subscriptions.add if subscribed else self._subscriptions.discard)((client, channel))
        if self._subscriptions and self._sub_all is None:
            self._sub_all = self.session.declare_subscriber(self.keys.all, self._on_sample)
        elif not self._subscriptions and self._sub_all is not None:
            self._sub_all.undeclare()
            self._sub_all = None

    def _set(self, sets: list[tuple[str, Any]]) -> None:
        if not self.allow_tuning:
            raise ParameterError("read only: setting parameters needs 'helilab foxglove --allow-tuning'")
        reply = self._query_config(patch_from(sets, self._config))
        if reply:
            self._take_reply(reply)
            self.server.publish_parameter_values(list(self._params.values()))
            self.server.publish_status(f"applied {', '.join(n for n, _ in sets)}", StatusLevel.Info)

    def _on_replay_status(self, status: Any) -> None:
        """A replay's 10 Hz status: the log times follow it, and Foxglove hears what changed.

        After a playback request, statuses still showing the state before it (sent before the
        replay applied it) are passed over for up to :data:`PENDING_S`.
        """
        if self.replay is None or not playback.status_ok(status):
            return
        now = time.time_ns()
        if self._pending is not None:
            predicted, sent, seeked = self._pending
            if now < sent + PENDING_S * 1e9 and not playback.agrees(predicted, status, (now - sent) / 1e9, seeked):
                return
            self._pending = None
        if float(status.get("t", 0.0)) < float(self.replay.get("t", 0.0)) - 0.05:
            self._stamp_floor = 0            # a seek back: stamps follow it
        tell, seek = playback.change(self.replay, status)
        self._replay_at = now
        self.replay = status
        if tell:
            self.server.broadcast_playback_state(playback.state(status, self._t0, None, seek))
        self.server.broadcast_time(self._t0 + int(float(status.get("t", 0.0)) * 1e9))

    def _playback(self, req: tuple[dict[str, Any], dict[str, Any]]) -> None:
        cmd, predicted = req
        self.session.put(self.keys.replay_cmd, to_json(cmd))
        if "seek" in cmd:
            self._stamp_floor = 0
        self._replay_at, self.replay = time.time_ns(), predicted
        self._pending = (predicted, self._replay_at, "seek" in cmd)

    # ---- Foxglove callbacks (server threads: read cached state, enqueue) ----------------------

    def on_subscribe(self, client: Any, channel: Any) -> None:
        if channel.topic == self._derive.scene_topic:
            self._derive.scene_due = True        # the next tick sends the scene (not in up to 5 s)
        self._control.put(("subscribe", (client.id, channel.id, True)))

    def on_unsubscribe(self, client: Any, channel: Any) -> None:
        self._control.put(("subscribe", (client.id, channel.id, False)))

    def on_get_parameters(self, client: Any, param_names: list[str], request_id: str | None = None) -> list[Parameter]:
        params = self._params
        return list(params.values()) if not param_names else [params[n] for n in param_names if n in params]

    def on_set_parameters(self, client: Any, parameters: list[Parameter],
                          request_id: str | None = None) -> list[Parameter]:
        self._control.put(("set", [(p.name, p.get_value()) for p in parameters]))
        params = self._params
        return [params[p.name] for p in parameters if p.name in params]     # unchanged until applied

    def on_playback_control_request(self, request: PlaybackControlRequest) -> PlaybackState | None:
        r = self.replay
        if r is None:
            return None
        cmd = playback.command(r, self._t0, request.playback_command == PlaybackCommand.Pause,
                               float(request.playback_speed), request.seek_time)
        predicted = playback.after(r, cmd, playback.position(r, (time.time_ns() - self._replay_at) / 1e9))
        self._control.put(("playback", (cmd, predicted)))
        return playback.state(predicted, self._t0, request.request_id, "seek" in cmd)

    # ---- lifetime ------------------------------------------------------------------------------

    def close(self) -> None:
        self._stop.set()
        for t in self._threads:
            t.join(2.0)
        for sub in self._subs + ([self._sub_all] if self._sub_all is not None else []):
            sub.undeclare()
        self.relay.close()
        self.server.stop()


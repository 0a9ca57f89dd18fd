"""The camera's messages on the bus, and the signed links that open its player.

=========================  ===========  =====================================  ===========================
key                        direction    encoding                               content
=========================  ===========  =====================================  ===========================
helilab/<rig>/camera/image camera ->    application/protobuf                   ``foxglove.CompressedImage``
                                                                               (JPEG) at the recording rate
helilab/<rig>/camera/status camera ->   application/json                       2 Hz: fps, size, url, source,
                                                                               error
helilab/<rig>/camera/alive liveliness   -                                      present while the camera runs
=========================  ===========  =====================================  ===========================

An image's ``timestamp`` is the loop time ``t`` of the telemetry tick the frame shows (the test
source draws that tick; a real camera's capture time is mapped onto the loop clock), so a
recording logs it on the telemetry's own clock. Decoding is bounded: at most
:data:`MAX_IMAGE_BYTES`, only the fields ``foxglove.CompressedImage`` defines.

Only browsers the console hands a link to can open the player and its streams: a link carries
``exp`` (seconds since the epoch) and ``sig``, the HMAC-SHA256 of ``camera|<rig>|<exp>`` under a
secret that the console and the camera service read from the same file in the lab's data folder.
"""

from __future__ import annotations

import hashlib
import hmac
import json
import math
import os
import re
import secrets
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from urllib.parse import urlencode, urlsplit

from backend.bus.messages import MessageError, parse_bounded

MAX_IMAGE_BYTES = 2 * 1024 * 1024       # a 640x480 JPEG is 20-60 kB; a frame above this is refused
MAX_STATUS_BYTES = 2048
MAX_URL = 256
TOKEN_TTL_S = 300.0                    # a signed link opens the player for five minutes
SECRET_FILE = "camera.key"
_URL_CHARS = re.compile(r"^[A-Za-z0-9\-._~:/\[\]@%]+$")   # no quotes, spaces, <, >, ?, #, &


@dataclass(frozen=True)
class Image:
    """One decoded ``foxglove.CompressedImage``: loop time ``t`` [s], frame, format, bytes."""

    t: float
    frame_id: str
    format: str
    data: bytes


def image_schema() -> Any:
    """The Foxglove SDK's own ``foxglove.CompressedImage`` schema (name, encoding, data)."""
    from foxglove.messages import CompressedImage     # only where images are made or recorded

    return CompressedImage.get_schema()


def encode_image(jpeg: bytes, t: float, frame_id: str = "camera") -> bytes:
    """``foxglove.CompressedImage`` protobuf bytes of one JPEG shown at loop time ``t`` [s]."""
    from foxglove.messages import CompressedImage, Timestamp

    if not math.isfinite(t) or t < 0:
        raise ValueError(f"image time must be finite and not negative, got {t!r}")
    sec = int(t)
    nsec = min(int(round((t - sec) * 1e9)), 999_999_999)
    return CompressedImage(timestamp=Timestamp(sec=sec, nsec=nsec), frame_id=frame_id, data=jpeg,
                           format="jpeg").encode()


def _varint(data: bytes, i: int) -> tuple[int, int]:
    out, shift = 0, 0
    while True:
        if i >= len(data) or shift > 63:
            raise MessageError("camera image: truncated or overlong varint")
        b = data[i]
        i += 1
        out |= (b & 0x7F) << shift
        if not b & 0x80:
            return out, i
        shift += 7


def _fields(data: bytes) -> list[tuple[int, int, Any]]:
    """(field number, wire type, value) of a protobuf message: varints and length-delimited only."""
    out, i = [], 0
    while i < len(data):
        tag, i = _varint(data, i)
        num, wire = tag >> 3, tag & 7
        if wire == 0:
            v, i = _varint(data, i)
        elif wire == 2:
            n, i = _varint(data, i)
            if i + n > len(data):
                raise MessageError("camera image: a field runs past the end of the message")
            v, i = data[i:i + n], i + n
        else:
            raise MessageError(f"camera image: wire type {wire} is not in foxglove.CompressedImage")
        out.append((num, wire, v))
    return out


def decode_image(data: bytes) -> Image:
    """Decode ``foxglove.CompressedImage`` bytes; :class:`MessageError` for anything else."""
    if len(data) > MAX_IMAGE_BYTES:
        raise MessageError(f"camera image: {len(data)} bytes exceeds {MAX_IMAGE_BYTES}")
    want = {1: 2, 2: 2, 3: 2, 4: 2}       # timestamp, data, format, frame_id: all length-delimited
    got: dict[int, Any] = {}
    for num, wire, v in _fields(data):
        if want.get(num) != wire:
            raise MessageError(f"camera image: field {num} (wire type {wire}) is not in foxglove.CompressedImage")
        got[num] = v
    sec = nsec = 0
    for num, wire, v in _fields(got.get(1, b"")):
        if wire != 0 or num not in (1, 2):
            raise MessageError("camera image: a malformed timestamp")
        sec, nsec = (v, nsec) if num == 1 else (sec, v)
    if nsec >= 1_000_000_000 or sec >= 2**32:
        raise MessageError("camera image: timestamp out of range")
    try:
        fmt, frame = got.get(3, b"").decode(), got.get(4, b"").decode()
    except UnicodeDecodeError:
        raise MessageError("camera image: format or frame_id is not text") from None
    return Image(sec + nsec * 1e-9, frame[:64], fmt[:16], bytes(got.get(2, b"")))


def image_time(data: bytes) -> float | None:
    """The loop time [s] an image shows, or None if the bytes are not a camera image."""
    try:
        return decode_image(data).t
    except MessageError:
        return None


@dataclass(frozen=True)
class CameraStatus:
    """What the camera says of itself (``camera/status``), checked."""

    fps: float                  # frames captured per second over the last second
    width: int
    height: int
    url: str                    # where browsers reach its player ("" when it serves none)
    source: str                 # "test" or the device path
    error: str                  # why there is no picture ("" while frames flow)


def parse_status(data: bytes) -> CameraStatus:
    """A ``camera/status`` payload, or :class:`MessageError`: bounded, typed, a plain http(s) URL."""
    obj = parse_bounded(data, "camera status", MAX_STATUS_BYTES, 2, finite=True)

    def num(name: str, lo: float, hi: float) -> float:
        v = obj.get(name)
        if isinstance(v, bool) or not isinstance(v, (int, float)) or not lo <= v <= hi:
            raise MessageError(f"camera status: {name!r} must be a number in [{lo}, {hi}], got {v!r}")
        return float(v)

    def text(name: str, limit: int) -> str:
        v = obj.get(name, "")
        if not isinstance(v, str) or len(v) > limit:
            raise MessageError(f"camera status: {name!r} must be text of at most {limit} characters")
        return v

    url = text("url", MAX_URL)
    if url and not check_url(url):
        raise MessageError(f"camera status: {url[:60]!r} is not a plain http(s) URL")
    return CameraStatus(num("fps", 0, 1000), int(num("width", 0, 8192)), int(num("height", 0, 8192)),
                        url, text("source", 128), text("error", 300))


def status_json(st: CameraStatus) -> bytes:
    return json.dumps(st.__dict__, separators=(",", ":")).encode()


def check_url(url: str) -> bool:
    """Whether ``url`` is an http(s) base URL safe to put in an HTML attribute (no query, no quotes)."""
    if len(url) > MAX_URL or not _URL_CHARS.match(url):
        return False
    parts = urlsplit(url)
    return parts.scheme in ("http", "https") and bool(parts.hostname)


def signature(secret: bytes, rig: str, exp: int) -> str:
    """HMAC-SHA256 (hex) that lets a browser open rig ``rig``'s camera until ``exp`` [s since the epoch]."""
    return hmac.new(secret, f"camera|{rig}|{exp}".encode(), hashlib.sha256).hexdigest()


def signed_query(secret: bytes, rig: str, now: float | None = None, ttl: float = TOKEN_TTL_S) -> str:
    """``rig=..&exp=..&sig=..`` for a link valid ``ttl`` seconds from ``now``."""
    exp = int((time.time() if now is None else now) + ttl)
    return urlencode({"rig": rig, "exp": exp, "sig": signature(secret, rig, exp)})


def check_signed(secret: bytes, rig: str, exp: str, sig: str, now: float | None = None,
                 max_ttl: float = TOKEN_TTL_S) -> str:
    """'' when (``exp``, ``sig``) open ``rig``'s camera now, else why not (expired, forged, malformed)."""
    if not (isinstance(exp, str) and exp.isdigit() and len(exp) <= 12):
        return "no valid expiry"
    if not (isinstance(sig, str) and len(sig) == 64):
        return "no valid signature"
    now = time.time() if now is None else now
    e = int(exp)
    if e < now:
        return "the link expired"
    if e > now + max_ttl + 5:
        return "the link lives longer than any link the console hands out"
    if not hmac.compare_digest(signature(secret, rig, e), sig):
        return "the signature does not match"
    return ""


def data_dir() -> Path:
    """The lab's data folder: ``$HELILAB_DATA``, else ``$XDG_DATA_HOME/helilab`` (``~/.local/share``)."""
    if os.environ.get("HELILAB_DATA"):
        return Path(os.environ["HELILAB_DATA"])
    base = os.environ.get("XDG_DATA_HOME") or str(Path.home() / ".local" / "share")
    return Path(base) / "helilab"


def load_secret(path: Path | None = None, create: bool = True) -> bytes:
    """The camera links' secret (32 random bytes, hex in a file readable by its owner only).

    The first of the console and the camera service to start creates it (exclusively, so two
    starting together agree); :class:`OSError` when it can be neither read nor made.
    """
    path = Path(path) if path is not None else data_dir() / SECRET_FILE
    for _ in range(3):
        try:
            text = path.read_text().strip()
            if re.fullmatch(r"[0-9a-f]{64}", text):
                return bytes.fromhex(text)
            if text:
                raise OSError(f"{path} does not hold a camera secret (64 hex digits)")
        except FileNotFoundError:
            if not create:
                raise
            path.parent.mkdir(parents=True, exist_ok=True)
            try:
                fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL, 0o600)
            except FileExistsError:
                continue
            with os.fdopen(fd, "w") as fh:
                fh.write(secrets.token_hex(32) + "\n")
            continue
        time.sleep(0.05)         # created but not yet written by the other process
    raise OSError(f"could not read the camera secret in {path}")

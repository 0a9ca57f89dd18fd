"""The lab's error codes, and the error every refusal that reaches the bus is: :class:`LabError`.

This module imports nothing, so every layer that raises (control, bus, runtime, access,
recording) derives its errors from :class:`LabError`; the plant's own errors (a rig file, the
I/O codec) never reach the wire as they are and are converted where they would
(:class:`~backend.runtime.calibration.CalibrationError` ``rig_file``). An error reply on the bus
is ``{"ok": false, "error": {"code", "field", "message"}}`` (:mod:`backend.bus.replies`), its
code one of :data:`CODES`; the docs' error codes page is made from it.

Codes are words, not numbers: a reply's ``code`` says what was refused and why, ``field`` the
entry at fault (empty when none is).
"""

from __future__ import annotations

# code -> what it means; docs/reference/error-codes.md is made from it (tests/docs, tests/bus/test_replies.py)
CODES: dict[str, str] = {
    "malformed": "the request is not what the key takes: not JSON, too large, nested too deeply, an unknown "
                 "entry or request, a value of the wrong type",
    "internal": "a bug in the service answering: nothing was applied",
    "timeout": "no answer in time: nobody serves the key, or the loop did not apply the change",
    "reply": "a reply that breaks the wire's rules (not JSON, too large, not an object)",
    "no_lease": "the request does not carry the epoch and key of the rig's current lease",
    "not_leased": "nobody holds the rig (it is free, landing or being checked): no lease to end or extend",
    "replay": "a replay rig refuses: it takes no commands and has no lease",
    "config": "a configuration entry that is unknown, of the wrong type, an unknown mode or out of range",
    "non_finite": "an entry holds NaN or infinity",
    "shape": "a weight or pole list of the wrong size or type",
    "q_not_psd": "a state weight Q that is not positive semi-definite",
    "r_not_pd": "an input weight R that is not positive definite",
    "not_stabilisable": "the weighted system cannot be stabilised",
    "unobservable": "the observer's outputs do not observe the state",
    "unstable": "the design or its estimator is not stable, or has no stabilising solution",
    "pole_multiplicity": "a pole repeated more often than the inputs allow",
    "pole_conjugate": "a complex pole without its conjugate",
    "placement": "the poles could not be placed as asked (not controllable, or the placement missed)",
    "singular_reference": "no reference gain: the closed loop has a pole at 0 or a singular gain",
    "armed": "the rig is armed: land and disarm first",
    "moving": "the arm is moving: let it rest on the table",
    "not_flying": "the step needs the rig armed and in the air",
    "mode": "the step needs another controller mode (feed-forward)",
    "not_measured": "a step it needs has not been measured",
    "no_telemetry": "no telemetry from the loop: the state of the rig is unknown",
    "rig_file": "the rig file could not be written or read back",
    "signin": "a wrong name or password (one message for both)",
    "throttled": "too many failed sign-ins: refused for a while",
    "token": "a session token or invite that is expired, tampered with or used",
    "role": "not allowed for this user's role",
    "name": "not one of the recorder's recordings",
    "format": "an unknown download format",
    "busy": "the recorder is busy (the file is being recorded, or too many requests wait), or every replay "
            "slot is held",
    "export": "the recording could not be exported",
    "too_large": "the file is larger than the asker accepts",
    "user": "the session token is not the named user's, or it is signed out",
    "recording": "not one of the recordings this user may replay",
    "authority": "the lease authority did not answer the replay service",
    "starting": "this user's previous replay start still runs",
    "moved": "the replay was stopped or replaced while it started",
    "console": "the replay's console did not start",
    "failed": "the replay's recording could not be fetched or written",
}


class LabError(Exception):
    """A refusal with its wire ``code`` (one of :data:`CODES`), ``field`` and ``message``.

    Every exception that a bus service turns into an error reply derives from this class: each
    subclass names its code (:attr:`code`), which a raise may override with another of the table.
    ``str(exc)`` is ``shown`` when given (a subclass's wording), else the message.
    """

    code = "malformed"
    user_facing = True    # the command prints it and exits 2

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        if cls.code not in CODES:
            raise TypeError(f"{cls.__name__}.code {cls.code!r} is not one of backend.errors.CODES")

    def __init__(self, message: str, field: str = "", code: str | None = None, shown: str | None = None) -> None:
        super().__init__(message if shown is None else shown)
        if code is not None:
            if code not in CODES:
                raise ValueError(f"error code {code!r} is not one of backend.errors.CODES")
            self.code = code
        self.message, self.field = str(message), str(field)

    @classmethod
    def decoded(cls, code: str, message: str, field: str = "") -> LabError:
        """An error as another process sent it: its code is kept even when this table lacks it."""
        err = cls.__new__(cls)
        LabError.__init__(err, message, field)
        err.code = str(code)
        return err

"""The checks every account field passes before it reaches the database (size, characters, choices).

Names and groups become parts of URLs, file names and log lines: they are short and plain.
Everything is checked here, once; the database module trusts nothing else.
"""

from __future__ import annotations

import re

from backend.errors import LabError

ROLES = ("student", "ta", "admin")
MAX_NAME, MAX_EMAIL, MAX_GROUP = 64, 254, 64
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._\-]{0,63}$")
_EMAIL = re.compile(r"^[^@\s<>\"'`]{1,64}@[A-Za-z0-9.\-]{1,189}\.[A-Za-z]{2,24}$")


class FieldError(LabError, ValueError):
    """An account field that is not acceptable; ``field`` names it (code ``malformed``)."""

    code = "malformed"

    def __init__(self, field: str, message: str) -> None:
        super().__init__(f"{field}: {message}", field)
        self.reason = message


def check_name(name: object, field: str = "name") -> str:
    """1-64 letters, digits, '.', '_' or '-', starting with a letter or digit."""
    if not isinstance(name, str) or not _NAME.fullmatch(name):
        shown = name[:40] + "…" if isinstance(name, str) and len(name) > 40 else name
        raise FieldError(field, f"must be 1-{MAX_NAME} letters, digits, '.', '_' or '-' "
                                f"(starting with a letter or digit), got {shown!r}")
    return name


def check_group(group: object) -> str:
    """A group name like a user name; empty means no group."""
    if group in ("", None):
        return ""
    return check_name(group, "group")


def check_email(email: object) -> str:
    """An address of the plain form ``local@domain.tld`` (at most 254 characters); empty allowed."""
    if email in ("", None):
        return ""
    if not isinstance(email, str) or len(email) > MAX_EMAIL or not _EMAIL.fullmatch(email):
        raise FieldError("email", f"is not an e-mail address: {str(email)[:60]!r}")
    return email


def check_role(role: object) -> str:
    if role not in ROLES:
        raise FieldError("role", f"must be one of {list(ROLES)}, got {str(role)[:40]!r}")
    return str(role)

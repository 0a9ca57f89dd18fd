"""Password hashing with argon2id (argon2-cffi), and the checks a password must pass first."""

from __future__ import annotations

from argon2 import PasswordHasher
from argon2.exceptions import InvalidHashError, VerificationError

from backend.access.fields import FieldError

MIN_LENGTH, MAX_LENGTH = 8, 256
# argon2id at OWASP's recommended cost (19 MiB, 2 passes, 1 lane). The library's default (RFC 9106's
# 64 MiB, 3 passes, 4 lanes) spends both cores of a lab PC for a fifth of a second a sign-in, beside a
# real-time loop; one lane of 19 MiB keeps a core free. Stored hashes carry their own cost, so older
# ones still verify and are rehashed at this cost at their next sign-in.
PRODUCTION = PasswordHasher(time_cost=2, memory_cost=19456, parallelism=1)
_HASHER = PRODUCTION


def check_password(password: str) -> str:
    """A password of 8 to 256 characters; :class:`FieldError` otherwise."""
    if not isinstance(password, str):
        raise FieldError("password", "must be text")
    if not MIN_LENGTH <= len(password) <= MAX_LENGTH:
        raise FieldError("password", f"must be {MIN_LENGTH} to {MAX_LENGTH} characters long")
    return password


def hash_password(password: str) -> str:
    return _HASHER.hash(check_password(password))


def verify_password(stored: str, password: str) -> bool:
    """True when ``password`` matches the stored hash; never raises for a wrong or odd input."""
    if not isinstance(password, str) or not (0 < len(password) <= MAX_LENGTH) or not stored:
        return False
    try:
        return _HASHER.verify(stored, password)
    except (VerificationError, InvalidHashError):
        return False


def needs_rehash(stored: str) -> bool:
    return _HASHER.check_needs_rehash(stored)

import pytest
from argon2 import PasswordHasher


@pytest.fixture(autouse=True)
def cheap_password_hashing(monkeypatch):
    """argon2 at its production cost takes about a second a hash on a busy test machine: tests hash
    cheaply, and one test checks that production uses the recommended cost."""
    monkeypatch.setattr("backend.access.passwords._HASHER", PasswordHasher(time_cost=1, memory_cost=1024,
                                                                           parallelism=1))

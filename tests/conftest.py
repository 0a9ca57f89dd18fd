import pytest

from backend.control.config import load_config
from plant.params import load_rig


@pytest.fixture(scope="session")
def rig():
    return load_rig("default")


@pytest.fixture(scope="session")
def lab_config():
    return load_config()

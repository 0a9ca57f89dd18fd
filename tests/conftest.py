import os
import tempfile

import pytest

from backend.control.config import load_config
from plant.params import load_rig

# the whole run, in this process and the ones it starts, keeps its lab data (database, keys) in a
# folder of its own: never the user's ~/.local/share/helilab nor a $HELILAB_DATA set outside
os.environ["HELILAB_DATA"] = tempfile.mkdtemp(prefix="helilab-test-data-")


@pytest.fixture(scope="session")
def rig():
    return load_rig("default")


@pytest.fixture(scope="session")
def lab_config():
    return load_config()

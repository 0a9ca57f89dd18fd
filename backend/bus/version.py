"""The software version, from the installed package's metadata (one place, never typed again)."""

from importlib.metadata import PackageNotFoundError, version

try:
    VERSION = version("helilab")
except PackageNotFoundError:      # run from a source tree that was never installed
    VERSION = "0+unknown"
SOFTWARE = f"helilab {VERSION}"

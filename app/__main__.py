"""``python -m app``: the rig console, as ``python -m app.console`` (what ``helilab ui`` runs)."""

import sys

from app.console.__main__ import main

if __name__ == "__main__":
    sys.exit(main())

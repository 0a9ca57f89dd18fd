"""``python -m app.lobby`` (what ``helilab lobby`` runs): the lab's one page."""

import sys

from app.lobby.main import main

if __name__ == "__main__":
    sys.exit(main())

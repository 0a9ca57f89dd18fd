"""The helilab web apps (viser); they talk to the backend over Zenoh only.

``app.console`` is the rig console (``python -m app.console``, which ``helilab ui`` runs),
``app.lobby`` the lab's lobby (``python -m app.lobby``), ``app.web`` what both serve: sign-in,
roles, origin checks, watchers, recordings, the TA's helpers.
"""

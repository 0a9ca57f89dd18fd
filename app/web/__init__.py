"""What the console and the lobby both serve: sign-in, roles, origin checks, watchers,
recordings and the TA's helpers."""

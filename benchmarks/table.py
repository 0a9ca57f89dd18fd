"""The one table format every benchmark prints, a row at a time as it is measured.

A row whose measurement fails prints its error in the table and the run goes on, so a
benchmark that dies late still reports everything measured before.
"""

from __future__ import annotations

import traceback
from typing import Callable, Iterable

W_NAME, W_VALUE = 62, 58


class Table:
    """Rows of (benchmark, measured, target), printed as they come."""

    def __init__(self, title: str = "") -> None:
        if title:
            print(f"\n{title}", flush=True)
        print(f"{'benchmark':<{W_NAME}}  {'measured':<{W_VALUE}}  target", flush=True)
        self.rows: list[tuple[str, str, str]] = []
        self.failed = 0

    def row(self, name: str, value: str, target: str = "") -> None:
        self.rows.append((name, value, target))
        print(f"{name:<{W_NAME}}  {value:<{W_VALUE}}  {target}", flush=True)

    def measure(self, name: str, fn: Callable[[], Iterable[tuple[str, str, str]] | None]) -> None:
        """Run ``fn`` (which yields or returns rows); an exception becomes a row saying what failed."""
        try:
            for r in fn() or ():
                self.row(*r)
        except Exception as exc:       # a benchmark row must report, not end the run
            self.failed += 1
            self.row(name, f"FAILED: {type(exc).__name__}: {exc}"[:200], "")
            traceback.print_exc()


def print_table(rows: list[tuple[str, str, str]]) -> None:
    """Rows of (benchmark, measured, target) at once (for benchmarks that measure before printing)."""
    t = Table()
    for r in rows:
        t.row(*r)

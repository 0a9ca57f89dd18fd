"""The one table format every benchmark prints."""

from __future__ import annotations


def print_table(rows: list[tuple[str, str, str]]) -> None:
    """Rows of (benchmark, measured, target) as aligned columns."""
    w0 = max(len(r[0]) for r in rows)
    w1 = max(len(r[1]) for r in rows)
    print(f"{'benchmark':<{w0}}  {'measured':<{w1}}  target")
    for name, value, target in rows:
        print(f"{name:<{w0}}  {value:<{w1}}  {target}")

"""The documentation's text, for the tests that hold it to the code: the README and every page
of the site in ``docs/``."""

from __future__ import annotations

from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
DOCS = ROOT / "docs"


def page(name: str) -> str:
    """One page of the site, by its path under ``docs/`` (``admins/access-control.md``)."""
    return (DOCS / name).read_text(encoding="utf-8")


def everything() -> str:
    """The README and every page, one after another."""
    texts = [(ROOT / "README.md").read_text(encoding="utf-8")]
    texts += [p.read_text(encoding="utf-8") for p in sorted(DOCS.rglob("*.md"))]
    return "\n\n".join(texts)

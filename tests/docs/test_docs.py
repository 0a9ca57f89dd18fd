"""The documentation site: its reference pages are the tables' own, and it builds strictly (no
broken link, no page left out of the navigation), as CI builds it."""

from __future__ import annotations

import shutil
from pathlib import Path

import pytest

from backend.cli import reference

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.parametrize("name", sorted(reference.PAGES))
def test_each_reference_page_is_made_from_its_table(name):
    page = ROOT / "docs" / "reference" / name
    assert page.read_text(encoding="utf-8") == reference.PAGES[name](), \
        f"docs/reference/{name} differs from its table: run python -m backend.cli.reference docs/reference"


def test_the_commands_page_names_every_command_and_option():
    from backend.cli.main import build_parser

    text = reference.cli_markdown()
    for prog, _, parser in reference._commands(build_parser()):
        assert f"## `{prog}`" in text
        for action in parser._actions:
            for flag in action.option_strings:
                if flag.startswith("--") and flag != "--help" and action.help != "==SUPPRESS==":
                    assert f"`{flag}`" in text, (prog, flag)


def _build(config: Path, site: Path) -> None:
    from mkdocs.commands.build import build
    from mkdocs.config import load_config

    build(load_config(str(config), site_dir=str(site), strict=True))


def test_the_site_builds_strictly(tmp_path):
    _build(ROOT / "mkdocs.yml", tmp_path / "site")
    assert (tmp_path / "site" / "index.html").exists()
    assert (tmp_path / "site" / "reference" / "commands" / "index.html").exists()


@pytest.mark.parametrize("breakage", ["a link to a page that is not there", "a page left out of the navigation"])
def test_a_broken_link_or_an_orphan_page_fails_the_build(tmp_path, breakage):
    from mkdocs.exceptions import Abort

    shutil.copytree(ROOT / "docs", tmp_path / "docs")
    shutil.copy(ROOT / "mkdocs.yml", tmp_path / "mkdocs.yml")
    if breakage.startswith("a link"):
        with (tmp_path / "docs" / "index.md").open("a") as f:
            f.write("\nSee [the lost page](lost.md).\n")
    else:
        (tmp_path / "docs" / "orphan.md").write_text("# Nobody links here\n")
    with pytest.raises(Abort):
        _build(tmp_path / "mkdocs.yml", tmp_path / "site")


def test_the_predicted_steps_figure_is_drawn_and_shown(tmp_path):
    import imageio.v3 as iio

    img = iio.imread(reference.step_figure(tmp_path / "steps.png"))
    assert img.shape[1] > 3 * img.shape[0] / 2                 # a panel a design, side by side
    assert len({tuple(px) for px in img[::20, ::20, :3].reshape(-1, 3)}) > 8, "a blank figure"
    assert "](../steps.png)" in (ROOT / "docs" / "students" / "lab-parts.md").read_text()
    assert (ROOT / "docs" / "steps.png").exists()


"""The documentation's reference pages, made from the tables they describe.

Every command and option from the argparse parsers (:func:`backend.cli.main.build_parser`), the
error codes from :data:`backend.errors.CODES`, the configuration entries with their units and
ranges from :data:`backend.control.config.RANGES`, the bus's rights from
:data:`backend.access.rights.RIGHTS`. ``python -m backend.cli.reference docs/reference`` writes
them (and ``docs/steps.png``, the designs' predicted steps); ``tests/docs/test_reference.py`` fails when a page and its table disagree.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Iterator
from pathlib import Path

USAGE_WIDTH = 96          # usage lines wrap here, whatever the terminal


def _cell(text: str) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _usage(parser: argparse.ArgumentParser) -> str:
    fmt = argparse.HelpFormatter(parser.prog, width=USAGE_WIDTH)
    fmt.add_usage(parser.usage, parser._actions, parser._mutually_exclusive_groups)
    return fmt.format_help().strip()


def _option(action: argparse.Action) -> tuple[str, str, str]:
    """(the flags or the argument's name, its default, what it does) of one option."""
    name = ", ".join(f"`{s}`" for s in action.option_strings) or f"`{action.metavar or action.dest}`"
    if action.choices is not None and not isinstance(action.choices, dict):
        name += " {" + ", ".join(map(str, action.choices)) + "}"
    default = action.default
    empty = default is None or default is False or default is argparse.SUPPRESS or default == []
    shown = "" if empty or isinstance(action, argparse._HelpAction) else f"`{_cell(default)}`"
    text = action.help if action.help not in (None, argparse.SUPPRESS) else ""
    return name, shown, _cell(text % {"default": default, "prog": ""} if "%(" in str(text) else text)


def _commands(parser: argparse.ArgumentParser) -> Iterator[tuple[str, str, argparse.ArgumentParser]]:
    """(name, help, parser) of each subcommand, depth first, in the parser's order."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {a.dest: a.help or "" for a in action._choices_actions}
            for name, sub in action.choices.items():
                yield sub.prog, helps.get(name, ""), sub
                yield from _commands(sub)


def _section(prog: str, summary: str, parser: argparse.ArgumentParser) -> list[str]:
    out = [f"## `{prog}`", ""]
    text = parser.description or summary
    if text:
        out += [_cell(text), ""]
    out += ["```text", _usage(parser), "```", ""]
    rows = [_option(a) for a in parser._actions
            if not isinstance(a, (argparse._HelpAction, argparse._SubParsersAction)) and a.help != argparse.SUPPRESS]
    if rows:
        out += ["| option | default | what it does |", "|---|---|---|"]
        out += [f"| {n} | {d} | {h} |" for n, d, h in rows]
        out.append("")
    return out


def cli_markdown() -> str:
    """Every ``helilab`` command with its usage and options, as the parsers define them."""
    from backend.cli.main import build_parser

    root = build_parser()
    out = ["# Commands", "",
           "Every `helilab` command and option, made from the command's own parsers "
           "(`python -m backend.cli.reference docs/reference`); `helilab COMMAND --help` says the same.", ""]
    out += _section(root.prog, root.description or "", root)
    for prog, summary, parser in _commands(root):
        out += _section(prog, summary, parser)
    return "\n".join(out).rstrip() + "\n"


def codes_markdown() -> str:
    """The error codes a reply may carry, from the one table."""
    from backend.errors import CODES

    out = ["# Error codes", "",
           "A refused request's reply is `{ok: false, error: {code, field, message}}`; the code is one of "
           "these (`backend/errors.py`).", "", "| code | meaning |", "|---|---|"]
    out += [f"| `{code}` | {_cell(meaning)} |" for code, meaning in CODES.items()]
    return "\n".join(out) + "\n"


def _range(lo: float, hi: float, lo_open: bool, hi_open: bool) -> str:
    def num(v: float) -> str:
        return f"{v:g}"

    return f"{'(' if lo_open else '['}{num(lo)}, {num(hi)}{')' if hi_open else ']'}"


def config_markdown() -> str:
    """The configuration entries with a unit and range, from the table the checks use."""
    from backend.control.config import ESTIMATORS, MODES, RANGES

    out = ["# Configuration entries", "",
           "The entries of `backend/control/lab.toml` that have a unit and a range, as the configuration "
           "checks them (`backend/control/config.py`); a value outside is refused with code `config`, "
           "NaN or infinity with `non_finite`. Weights and poles are checked by the design.", "",
           f"Modes: {', '.join(f'`{m}`' for m in MODES)}. Estimators: {', '.join(f'`{e}`' for e in ESTIMATORS)}.",
           "", "| entry | unit | range |", "|---|---|---|"]
    out += [f"| `{name}` | {unit} | {_range(lo, hi, lo_open, hi_open)} |"
            for name, (unit, lo, hi, lo_open, hi_open) in RANGES.items()]
    return "\n".join(out) + "\n"


def rights_markdown() -> str:
    """Who may write and read each key that changes a rig, from the rights table."""
    from backend.access.rights import markdown

    return ("# Rights on the bus\n\nEvery key that changes a rig, who may write it and who may read it, "
            "from `backend/access/rights.py`; the router's access control and the backend's checks are "
            "both made from this table.\n\n" + markdown().strip() + "\n")


def step_figure(path: Path) -> Path:
    """The lab's designs' predicted unit steps (each reference to the output it tracks, the linear
    closed loop of the report's values) as a PNG at ``path`` (matplotlib, Agg)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from backend.control.config import LabConfig
    from backend.control.designs import design_lab
    from backend.control.modes import MODES
    from backend.control.predict import step_responses
    from plant.params import load_rig

    d = design_lab(load_rig("default"), LabConfig())
    shown = [m for m in MODES if step_responses(d, m.name, n=2)["inputs"]]
    fig, axes = plt.subplots(1, len(shown), figsize=(3.2 * len(shown), 2.8), sharey=True, squeeze=False)
    for ax, m in zip(axes[0], shown):
        s = step_responses(d, m.name)
        for j, ref in enumerate(s["inputs"]):
            out = ref.removesuffix("_c")            # each reference to the output it tracks
            if out in s["outputs"]:
                ax.plot(s["t"], s["y"][j][s["outputs"].index(out)], label=f"{out} from {ref}")
        ax.set_title(m.label, fontsize=9)
        ax.set_xlabel("t [s]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7)
    axes[0][0].set_ylabel("unit step response")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


PAGES = {"commands.md": cli_markdown, "error-codes.md": codes_markdown,
         "configuration.md": config_markdown, "rights.md": rights_markdown}


def write(folder: Path) -> list[Path]:
    """Write every reference page into ``folder``; the paths written."""
    folder.mkdir(parents=True, exist_ok=True)
    written = []
    for name, make in PAGES.items():
        path = folder / name
        path.write_text(make(), encoding="utf-8")
        written.append(path)
    return written


if __name__ == "__main__":
    folder = Path(sys.argv[1] if len(sys.argv) > 1 else "docs/reference")
    for p in [*write(folder), step_figure(folder.parent / "steps.png")]:
        sys.stdout.write(f"{p}\n")

"""The layers hold: every import points down, and no module imports itself round a cycle.

Layers, lowest first: ``plant`` -> ``backend.errors`` (the error codes, importing nothing) ->
``backend.control`` -> ``backend.sim``, ``backend.bus`` -> ``backend.runtime``, ``backend.recording``
-> ``backend.launch`` (process plumbing) -> ``backend.replays`` (the replay service, which starts
processes) -> ``backend.cli`` -> ``app``. A module may import its own package's modules and any lower
layer's; the apps (``app``) reach the backend only through the bus and the fault bits, take their
process plumbing only from ``backend.launch``, never the CLI, and start no process (no module of
theirs imports ``subprocess``). Imports are read from the source (AST), so an import inside a
function counts as much as one at the top.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
PACKAGES = ("plant", "backend", "app")
RANK = {"plant": 0, "backend.errors": 0.5, "backend.control": 1, "backend.sim": 2, "backend.bus": 2,
        "backend.runtime": 3, "backend.recording": 3, "backend.access": 3, "backend.foxglove": 3, "backend.camera": 3,
        "backend.lab": 3.5, "backend.launch": 3.7, "backend.replays": 3.8, "backend.cli": 4, "app": 5}
# what the console may import of the backend (the app talks to the backend over the bus)
APP_MAY_IMPORT = ("backend.bus", "backend.control.faults", "backend.control.signals", "backend.control.modes",
                  "backend.control.metrics", "backend.access.acl", "backend.launch")


def module_name(path: Path, root: Path = ROOT) -> str:
    parts = list(path.relative_to(root).with_suffix("").parts)
    if parts[-1] == "__init__":
        parts.pop()
    return ".".join(parts)


def layer(module: str) -> str | None:
    best = None
    for name in RANK:
        if module == name or module.startswith(name + "."):
            if best is None or len(name) > len(best):
                best = name
    return best


def imports_of(path: Path, root: Path = ROOT) -> list[tuple[int, str]]:
    """(line, module) of every helilab import in a file, relative ones resolved."""
    me = module_name(path, root)
    out = []
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            out += [(node.lineno, a.name) for a in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                pkg = me.split(".")[: len(me.split(".")) - node.level + (path.name == "__init__.py")]
                base = ".".join(pkg + ([base] if base else []))
            out.append((node.lineno, base))
            out += [(node.lineno, f"{base}.{a.name}") for a in node.names]
    return [(ln, m) for ln, m in out if m.split(".")[0] in PACKAGES]


def all_modules(root: Path = ROOT) -> dict[str, Path]:
    return {module_name(p, root): p for pkg in PACKAGES for p in (root / pkg).rglob("*.py")}


def upward_edges(modules: dict[str, Path], root: Path = ROOT) -> list[str]:
    bad = []
    for mod, path in modules.items():
        src = layer(mod)
        where = path.relative_to(root)
        for line, target in imports_of(path, root):
            if target not in modules and target.rsplit(".", 1)[0] not in modules:
                continue          # an attribute of a module, checked through its module
            dst = layer(target if target in modules else target.rsplit(".", 1)[0])
            if src is None or dst is None or dst == src:
                continue
            if RANK[dst] > RANK[src] or (RANK[dst] == RANK[src]):
                bad.append(f"{where}:{line} imports {target} ({src} -> {dst})")
            elif src == "app" and not target.startswith(APP_MAY_IMPORT) and dst.startswith("backend"):
                bad.append(f"{where}:{line}: the console imports {target}; it may use "
                           f"only {', '.join(APP_MAY_IMPORT)}")
    return bad


def cycles(modules: dict[str, Path], root: Path = ROOT) -> list[list[str]]:
    graph: dict[str, set[str]] = {m: set() for m in modules}
    for mod, path in modules.items():
        for _, target in imports_of(path, root):
            for cand in (target, target.rsplit(".", 1)[0]):
                if cand in modules and cand != mod and not mod.startswith(cand + ".") and cand != mod.rsplit(".", 1)[0]:
                    graph[mod].add(cand)
                    break
    found, state = [], {}

    def visit(m: str, stack: list[str]) -> None:
        state[m] = 1
        for n in sorted(graph[m]):
            if state.get(n) == 1:
                found.append(stack[stack.index(n):] + [n] if n in stack else [m, n])
            elif n not in state:
                visit(n, stack + [n])
        state[m] = 2

    for m in sorted(graph):
        if m not in state:
            visit(m, [m])
    return found


def test_every_module_belongs_to_a_layer():
    assert [m for m in all_modules() if layer(m) is None and m not in PACKAGES and m != "backend"] == []


def test_no_import_points_up():
    assert upward_edges(all_modules()) == []


def test_no_import_cycle():
    assert cycles(all_modules()) == []


@pytest.mark.parametrize("where,line,why", [
    ("plant/model.py", "from backend.bus import keys\n", "plant -> backend.bus"),
    ("backend/control/controllers.py", "from backend.runtime.loop import RealtimeLoop\n", "control -> runtime"),
    ("backend/bus/keys.py", "from backend.recording.reader import scan\n", "bus -> recording"),
    ("app/console/scene.py", "from backend.control.synthesis import lqr\n", "app -> control.synthesis"),
    ("backend/cli/net.py", "from app.console.main import run_ui\n", "cli -> app"),
    ("app/lobby/main.py", "from backend.cli.common import net_args\n", "app -> cli"),
    ("app/web/roles.py", "import backend.cli.net\n", "app -> cli"),
    ("backend/launch/processes.py", "from backend.cli.common import net_args\n", "launch -> cli"),
    ("backend/replays/pool.py", "from backend.cli.common import net_args\n", "replays -> cli"),
])
def test_an_upward_import_is_caught(tmp_path, where, line, why):
    """Copy the tree, add one upward import, and the check names it."""
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            dst = tmp_path / p.relative_to(ROOT)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_text(p.read_text())
    target = tmp_path / where
    target.write_text(line + target.read_text())
    bad = upward_edges(all_modules(tmp_path), tmp_path)
    assert any(b.startswith(where + ":1") for b in bad), (why, bad)


def test_a_cycle_is_caught(tmp_path):
    for name, body in (("a.py", "from plant import b\n"), ("b.py", "from plant import a\n")):
        (tmp_path / "plant").mkdir(exist_ok=True)
        (tmp_path / "plant" / name).write_text(body)
    found = cycles({module_name(p, tmp_path): p for p in (tmp_path / "plant").glob("*.py")}, tmp_path)
    assert found and {"plant.a", "plant.b"} <= set(found[0])


def subprocess_imports(root: Path = ROOT) -> list[str]:
    """Where a module under ``app/`` imports ``subprocess``: the apps start no process (the lab's
    parts do, the replay service its replays)."""
    bad = []
    for path in sorted((root / "app").rglob("*.py")):
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            names = [a.name for a in node.names] if isinstance(node, ast.Import) else \
                [node.module or ""] if isinstance(node, ast.ImportFrom) and not node.level else []
            if any(n == "subprocess" or n.startswith("subprocess.") for n in names):
                bad.append(f"{path.relative_to(root)}:{node.lineno}")
    return bad


def test_no_app_module_imports_subprocess():
    assert subprocess_imports() == []


@pytest.mark.parametrize("line", ["import subprocess\n", "from subprocess import Popen\n",
                                  "def f():\n    import os, subprocess.run\n"])
def test_an_app_importing_subprocess_is_caught(tmp_path, line):
    (tmp_path / "app" / "lobby").mkdir(parents=True)
    (tmp_path / "app" / "lobby" / "x.py").write_text(line)
    assert subprocess_imports(tmp_path) and subprocess_imports(tmp_path)[0].startswith("app/lobby/x.py:")


@pytest.mark.parametrize("module", ["app.console.main", "app.lobby.main", "backend.cli.main", "backend.recording.service",
                                    "backend.recording.replay", "backend.replays.service"])
def test_console_and_recorder_start_without_the_design_stack(module):
    """The console and the recorder never load SciPy or python-control (seconds of start-up)."""
    import subprocess
    import sys

    code = f"import sys, {module}; print(sorted(m for m in ('scipy', 'control') if m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[]", out.stdout


def test_the_loop_process_starts_without_python_control():
    """The loop process unpickles a finished design and never designs: python-control and
    scipy.signal (a second of start-up each time a backend starts) stay out of it; a design, made
    in it all the same, loads them where it runs."""
    import subprocess
    import sys

    code = ("import sys, backend.runtime.process; before = sorted(m for m in ('control', 'scipy.signal') "
            "if m in sys.modules)\nfrom backend.control.designs import load_design\nload_design()\n"
            "print(before, 'control' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, check=True)
    assert out.stdout.strip() == "[] True", out.stdout


# the app's rooms: the rig console and the lobby are two programs; what both serve is in web
ROOMS = {"app.console": ("app.web",), "app.lobby": ("app.web",), "app.web": ()}


def room_edges(modules: dict[str, Path], root: Path = ROOT) -> list[str]:
    """Imports between the app's rooms that the rooms table does not allow, and app modules
    outside every room."""
    bad = []
    for mod, path in modules.items():
        if not mod.startswith("app."):
            continue
        room = next((r for r in ROOMS if mod == r or mod.startswith(r + ".")), None)
        if room is None:
            if mod != "app.__main__":
                bad.append(f"{mod} is in no room of the app ({', '.join(ROOMS)})")
            continue
        for line, target in imports_of(path, root):
            other = next((r for r in ROOMS if target == r or target.startswith(r + ".")), None)
            if other not in (None, room) and other not in ROOMS[room]:
                bad.append(f"{path.relative_to(root)}:{line} imports {target} ({room} -> {other})")
    return bad


def test_the_app_keeps_to_its_rooms():
    assert room_edges(all_modules()) == []


@pytest.mark.parametrize("where,line", [
    ("app/web/roles.py", "from app.console.link import RigLink\n"),
    ("app/lobby/page.py", "from app.console.plots import PLOTS\n"),
    ("app/console/client.py", "from app.lobby.state import LabWatch\n"),
])
def test_a_crossing_between_rooms_is_caught(tmp_path, where, line):
    for pkg in PACKAGES:
        for p in (ROOT / pkg).rglob("*.py"):
            dst = tmp_path / p.relative_to(ROOT)
            dst.parent.mkdir(parents=True, exist_ok=True)
            dst.write_text(p.read_text())
    (tmp_path / where).write_text(line + (tmp_path / where).read_text())
    assert any(b.startswith(where + ":1") for b in room_edges(all_modules(tmp_path), tmp_path))

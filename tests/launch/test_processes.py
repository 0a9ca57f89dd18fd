"""The process plumbing the CLI and the apps share: one table of programs for every child."""

from __future__ import annotations

import subprocess
import sys

import pytest

from backend.launch.processes import PROGRAMS, child_argv


def test_every_program_of_the_table_starts_and_says_its_usage(bus_tier):
    """Each program the lab starts as a child answers ``--help`` from the command line built here."""
    for name in PROGRAMS:
        out = subprocess.run(child_argv(name, "--help"), capture_output=True, text=True, timeout=60)
        assert out.returncode == 0, (name, out.stderr)
        assert "usage:" in out.stdout, name


def test_the_log_level_comes_before_the_arguments():
    argv = child_argv("helilab", "router", "--listen", "tcp/127.0.0.1:1", log_level="debug")
    assert argv[0] == sys.executable
    assert argv[1:] == ["-m", "backend.cli", "--log-level", "debug", "router", "--listen", "tcp/127.0.0.1:1"]


def test_an_unknown_program_is_refused():
    with pytest.raises(ValueError, match="unknown program"):
        child_argv("bash")


def test_options_repeat_lists_leave_out_what_is_unset_and_keep_their_order():
    from backend.launch.processes import options

    assert options(name="", connect=["tcp/a:1", "tcp/b:2"], lab_config=None, sign_in=False, viewer="ann",
                   replay=True, idle_exit="30") == [
        "--connect", "tcp/a:1", "--connect", "tcp/b:2", "--viewer", "ann", "--replay", "--idle-exit", "30"]
    assert options(public_origin=()) == []

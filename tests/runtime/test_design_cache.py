"""The design cache a backend's start reads (HELILAB_DESIGN_CACHE): a hit is the same design, any
change of its inputs misses, a corrupt entry is designed afresh, and nothing is kept unless it is set."""

from __future__ import annotations

import dataclasses
import logging

import numpy as np
import pytest

from backend.bus.design_wire import design_to_dict
from backend.control.config import LabConfig
from backend.runtime import design_cache
from backend.runtime.design_cache import cache_key, cached_design
from plant.encoders import resolutions


@pytest.fixture
def designs(monkeypatch, default_design):
    """design_lab counted: the session's design, with the configuration asked for."""
    calls: list[LabConfig] = []

    def design_lab(params, cfg, measurement_var=None):
        calls.append(cfg)
        return dataclasses.replace(default_design, params=params, config=cfg)

    monkeypatch.setattr(design_cache, "design_lab", design_lab)
    return calls


def mvar(rig) -> np.ndarray:
    return resolutions(rig) ** 2 / 12.0


def same(a, b) -> bool:
    return design_to_dict(a) == design_to_dict(b) and a.params == b.params and a.config == b.config


def test_a_hit_is_the_design_and_designs_nothing(tmp_path, rig, designs, default_design):
    first = cached_design(rig, LabConfig(), mvar(rig), tmp_path)
    assert len(designs) == 1 and len(list(tmp_path.glob("*.pickle"))) == 1
    again = cached_design(rig, LabConfig(), mvar(rig), tmp_path)
    assert len(designs) == 1                              # read, not designed
    assert again is not first and same(again, first) and same(again, default_design)
    for name, ob in default_design.observers.items():
        np.testing.assert_array_equal(again.observers[name].Phi, ob.Phi)
    np.testing.assert_array_equal(again.lqr_i.K, default_design.lqr_i.K)


@pytest.mark.parametrize("change", ["config", "rig", "variance", "code"])
def test_a_changed_input_misses(tmp_path, rig, designs, monkeypatch, change):
    cached_design(rig, LabConfig(), mvar(rig), tmp_path)
    cfg, prm, var = LabConfig(), rig, mvar(rig)
    if change == "config":
        cfg = cfg.updated({"lqr": {"q": [33, 10, 50]}})
    elif change == "rig":
        prm = dataclasses.replace(rig, m_c=rig.m_c * 1.01)
    elif change == "variance":
        var = var * 2.0
    else:
        monkeypatch.setattr(design_cache, "code_version", lambda: "another version of the design code")
    got = cached_design(prm, cfg, var, tmp_path)
    assert len(designs) == 2 and got.config == cfg and got.params == prm
    assert len(list(tmp_path.glob("*.pickle"))) == 2


def test_a_corrupt_entry_is_designed_afresh_and_logged(tmp_path, rig, designs, caplog):
    first = cached_design(rig, LabConfig(), mvar(rig), tmp_path)
    entry = tmp_path / f"{cache_key(rig, LabConfig(), mvar(rig))}.pickle"
    for junk in (entry.read_bytes()[:100], b"not a pickle at all", b""):
        entry.write_bytes(junk)
        with caplog.at_level(logging.WARNING, logger="backend.runtime.design_cache"):
            got = cached_design(rig, LabConfig(), mvar(rig), tmp_path)
        assert same(got, first)
        assert any("does not load" in r.getMessage() and "designing afresh" in r.getMessage() for r in caplog.records)
        caplog.clear()
    assert len(designs) == 4
    cached_design(rig, LabConfig(), mvar(rig), tmp_path)   # rewritten whole: a hit again
    assert len(designs) == 4 and not list(tmp_path.glob(".tmp-*"))


def test_an_entry_holding_another_design_is_not_used(tmp_path, rig, designs, caplog):
    other = LabConfig().updated({"mode": "lqr"})
    cached_design(rig, other, mvar(rig), tmp_path)
    entry = tmp_path / f"{cache_key(rig, other, mvar(rig))}.pickle"
    entry.rename(tmp_path / f"{cache_key(rig, LabConfig(), mvar(rig))}.pickle")   # under the default's name
    with caplog.at_level(logging.WARNING, logger="backend.runtime.design_cache"):
        got = cached_design(rig, LabConfig(), mvar(rig), tmp_path)
    assert got.config == LabConfig() and len(designs) == 2
    assert any("another design" in r.getMessage() for r in caplog.records)


def test_off_unless_set(tmp_path, rig, designs, monkeypatch):
    monkeypatch.delenv(design_cache.ENV, raising=False)
    monkeypatch.chdir(tmp_path)
    cached_design(rig, LabConfig(), mvar(rig))
    cached_design(rig, LabConfig(), mvar(rig))
    assert len(designs) == 2 and not list(tmp_path.iterdir())
    monkeypatch.setenv(design_cache.ENV, str(tmp_path / "designs"))
    cached_design(rig, LabConfig(), mvar(rig))
    cached_design(rig, LabConfig(), mvar(rig))
    assert len(designs) == 3 and len(list((tmp_path / "designs").glob("*.pickle"))) == 1


def test_the_backends_start_reads_it(tmp_path, rig, designs, monkeypatch):
    from backend.runtime.spec import backend_spec

    monkeypatch.setenv(design_cache.ENV, str(tmp_path))
    spec, var = backend_spec("default", None, "sim", "client", [], [])
    again, _ = backend_spec("default", None, "sim", "client", [], [])
    assert len(designs) == 1 and same(spec.design, again.design)
    assert (tmp_path / f"{cache_key(spec.design.params, spec.design.config, var)}.pickle").is_file()

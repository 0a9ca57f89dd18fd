"""The calibration wizard as a person walks it in the browser, on a simulated rig whose truth differs
from its file: zero at rest, feed-forward, Arm, hover, trim, KILL, review, name, Save; then the rig
file, its backup and the backend's design are checked. A phone page then shows the saved values.

The hover and trim steps need the arm held level for tens of seconds by feedback from what the
rig does: the test's pilot holds it through the bus joystick (``cmd/joystick``, as a gamepad
would), because the page's stick cannot be steered by feedback that long from the test."""

from __future__ import annotations

import re
import time
import tomllib

import numpy as np
import pytest

from backend.bus import keys
from backend.runtime.calibration import REST_RATE
from plant.params import params_from_dict
from tests.app.conftest import CALIB_RIG, PHONE, click, close_notices, number_box, open_console, serving, wait_until
from tests.labproc import Client, free_port, helilab, stop, wait_for
from tests.runtime.calib_pilot import LevelPilot
from tests.runtime.test_calibration import NOISE, TRUE_VS, rig_files, true_trim

K = keys.RigKeys(CALIB_RIG)
LEVEL_S = 6                           # seconds of level flight per measurement



@pytest.fixture(scope="module")
def calib_lab(tmp_path_factory, lab):
    """A second rig on the shared lab's router (which lists it): a backend whose rig file the wizard
    rewrites and whose simulated truth differs from that file, and an open console for it. Its
    own processes: the shared rig flies the repository's rig file, which no test may rewrite."""
    tmp = tmp_path_factory.mktemp("calibui")
    rig, truth = rig_files(tmp, CALIB_RIG)
    net = ("--connect", lab.endpoint, "--lab-config", str(lab.lab_config))
    port = free_port()
    backend = helilab("backend", *net, "--rig", str(rig), "--sim-truth", str(truth))
    client = Client(lab.endpoint, CALIB_RIG, lab_config=lab.lab_config)
    ui = None
    try:
        try:
            client.wait_alive(240)        # its loop and designs: minutes on a machine this loaded
        except TimeoutError:
            raise AssertionError(f"the backend did not come alive: {stop(backend)[-2000:]}") from None
        ui = helilab("ui", "--rig", str(rig), *net, "--port", str(port))
        wait_for(lambda: serving(port) or ui.poll() is not None, 180, "the console")
        assert ui.poll() is None, stop(ui)[-2000:]
        yield client, rig, truth, f"http://127.0.0.1:{port}"
    finally:
        client.close()
        if ui is not None:
            stop(ui)
        stop(backend)


def wizard_text(pg, pattern: str, timeout: float = 90.0, c: Client | None = None) -> str:
    """The first paragraph of the page matching ``pattern`` (waited for; the wizard's state if not)."""
    loc = pg.locator("p:visible", has_text=re.compile(pattern)).first
    try:
        loc.wait_for(timeout=timeout * 1000)
    except Exception:
        raise AssertionError(f"no {pattern!r} on the page; the wizard: {state(c) if c else '?'}") from None
    return loc.inner_text()


def console(browser, url: str, **kw):
    """``open_console``, once more if the first page did not draw in its time (a machine this loaded
    can take longer than its 30 s to render the first frame in software)."""
    try:
        return open_console(browser, url, **kw)
    except Exception:
        for ctx in list(browser.contexts):
            ctx.close()
        return open_console(browser, url, **kw)


def press_until(pg, button: str, pattern: str, c: Client, tries: int = 3, wait_s: float = 20.0) -> str:
    """Press ``button`` until the page shows ``pattern``; after a refusal (a loaded machine's
    telemetry late, say) the button is pressed again, as a person would."""
    for _ in range(tries):
        before = last_refusal(pg)
        pg.get_by_role("button", name=button).click()
        deadline = time.monotonic() + wait_s
        while time.monotonic() < deadline:
            found = pg.locator("p:visible", has_text=re.compile(pattern))
            if found.count():
                return found.first.inner_text()
            if last_refusal(pg) not in ("", before):
                break
            pg.wait_for_timeout(200)
        pg.wait_for_timeout(1000)
    raise AssertionError(f"{button}: no {pattern!r}; the page said {last_refusal(pg)!r}; the wizard: {state(c)}")


def last_refusal(pg) -> str:
    loc = pg.locator("p:visible", has_text=re.compile("^refused"))
    return loc.first.inner_text() if loc.count() else ""


def at_rest(c: Client, seconds: float = 1.2) -> bool:
    """The last ``seconds`` of telemetry (at least that long) show the arm still, as the wizard's
    zero asks: no reading's slope reaches ``REST_RATE``."""
    now = time.monotonic()
    got = [(t, tm.y) for t, tm in list(c.telemetry) if t >= now - seconds]
    if not got or got[0][0] > now - seconds + 0.1:
        return False
    t = np.array([g[0] for g in got])
    ys = np.array([g[1] for g in got])
    return bool(np.all(np.abs(np.polyfit(t - t[0], ys, 1)[0]) < REST_RATE)) if len(t) > 10 else False


def state(c: Client) -> dict:
    return c.query(K.calibration, {})[1]["state"]


def test_a_person_walks_the_wizard_and_saves_the_rig(browser, calib_lab):
    c, rig, truth, url = calib_lab
    pg = console(browser, url, viewport={"width": 1000, "height": 700})   # fewer pixels to render in software
    pg.set_default_timeout(90000)                                  # a loaded machine's page answers slowly
    try:
        pg.get_by_text("Calibration", exact=True).click()
        pg.get_by_role("button", name="Zero encoders").wait_for(timeout=10000)
        assert "V_s* 6.880 V" in wizard_text(pg, "^rig file")
        wait_until(lambda: at_rest(c), 30, "the arm at rest for a second")
        rest = press_until(pg, "Zero encoders", "^zeroed at", c)
        assert "zeroed at" in rest and "not steady" not in rest, rest
        rest = state(c)["steps"]["rest"]                         # the arm on its table stop, -29.5 degrees
        assert rest["steady"] and rest["reading_deg"]["e"] == pytest.approx(-29.5, abs=0.3), rest
        pg.get_by_role("button", name="Feed-forward").click()
        wait_until(lambda: c.status and c.status[-1]["mode"] == "feedforward", 10, "feed-forward")
        close_notices(pg)                           # the toolkit's WebGL notice can come late, over Arm
        click(pg, pg.get_by_role("button", name="Arm", exact=True))
        wait_until(lambda: c.status[-1]["armed"], 10, "armed")
        pilot = LevelPilot(c, CALIB_RIG, joystick=True)
        pilot.start()
        try:
            # six seconds of level flight per measurement rather than the default fifteen (within
            # 1 % of the truth all the same); typed as a person types a number
            box = number_box(pg, "Level [s]")
            box.fill(str(LEVEL_S))
            box.press("Enter")
            wait_until(lambda: abs(c.latest().y[1]) < 0.01, 60, "the arm held level")
            press_until(pg, "Measure hover", "^measuring: ", c)          # it says it is measuring
            hover = wizard_text(pg, "measured: V_s\\*", 120, c)
            press_until(pg, "Measure trim", "^measuring: V_d|^measuring: [0-9]|measured: V_d trim", c)
            trim = wizard_text(pg, "measured: V_d trim", 120, c)
        finally:
            pilot.stop()
        assert not pilot.errors
        got = state(c)["steps"]
        assert got["hover"]["need_s"] == LEVEL_S and got["trim"]["need_s"] == LEVEL_S, got   # the page's number
        assert LEVEL_S <= got["hover"]["level_s"] < 15 and LEVEL_S <= got["trim"]["level_s"] < 15, got
        assert got["hover"]["value"] == pytest.approx(TRUE_VS, rel=0.01), got["hover"]
        assert got["trim"]["value"] == pytest.approx(true_trim(truth), rel=0.10), got["trim"]
        assert f"{got['hover']['value']:.3f} V" in hover and f"{got['trim']['value']:.3f} V" in trim
        close_notices(pg)
        click(pg, pg.get_by_role("button", name="KILL").first)
        wait_until(lambda: not c.status[-1]["armed"], 10, "killed")
        before = c.query(K.config, {})[1]["design"]
        pg.get_by_role("button", name="Review").click()
        table = pg.locator('table[data-review="1"]').first
        table.wait_for(timeout=15000)
        text = table.inner_text()
        assert "6.8800" in text and f"{round(got['hover']['value'], 4):.4f}" in text and "LQR + I K" in text
        # the toolkit's text box has no id for its label: it is the first input after the label
        box = pg.locator("label", has_text=re.compile("^Calibrated by$")).first.locator("xpath=following::input[1]")
        box.fill("Tess TA")
        box.press("Enter")
        pg.wait_for_timeout(300)
        pg.get_by_role("button", name="Save").click()
        saved = wizard_text(pg, "saved by", 20)
        assert "Tess TA" in saved and ".toml.bak" in saved
        wait_for(lambda: any(e.get("event") == "calibrated" for e in list(c.events)), 5, "the calibrated event")
    finally:
        pg.context.close()
    written = params_from_dict(tomllib.loads(rig.read_text()))
    assert written.v_s_star == round(got["hover"]["value"], 4) and written.v_d_trim == round(got["trim"]["value"], 4)
    assert "# calibrated by Tess TA at" in rig.read_text()
    backups = list(rig.parent.glob("rig.*.toml.bak"))
    assert len(backups) == 1 and params_from_dict(tomllib.loads(backups[0].read_text())).v_s_star == 6.88
    after = c.query(K.config, {})[1]["design"]
    assert after["rig_params"]["v_s_star"] == written.v_s_star and after["K1"] < before["K1"]
    assert after["lqr_i"]["K"] != before["lqr_i"]["K"]
    assert NOISE > 0                                                 # the truth flew with noise on


def test_on_a_phone_the_wizard_shows_the_saved_rig(browser, calib_lab):
    c, rig, _, url = calib_lab
    pg = console(browser, url, **PHONE)
    pg.set_default_timeout(90000)
    try:
        pg.get_by_text("Calibration", exact=True).tap()
        pg.get_by_role("button", name="Refresh").tap()
        want = params_from_dict(tomllib.loads(rig.read_text())).v_s_star
        wait_until(lambda: f"V_s* {want:.3f} V" in wizard_text(pg, "^rig file", 10), 15, "the saved V_s*")
        before = state(c)["steps"]["rest"].get("zeroed_seq")
        for _ in range(3):                                            # disarmed at rest: allowed from a phone
            pg.get_by_role("button", name="Zero encoders").tap()
            try:
                wait_until(lambda: state(c)["steps"]["rest"].get("zeroed_seq") != before, 10, "zeroed again")
                break
            except AssertionError:
                continue                                              # refused on a loaded machine: again
        assert state(c)["steps"]["rest"].get("zeroed_seq") != before, last_refusal(pg)
        wait_until(lambda: state(c)["steps"]["rest"].get("steady"), 20, "the new zero steady")
    finally:
        pg.context.close()

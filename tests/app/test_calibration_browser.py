"""The Tool calibration panel in a real browser (issue 28): the browser holding control records
the simulated hand's pivot, both pages see the spread and a running fit's RMS while it records,
the solved tip on the page is the room's true tip within 1 mm, and saving puts it in the device
file's [calibration.pointer] with the operator's comments kept; a viewer can neither record nor
save."""

from __future__ import annotations

import re
import sys

import numpy as np
import pytest

from tests.app_harness import browser, open_page, running_app, shot, wait_notification  # noqa: F401

if sys.version_info >= (3, 11):
    import tomllib
else:  # pragma: no cover - Python 3.10
    import tomli as tomllib

pytestmark = pytest.mark.browser

LAB = "# the bench in room 2\n[robot]\nkind = \"simulated\"  # no robot driver yet\n"
NUMBER = r"-?\d+\.\d\d"


@pytest.fixture(scope="module")
def app(tmp_path_factory):
    lab = tmp_path_factory.mktemp("lab") / "lab.toml"
    lab.write_text(LAB)
    yield from running_app(tmp_path_factory, "calibration", devices=lab)


def click(page, name: str) -> None:
    page.wait_for_function(
        "n => { const b = [...document.querySelectorAll('button')].find(b => b.textContent.trim() === n); return b && !b.disabled; }",
        arg=name)
    page.get_by_role("button", name=name, exact=True).click()


def test_record_a_pivot_see_it_live_solve_and_save_into_the_device_file(app, browser):
    from stimnav.app.controllers.control import ControlError

    viewer, vui, _ = open_page(browser, app, 1)
    holder, hui, _ = open_page(browser, app, 2)
    for page in (viewer, holder):
        page.get_by_text("Tool calibration", exact=True).first.click()
        page.get_by_text("No pivot recorded yet.").first.wait_for()
    holder.get_by_role("button", name="Take control").click()
    viewer.get_by_text("Watching: take control (top of the panel) to record or save.").first.wait_for()
    assert viewer.get_by_role("button", name="Start recording", exact=True).is_disabled()
    with pytest.raises(ControlError):
        app.calibration.start(vui.client_id)

    click(holder, "Start recording")
    # live, on both pages: a spread that is enough and the running fit's RMS
    for page in (holder, viewer):
        page.get_by_text(re.compile(r"rotation spread \d+\.\d° \(enough")).first.wait_for(timeout=60000)
        page.get_by_text(re.compile(rf"running fit: RMS {NUMBER} mm")).first.wait_for(timeout=60000)
    shot(holder, "28_pivot_recording")
    click(holder, "Stop and solve")
    wait_notification(holder, "Pointer tip found")
    text = holder.get_by_text(re.compile(r"Tip \(")).first.inner_text()
    tip = np.array([float(x) for x in re.search(rf"\(({NUMBER}), ({NUMBER}), ({NUMBER})\)", text).groups()])
    assert np.linalg.norm(tip - app.room.pivot.tip_mm) < 1.0, (tip, app.room.pivot.tip_mm)
    viewer.get_by_text(re.compile(r"Tip \(")).first.wait_for()
    assert viewer.get_by_role("button", name="Save to the device file", exact=True).is_disabled()
    with pytest.raises(ControlError):
        app.calibration.save(vui.client_id)

    click(holder, "Save to the device file")
    wait_notification(holder, "into the device file lab.toml")
    path = app.config.devices
    saved = tomllib.loads(path.read_text())["calibration"]["pointer"]
    np.testing.assert_allclose(saved["tip_mm"], tip, atol=0.006)  # the page shows 2 decimals
    assert np.linalg.norm(np.array(saved["tip_mm"]) - app.room.pivot.tip_mm) < 1.0
    assert path.read_text().startswith(LAB.split("\n")[0]) and "# no robot driver yet" in path.read_text()
    viewer.get_by_text(f"saved to {path}").first.wait_for()
    shot(holder, "28_pivot_saved")

    # the tool's marker with the calibrated pointer: one button per divot, FRE and residuals live
    divots = list(app.calibration.touches.design)
    assert viewer.get_by_role("button", name=f"Touch {divots[0]}", exact=True).is_disabled()
    for name in divots:
        click(holder, f"Touch {name}")
        holder.get_by_text(re.compile(rf"{name}: touched")).first.wait_for()
    for page in (holder, viewer):
        page.get_by_text(re.compile(rf"marker_from_tool found, FRE {NUMBER} mm over {len(divots)} divots")).first.wait_for()
    for name in divots:
        holder.get_by_text(re.compile(rf"{name}: touched, residual {NUMBER} mm")).first.wait_for()
    click(holder, "Save the tool calibration")
    wait_notification(holder, f"[calibration.tools.{app.tool}]")
    tool = tomllib.loads(path.read_text())["calibration"]["tools"][app.tool]
    from stimnav.registration.frames import pose_difference

    dist, ang = pose_difference(np.array(tool["marker_from_tool"]), app.room.marker_from_tool_true)
    # The accuracy of single-frame touches is test_calibration.py's (a solved pivot, 30 seeds: at
    # most 1.1 mm and 0.9 deg). Here the tip is the pivot recorded live in the browser, up to 1 mm
    # off (above), and its error carries into the tool's pose: one run of eight gave 1.48 mm and
    # 1.14 deg. The bound is the two added: the page's flow lands the calibration there, no nearer.
    assert dist < 2.5 and np.degrees(ang) < 2.0, (dist, np.degrees(ang))
    np.testing.assert_allclose(tool["tip_mm"], saved["tip_mm"])  # the tip just saved
    shot(holder, "28_tool_marker")
    viewer.close()
    holder.close()

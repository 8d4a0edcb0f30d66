"""In the browser, a real stimulator (`serve --devices lab.toml`, here a MagVenture at the
other end of a pseudo-terminal speaking its protocol): the Stimulation panel shows the
device's state, a viewer cannot arm or fire, the browser holding control arms it and its
pulses cross the line, a hot coil disarms it and every page shows the fault."""

from __future__ import annotations

import pytest

from tests.app_harness import browser, open_page, running_app, wait_notification  # noqa: F401
from tests.robots.devices.wire_fakes import FakeMagVenture, wait_until

pytestmark = pytest.mark.browser


@pytest.fixture(scope="module")
def fake():
    f = FakeMagVenture()
    f.temperature_c = 24.0
    yield f
    f.close()


@pytest.fixture(scope="module")
def app(tmp_path_factory, fake):
    lab = tmp_path_factory.mktemp("lab") / "lab.toml"
    lab.write_text(f'[stimulator]\nkind = "magventure"\nport = "{fake.port}"\ntimeout_s = 0.5\n'
                   'reply_wait_s = 0.01\nmin_interval_s = 0.001\n')
    yield from running_app(tmp_path_factory, "stimulator-device", tool="coil", devices=lab)


def test_the_panel_shows_the_device_and_only_the_holder_arms_and_fires(app, browser, fake):
    from stimnav.app.controllers.control import ControlError

    viewer, vui, _ = open_page(browser, app, 1)
    holder, hui, _ = open_page(browser, app, 2)
    for page in (viewer, holder):
        page.get_by_text("Stimulation (TMS motor)", exact=True).first.click()
        page.get_by_text("Stimulator: magventure on").first.wait_for()
    # nobody holds control: a simulated session would run for anyone, a real stimulator does not
    viewer.get_by_role("button", name="Hunt motor threshold (ML-PEST)").click()
    wait_notification(viewer, "does not hold control")
    assert fake.fire_commands() == 0 and not fake.armed
    holder.get_by_role("button", name="Take control").click()
    viewer.get_by_text("Take control to arm or fire.").first.wait_for()
    arm_v = viewer.get_by_role("button", name="Arm stimulator", exact=True)
    assert arm_v.is_disabled()
    with pytest.raises(ControlError):
        app.stimulation.arm(vui.client_id, 0)
    assert not fake.armed

    arm_h = holder.get_by_role("button", name="Arm stimulator", exact=True)
    arm_h.click()
    for page in (viewer, holder):
        page.get_by_text("ARMED").first.wait_for()
        page.get_by_text("coil 24.0 °C").first.wait_for()
    assert fake.armed
    holder.get_by_role("button", name="Hunt motor threshold (ML-PEST)").click()
    wait_notification(holder, "Resting motor threshold (ML-PEST)", timeout_ms=90000)
    samples = app.stimulation.state["session"].stimulator.samples
    assert len(samples) == 20 and all(s.fired for s in samples)
    assert wait_until(lambda: fake.fired == 20) and fake.fire_commands() == 20

    fake.temperature_c = 44.0  # the status poll sees it between pulses
    for page in (viewer, holder):
        page.get_by_text("FAULT").first.wait_for(timeout=15000)
    assert wait_until(lambda: not fake.armed)
    holder.get_by_role("button", name="Hunt motor threshold (ML-PEST)").click()
    wait_notification(holder, "pulse refused")
    assert fake.fire_commands() == 20
    viewer.close()
    holder.close()

"""The tele-operation's control rule without a browser: only the holder of control moves the
operator's hand (and so the wrist); a refusal becomes a notification, not a traceback."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
import viser

from stimnav.app.controllers.control import Control, ControlError
from stimnav.app.controllers.teleop import TeleopStation
from stimnav.app.panel_host import from_user


@pytest.fixture()
def station():
    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    st = TeleopStation(server, Control())
    yield st
    st.close()
    server.stop()


def _follow(st: TeleopStation, seconds: float) -> None:
    """Run the loop as the panel's poller does: the hand's intent, then the control periods."""
    for _ in range(int(seconds / 0.05)):
        st.live.set_intent(st.intent_from_handle())
        st.live.step(int(round(0.05 / st.live.cfg.dt)))


def test_only_the_holder_moves_the_hand_and_so_the_wrist(station):
    st, control = station, station.control
    axis = st.scene_from_master[:3, 2]  # the grip's slide axis, toward the head
    tip0, intent0 = st.tip_mm.copy(), st.intent_from_handle()
    wrist0 = st.live.state().wrist.copy()
    with pytest.raises(ControlError):
        st.move_hand(None, tip0 + 6.0 * axis)  # nobody holds control
    assert control.take(1)
    for cid in (2, None):
        with pytest.raises(ControlError):
            st.move_hand(cid, tip0 + 6.0 * axis)
        with pytest.raises(ControlError):
            st.set_roll(cid, 10.0)
    assert np.array_equal(st.tip_mm, tip0) and st.roll_deg == 0.0
    _follow(st, 1.0)
    assert np.allclose(st.live.state().wrist, wrist0, atol=1e-9)  # refused: nothing moved

    st.move_hand(1, tip0 + 3.0 * axis)
    st.set_roll(1, 10.0)
    intent = st.intent_from_handle()
    assert intent[3] == pytest.approx(intent0[3] + 3.0, abs=1e-6)  # 3 mm further along the slide
    assert intent[2] == pytest.approx(np.radians(10.0), abs=1e-9)
    _follow(st, 4.0)
    w = st.live.state().wrist
    assert w[3] == pytest.approx(intent[3], abs=0.1) and w[2] == pytest.approx(np.radians(10.0), abs=np.radians(0.2))


def test_stop_holds_the_wrist_until_reset(station):
    st = station
    assert st.stop("STOP pressed") is True
    assert st.stop("again") is False
    assert st.live.state().stopped and st.live.state().stop_reason == "operator_stop"
    st.live.reset_stop("browser 1")
    assert not st.live.state().stopped


def test_a_refusal_reaches_the_user_as_a_notification():
    host = SimpleNamespace(errors=[], notices=[])
    host.notify = lambda title, body, color="blue", seconds=8.0: host.notices.append((title, body, color))
    control = Control()
    control.take(1)
    cb = from_user(lambda event: control.require(2))
    cb.ui = host
    cb(SimpleNamespace(client=object()))
    assert host.notices == [("Cannot do that", "this browser does not hold control of the robot; press 'Take control' first", "red")]
    assert host.errors == []
    cb(SimpleNamespace(client=None))  # a value set from Python is not the user's: ignored
    assert len(host.notices) == 1

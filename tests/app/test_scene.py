"""Scene helpers against independent references."""

from __future__ import annotations

import numpy as np
import viser.transforms as vtf

from stimnav.app.controllers.run import tool_errors
from stimnav.app.scene import coil_mesh, transducer_meshes, wxyz_of


def test_quaternion_of_rotation_matches_viser_including_half_turns():
    rng = np.random.default_rng(1)
    Rs = [vtf.SO3.exp(rng.normal(size=3) * 2.0).as_matrix() for _ in range(500)]
    Rs += [vtf.SO3.exp(np.pi * np.eye(3)[i] * (1 - 1e-9)).as_matrix() for i in range(3)]
    for R in Rs:
        a, b = wxyz_of(R), vtf.SO3.from_matrix(R).wxyz
        assert min(np.abs(a - b).max(), np.abs(a + b).max()) < 1e-9


def test_tool_geometry_faces_the_head_along_z():
    c = coil_mesh()
    assert c.bounds[1, 2] <= 1e-9  # nothing of the coil passes its contact face into the head
    assert c.bounds[1, 0] > 100.0  # the handle along +x (planning.targets.target' angle convention)
    housing, beam, focus = transducer_meshes(30.0)
    assert abs(beam.bounds[1, 2]) < 1e-9 and abs(beam.bounds[0, 2] + 30.0) < 1e-9  # beam ends at the focus
    assert housing.bounds[1, 2] <= -30.0 + 1e-9


def test_tool_errors_beam_ignores_roll_pose_does_not():
    T = np.eye(4)
    R = vtf.SO3.from_z_radians(0.3).as_matrix()  # a roll about the tool axis
    U = np.eye(4)
    U[:3, :3] = R
    U[:3, 3] = [0.0, 0.3, 0.4]
    b = tool_errors("focus_beam", U, T)
    p = tool_errors("pose", U, T)
    assert abs(b.position_mm - 0.5) < 1e-12 and b.angle_deg < 1e-9
    assert abs(p.angle_deg - np.degrees(0.3)) < 1e-9


def test_the_live_tool_is_sent_when_it_moves_and_not_while_it_lies_still():
    import viser

    from stimnav.app.scene import ToolScene

    server = viser.ViserServer(host="127.0.0.1", port=0, verbose=False)
    try:
        scene = ToolScene(server, "coil")
        T = np.eye(4)
        T[:3, :3] = vtf.SO3.from_x_radians(0.4).as_matrix()
        T[:3, 3] = [10.0, -20.0, 70.0]
        assert scene.show_live(T) and scene.live.visible
        assert np.allclose(scene.live.position, T[:3, 3])
        assert not scene.show_live(T.copy())  # the same pose again: nothing to send
        U = T.copy()
        U[2, 3] += 1e-6  # a micrometre is a move
        assert scene.show_live(U) and np.allclose(scene.live.position, U[:3, 3])
        assert scene.show_live(None) and not scene.live.visible
        assert not scene.show_live(None)
        assert scene.show_live(U) and scene.live.visible  # seen again where it was
    finally:
        server.stop()

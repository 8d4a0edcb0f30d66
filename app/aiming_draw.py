"""Pictures for the aiming view, drawn with OpenCV into numpy images:

- the bullseye: the scene as seen looking down the planned tool axis (planned tool x to
  the right, y down, z into the page), with tolerance rings, the live tool centre, where the
  live axis reaches the target depth (the gap between the two dots is the tilt), a tick for
  the self-rotation and a depth bar;
- MRI slices resliced along the live tool axis: two planes containing the axis (tool x-z
  and y-z), sampled from the volume in image mm, as Brainsight and SlicerIGT show them.
"""

from __future__ import annotations

import math

import cv2
import numpy as np

from stimnav.planning.placement.aiming import AimingErrors, AimingTolerance

GREEN = (40, 170, 60)
RED = (210, 40, 40)
GREY = (150, 150, 150)
BLUE = (40, 90, 240)
ORANGE = (255, 140, 0)


def _pt(x_mm: float, y_mm: float, c: float, s: float) -> tuple[int, int]:
    return int(round(c + s * x_mm)), int(round(c + s * y_mm))


def bullseye(
    planned: np.ndarray,
    live: np.ndarray | None,
    errors: AimingErrors | None,
    tol: AimingTolerance,
    target_mm: np.ndarray | None = None,
    size_px: int = 260,
    radius_mm: float = 20.0,
) -> np.ndarray:
    """RGB uint8 image (size_px x size_px + a depth bar) of the live pose against the plan."""
    W = size_px + 50
    img = np.full((size_px, W, 3), 255, np.uint8)
    c = size_px / 2.0
    s = (size_px / 2.0 - 8) / radius_mm  # px per mm
    on = errors is not None and errors.on_target
    frame_col = GREEN if on else RED if errors is not None else GREY
    for r_mm in (5.0, 10.0, 20.0):
        cv2.circle(img, _pt(0, 0, c, s), int(round(r_mm * s)), GREY, 1, cv2.LINE_AA)
    cv2.circle(img, _pt(0, 0, c, s), int(round(tol.scalp_mm * s)), GREEN, 2, cv2.LINE_AA)
    cv2.line(img, (int(c), 4), (int(c), size_px - 4), (210, 210, 210), 1)
    cv2.line(img, (4, int(c)), (size_px - 4, int(c)), (210, 210, 210), 1)
    cv2.putText(img, "+x", (size_px - 26, int(c) - 4), cv2.FONT_HERSHEY_SIMPLEX, 0.4, GREY, 1, cv2.LINE_AA)
    cv2.putText(img, "+y", (int(c) + 4, size_px - 8), cv2.FONT_HERSHEY_SIMPLEX, 0.4, GREY, 1, cv2.LINE_AA)
    if live is not None and errors is not None:
        Pinv_R = planned[:3, :3].T
        o = Pinv_R @ (live[:3, 3] - planned[:3, 3])
        z = Pinv_R @ live[:3, 2]
        xl = Pinv_R @ live[:3, 0]
        depth = float((Pinv_R @ (np.asarray(target_mm, float) - planned[:3, 3]))[2]) if target_mm is not None else 0.0
        depth = max(depth, 20.0)  # a transducer's focus is its origin: show the tilt 20 mm down
        # where the live axis reaches the plane `depth` below the planned origin
        k = (depth - o[2]) / z[2] if abs(z[2]) > 1e-6 else 0.0
        a = o + k * z
        lim = radius_mm * 0.98

        def clip(x, y):
            r = math.hypot(x, y)
            return (x, y) if r <= lim else (x * lim / r, y * lim / r)

        ox, oy = clip(o[0], o[1])
        ax, ay = clip(a[0], a[1])
        cv2.line(img, _pt(ox, oy, c, s), _pt(ax, ay, c, s), ORANGE, 2, cv2.LINE_AA)
        cv2.circle(img, _pt(ax, ay, c, s), 5, ORANGE, -1, cv2.LINE_AA)
        cv2.circle(img, _pt(ox, oy, c, s), 7, BLUE, -1, cv2.LINE_AA)
        # self-rotation: the live x axis as a tick from the live centre
        n = math.hypot(xl[0], xl[1])
        if n > 1e-6:
            tx, ty = ox + 4.0 * xl[0] / n, oy + 4.0 * xl[1] / n
            cv2.line(img, _pt(ox, oy, c, s), _pt(tx, ty, c, s), (0, 0, 0), 2, cv2.LINE_AA)
        # depth bar: +-10 mm, tolerance band, live depth
        x0 = size_px + 15
        top, bot = 10, size_px - 10
        mid = (top + bot) / 2
        per = (bot - top) / 20.0
        cv2.rectangle(img, (x0, top), (x0 + 20, bot), GREY, 1)
        cv2.rectangle(img, (x0, int(mid - tol.depth_mm * per)), (x0 + 20, int(mid + tol.depth_mm * per)), (200, 235, 200), -1)
        dz = max(-10.0, min(10.0, errors.depth_mm))
        yd = int(round(mid + dz * per))
        cv2.line(img, (x0 - 4, yd), (x0 + 24, yd), GREEN if abs(errors.depth_mm) <= tol.depth_mm else RED, 3)
        cv2.putText(img, "depth", (x0 - 8, size_px - 1), cv2.FONT_HERSHEY_SIMPLEX, 0.35, GREY, 1, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (W - 1, size_px - 1), frame_col, 4)
    label = "no plan / no tool" if errors is None else ("ON TARGET" if on else "off target")
    cv2.putText(img, label, (10, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.55, frame_col, 2, cv2.LINE_AA)
    return img


def reslice_along_axis(
    volume,
    image_from_tool: np.ndarray,
    window,
    axis: int,
    half_width_mm: float = 50.0,
    above_mm: float = 30.0,
    below_mm: float = 70.0,
    spacing_mm: float = 1.0,
    target_mm: np.ndarray | None = None,
    planned: np.ndarray | None = None,
) -> np.ndarray:
    """The volume on the plane through the live tool origin spanned by tool axis `axis`
    (0: x, 1: y) and the tool z: columns along that axis, rows along z (into the head going
    down), the tool axis as the vertical orange line. RGB uint8."""
    if axis not in (0, 1):
        raise ValueError(f"reslice axis must be 0 (tool x) or 1 (tool y), got {axis}")
    T = np.asarray(image_from_tool, float)
    u = np.arange(-half_width_mm, half_width_mm + 1e-9, spacing_mm)
    v = np.arange(-above_mm, below_mm + 1e-9, spacing_mm)
    U, V = np.meshgrid(u, v)
    pts = T[:3, 3] + U[..., None] * T[:3, axis] + V[..., None] * T[:3, 2]
    vals = volume.sample(pts.reshape(-1, 3)).reshape(U.shape)
    grey = window.apply(vals)
    img = np.dstack([grey, grey, grey]).copy()

    def px(p_mm: np.ndarray) -> tuple[tuple[int, int], float]:
        d = p_mm - T[:3, 3]
        return (int(round((d @ T[:3, axis] + half_width_mm) / spacing_mm)),
                int(round((d @ T[:3, 2] + above_mm) / spacing_mm))), float(abs(d @ T[:3, 1 - axis]))

    if planned is not None:
        P = np.asarray(planned, float)
        a, _ = px(P[:3, 3] - above_mm * P[:3, 2])
        b, _ = px(P[:3, 3] + below_mm * P[:3, 2])
        cv2.line(img, a, b, GREEN, 1, cv2.LINE_AA)
    x0 = int(round(half_width_mm / spacing_mm))
    cv2.line(img, (x0, 0), (x0, img.shape[0] - 1), ORANGE, 1, cv2.LINE_AA)
    y0 = int(round(above_mm / spacing_mm))
    cv2.line(img, (x0 - 6, y0), (x0 + 6, y0), ORANGE, 1, cv2.LINE_AA)
    if target_mm is not None:
        p, off = px(np.asarray(target_mm, float))
        # the target is drawn when it lies near this plane (full circle) or further (ring)
        cv2.circle(img, p, 3, RED, -1 if off < 3.0 else 1, cv2.LINE_AA)
    return img

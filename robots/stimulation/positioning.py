"""Where the robot really puts the coil when the session places it directly (no full robot
run per site): the commanded pose perturbed by a positioning error, drawn once per move and
held while the site's pulses fire.

Numbers for zorn2012 under closed-loop control: tangential error mean 0.6 mm (Zorn et al.
2012, Table I, closed loop; Rayleigh-distributed offset in the coil plane with that mean);
the force-controlled contact keeps the coil on the scalp, so the error along the axis is
taken as 0.3 mm sd and the orientation error as 0.3 deg sd about a random axis (assumed:
the paper gives no per-axis orientation figure under closed loop).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from stimnav.registration.frames import axis_angle


@dataclass(frozen=True)
class PlacementError:
    tangential_mean_mm: float = 0.6
    normal_sd_mm: float = 0.3
    angle_sd_deg: float = 0.3
    source: str = "zorn2012 closed loop (Zorn et al. 2012 Table I tangential mean; normal and angle assumed)"

    def apply(self, pose: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        T = np.array(pose, float)
        sigma = self.tangential_mean_mm / math.sqrt(math.pi / 2.0)  # Rayleigh mean = sigma sqrt(pi/2)
        dx, dy = rng.normal(0.0, sigma, 2)
        dz = rng.normal(0.0, self.normal_sd_mm)
        axis = rng.normal(size=3)
        R = axis_angle(axis / np.linalg.norm(axis), math.radians(abs(rng.normal(0.0, self.angle_sd_deg))))
        out = T.copy()
        out[:3, :3] = R @ T[:3, :3]
        out[:3, 3] = T[:3, 3] + T[:3, :3] @ np.array([dx, dy, dz])
        return out

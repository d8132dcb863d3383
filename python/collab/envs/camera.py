"""Free-camera poses (the paper's camera). Plain values: MuJoCo is imported only when a pose
is turned into a `mujoco.MjvCamera`."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # pragma: no cover
    import mujoco


@dataclass(frozen=True)
class CameraPose:
    """A free MuJoCo camera."""

    azimuth: float = 145.0
    elevation: float = -25.0
    distance: float = 1.25
    lookat: tuple[float, float, float] = (0.0, 0.65, 0.0)

    def to_mjv(self) -> mujoco.MjvCamera:
        import mujoco

        cam = mujoco.MjvCamera()
        cam.type = mujoco.mjtCamera.mjCAMERA_FREE
        cam.azimuth = self.azimuth
        cam.elevation = self.elevation
        cam.distance = self.distance
        cam.lookat[:] = self.lookat
        return cam


#: The camera of the paper (from its authors' code): azimuth 145, elevation -25,
#: distance 1.25, lookat (0, 0.65, 0).
PAPER_CAMERA = CameraPose()

__all__ = ["PAPER_CAMERA", "CameraPose"]

"""Headless MuJoCo rendering from the paper's camera, fast by default.

Fast mode (default) turns off multisampling (``model.vis.quality.offsamples = 0``, read when
the GL context is made) and, after every ``update_scene``, shadows, reflections, skybox and
haze. On these 2-core machines (llvmpipe EGL) that takes 64x64 frames from ~4 fps to ~70-80
fps (measured by bench/runtime_bench.py). Always `close()` a renderer (or use it as a context
manager): a renderer left to the garbage collector prints an EGL traceback at exit.
"""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

from collections.abc import Mapping

import mujoco
import numpy as np

from .camera import PAPER_CAMERA, CameraPose

_SLOW_FLAGS = (
    mujoco.mjtRndFlag.mjRND_SHADOW,
    mujoco.mjtRndFlag.mjRND_REFLECTION,
    mujoco.mjtRndFlag.mjRND_SKYBOX,
    mujoco.mjtRndFlag.mjRND_HAZE,
)


class SceneRenderer:
    """Renders ``data`` of one MuJoCo model from one or more named free cameras."""

    def __init__(
        self,
        model: mujoco.MjModel,
        width: int = 64,
        height: int = 64,
        cameras: Mapping[str, CameraPose] | None = None,
        *,
        fast: bool = True,
    ) -> None:
        self.width, self.height, self.fast = int(width), int(height), fast
        if fast:
            model.vis.quality.offsamples = 0
        g = model.vis.global_
        if g.offwidth < self.width:
            g.offwidth = self.width
        if g.offheight < self.height:
            g.offheight = self.height
        self.cameras = dict(cameras or {"main": PAPER_CAMERA})
        self._mjv = {name: pose.to_mjv() for name, pose in self.cameras.items()}
        self._r: mujoco.Renderer | None = mujoco.Renderer(model, self.height, self.width)

    def render(self, data: mujoco.MjData, camera: str = "main") -> np.ndarray:
        """One HxWx3 uint8 RGB frame (a new array)."""
        if self._r is None:
            raise RuntimeError("renderer is closed")
        r = self._r
        r.update_scene(data, self._mjv[camera])
        if self.fast:
            flags = r.scene.flags
            for f in _SLOW_FLAGS:
                flags[f] = 0
        return r.render()

    def render_all(self, data: mujoco.MjData) -> dict[str, np.ndarray]:
        return {name: self.render(data, name) for name in self._mjv}

    def close(self) -> None:
        if self._r is not None:
            self._r.close()
            self._r = None

    def __enter__(self) -> SceneRenderer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


__all__ = ["CameraPose", "PAPER_CAMERA", "SceneRenderer"]

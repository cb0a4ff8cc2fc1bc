"""Rendering particles to pictures: additive splats, motion blur, cameras, tone mapping.

>>> from particlesim.render import Camera, render_frame, save_png
>>> img = render_frame(positions, colors, camera=Camera("perspective", (0, 0, 5)), width=640, height=480)
>>> save_png(img, "out.png", exposure="auto")
>>> render_trajectory_frame("run.h5", "last.png")          # the final frame of a trajectory

See docs/rendering.md. The kernels are in :mod:`particlesim.kernels.render`.
"""
from .camera import Camera
from .core import (FOOTPRINTS, SHAPES, TONEMAPS, Renderer, RenderError, auto_exposure, render_frame,
                   save_png, tonemap, write_image)
from .files import render_file, render_movie, render_trajectory_frame

__all__ = ["Camera", "Renderer", "RenderError", "render_frame", "tonemap", "save_png", "write_image",
           "auto_exposure", "SHAPES", "FOOTPRINTS", "TONEMAPS", "render_file", "render_movie",
           "render_trajectory_frame"]

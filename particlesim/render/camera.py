"""Cameras: where the picture is taken from, as a parameter array for the render kernels."""
import math

import numpy as np

ORTHOGRAPHIC = 0
PERSPECTIVE = 1
_KINDS = {"orthographic": ORTHOGRAPHIC, "ortho": ORTHOGRAPHIC, "perspective": PERSPECTIVE}


def _vec3(v, name):
    a = np.asarray(v, dtype=np.float64).reshape(-1)
    if a.shape != (3,) or not np.all(np.isfinite(a)):
        raise ValueError(f"camera {name} must be 3 finite numbers, got {v!r}")
    return a


class Camera:
    """A pinhole (perspective) or orthographic camera.

    Parameters
    ----------
    kind : 'perspective' or 'orthographic'
    position : (3,) eye point, length units
    look_at : (3,) point at the image centre
    up : (3,) world direction that points up in the image (need not be orthogonal to the
        view direction, only not parallel to it)
    fov : float, vertical field of view in degrees (perspective)
    view_height : float, the world extent shown from the bottom to the top of the
        image, length units (orthographic)
    near, far : float, depth range along the view direction that is drawn; defaults:
        perspective ``near`` = 1e-6 of the eye distance, orthographic ``near`` = -inf
        (everything in front of and behind the eye plane), ``far`` = +inf

    Screen convention: x to the right, y downwards; pixel ``(px, py)`` covers
    ``[px, px+1) x [py, py+1)``, so the look-at point projects to ``(width/2, height/2)``.
    A perspective camera maps camera coordinates ``(xc, yc, zc)`` to
    ``(W/2 + f xc/zc, H/2 - f yc/zc)`` with ``f = (H/2) / tan(fov/2)``; an orthographic one
    to ``(W/2 + s xc, H/2 - s yc)`` with ``s = H / view_height``.
    """

    def __init__(self, kind="perspective", position=(0.0, 0.0, 5.0), look_at=(0.0, 0.0, 0.0),
                 up=(0.0, 1.0, 0.0), fov=40.0, view_height=2.0, near=None, far=None):
        if kind not in _KINDS:
            raise ValueError(f"camera kind must be 'perspective' or 'orthographic', got {kind!r}")
        self.kind = "orthographic" if _KINDS[kind] == ORTHOGRAPHIC else "perspective"
        self.position = _vec3(position, "position")
        self.look_at = _vec3(look_at, "look_at")
        self.up = _vec3(up, "up")
        self.fov = float(fov)
        self.view_height = float(view_height)
        if self.kind == "perspective" and not 0.0 < self.fov < 180.0:
            raise ValueError(f"camera fov must be in (0, 180) degrees, got {fov}")
        if self.kind == "orthographic" and not self.view_height > 0.0:
            raise ValueError(f"camera view_height must be positive, got {view_height}")
        fwd = self.look_at - self.position
        dist = float(np.linalg.norm(fwd))
        if dist == 0.0:
            raise ValueError("camera position and look_at coincide")
        self.forward = fwd / dist
        right = np.cross(self.forward, self.up)
        rn = float(np.linalg.norm(right))
        if rn < 1e-9 * float(np.linalg.norm(self.up)) or rn == 0.0:
            raise ValueError("camera up is parallel to the view direction")
        self.right = right / rn
        self.true_up = np.cross(self.right, self.forward)
        if near is None:
            near = 1e-6 * dist if self.kind == "perspective" else -math.inf
        self.near = float(near)
        self.far = math.inf if far is None else float(far)
        if self.kind == "perspective" and not self.near > 0.0:
            raise ValueError(f"perspective camera needs near > 0, got {near}")
        if not self.far > self.near:
            raise ValueError(f"camera far ({self.far}) must exceed near ({self.near})")

    @classmethod
    def fit(cls, lo, hi, kind="perspective", up=(0.0, 1.0, 0.0), direction=None, fov=35.0,
            aspect=4 / 3, margin=1.08):
        """A camera that shows the whole box ``[lo, hi]``, looking at its centre.

        ``direction`` (from the centre towards the eye) defaults to a three-quarter view from
        slightly above: mostly along the horizontal axis closest to +z, with some elevation.
        """
        lo = _vec3(lo, "lo")
        hi = _vec3(hi, "hi")
        up = _vec3(up, "up")
        up = up / np.linalg.norm(up)
        centre = 0.5 * (lo + hi)
        radius = 0.5 * float(np.linalg.norm(hi - lo)) or 1.0
        if direction is None:
            # horizontal axes perpendicular to up
            z = np.array([0.0, 0.0, 1.0]) if abs(up[2]) < 0.9 else np.array([0.0, 1.0, 0.0])
            h1 = z - up * np.dot(z, up)
            h1 /= np.linalg.norm(h1)
            h2 = np.cross(up, h1)
            direction = 1.0 * h1 + 0.45 * h2 + 0.5 * up
        direction = _vec3(direction, "direction")
        direction = direction / np.linalg.norm(direction)
        if kind == "orthographic" or kind == "ortho":
            dist = 3.0 * radius
            vh = 2.0 * radius * margin / min(1.0, aspect)
            return cls("orthographic", centre + dist * direction, centre, up, view_height=vh)
        half = math.radians(fov) / 2
        # the bounding sphere fits the narrower of the two fields of view
        half_min = min(half, math.atan(math.tan(half) * aspect))
        dist = radius * margin / math.sin(half_min)
        return cls("perspective", centre + dist * direction, centre, up, fov=fov)

    def scale(self, width, height):
        """Focal length in pixels (perspective) or pixels per length unit (orthographic)."""
        if self.kind == "perspective":
            return 0.5 * height / math.tan(math.radians(self.fov) / 2)
        return height / self.view_height

    def params(self, width, height):
        """The kernel camera array ``[kind, eye, right, up, forward, scale, W, H, near, far]``
        (float64; the renderer casts it to its precision). Infinite depth limits are stored
        as +-1e30."""
        kind = PERSPECTIVE if self.kind == "perspective" else ORTHOGRAPHIC
        clamp = lambda v: max(-1e30, min(1e30, v))  # noqa: E731
        return np.concatenate([[kind], self.position, self.right, self.true_up, self.forward,
                               [self.scale(width, height), width, height,
                                clamp(self.near), clamp(self.far)]]).astype(np.float64)

    def project(self, points, width, height):
        """Host reference of the kernels' projection: (n, 3) points -> (n, 2) screen
        coordinates (NaN where not drawn)."""
        p = np.atleast_2d(np.asarray(points, dtype=np.float64)) - self.position
        xc, yc, zc = p @ self.right, p @ self.true_up, p @ self.forward
        s = self.scale(width, height)
        if self.kind == "perspective":
            with np.errstate(divide="ignore", invalid="ignore"):
                s = s / zc
        ok = (zc >= self.near) & (zc <= self.far)
        out = np.stack([0.5 * width + s * xc, 0.5 * height - s * yc], axis=1)
        out[~ok] = np.nan
        return out

    def __repr__(self):
        extra = f"fov={self.fov:g}" if self.kind == "perspective" else f"view_height={self.view_height:g}"
        return (f"Camera({self.kind!r}, position={self.position.tolist()}, "
                f"look_at={self.look_at.tolist()}, up={self.up.tolist()}, {extra})")

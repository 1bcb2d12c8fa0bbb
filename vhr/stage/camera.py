"""Pinhole cameras in the OpenCV convention, and their Mitsuba sensors.

``x_pix = K (R X + t)`` with world-to-camera rotation R and translation t; the camera
looks down its +z axis, x to the right, y down (OpenCV). Pixel centres are at integer
coordinates + 0.5 in Mitsuba's film, i.e. OpenCV pixel (u, v) covers [u, u+1) x [v, v+1)
with its centre at (u + 0.5, v + 0.5) in continuous coordinates. vhr uses the OpenCV
continuous convention throughout: the centre of the top-left pixel is (0, 0) and a
camera's principal point for a centred image is ((W - 1) / 2, (H - 1) / 2).
"""

from __future__ import annotations

from dataclasses import dataclass, field, replace

import numpy as np

from vhr.errors import check


@dataclass(frozen=True, eq=False)
class Camera:
    """One calibrated camera.

    Attributes
    ----------
    name: unique id within a rig, e.g. ``cam00``.
    K: (3, 3) intrinsics, fx == fy (Mitsuba's perspective sensor has square pixels).
    R: (3, 3) world-to-camera rotation; t: (3,) translation, metres.
    width, height: image size in pixels.
    dist: (5,) OpenCV distortion (k1, k2, p1, p2, k3), applied by :meth:`project` and
        inverted by :meth:`rays`; Mitsuba's renders are distortion-free.
    fps: frame rate (Hz); exposure_ms: shutter time; mono: monochrome sensor.
    """

    name: str
    K: np.ndarray
    R: np.ndarray
    t: np.ndarray
    width: int
    height: int
    dist: np.ndarray = field(default_factory=lambda: np.zeros(5))
    fps: float = 60.0
    exposure_ms: float = 2.0
    mono: bool = False

    def __post_init__(self) -> None:
        where = f"Camera({self.name!r})"
        K = np.asarray(self.K, dtype=np.float64)
        R = np.asarray(self.R, dtype=np.float64)
        t = np.asarray(self.t, dtype=np.float64).reshape(3)
        check(K.shape == (3, 3), where, "K", "a 3x3 matrix", K.shape)
        check(R.shape == (3, 3) and np.allclose(R @ R.T, np.eye(3), atol=1e-6) and np.linalg.det(R) > 0,
              where, "R", "a 3x3 rotation matrix", "non-orthonormal matrix")
        check(int(self.width) >= 1 and int(self.height) >= 1, where, "width/height", ">= 1 pixel", (self.width, self.height))
        check(K[0, 0] > 0 and K[1, 1] > 0, where, "K", "positive focal lengths", (K[0, 0], K[1, 1]))
        d = np.zeros(5)
        dd = np.asarray(self.dist, dtype=np.float64).reshape(-1)
        d[: min(5, dd.size)] = dd[:5]
        object.__setattr__(self, "K", K)
        object.__setattr__(self, "R", R)
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "dist", d)
        object.__setattr__(self, "width", int(self.width))
        object.__setattr__(self, "height", int(self.height))

    # -- construction ---------------------------------------------------------------------
    @classmethod
    def look_at(cls, name: str, eye, target, up=(0.0, 1.0, 0.0), *, width: int, height: int,
                fov_deg: float | None = None, focal_px: float | None = None, **kw) -> "Camera":
        """A camera at ``eye`` looking at ``target``; give the horizontal ``fov_deg`` or ``focal_px``."""
        eye = np.asarray(eye, dtype=np.float64)
        target = np.asarray(target, dtype=np.float64)
        z = target - eye
        check(np.linalg.norm(z) > 0, "Camera.look_at()", "target", "different from eye", target.tolist())
        z /= np.linalg.norm(z)
        x = np.cross(z, np.asarray(up, dtype=np.float64))  # OpenCV x: right (y is down)
        check(np.linalg.norm(x) > 1e-9, "Camera.look_at()", "up", "not parallel to the viewing direction", up)
        x /= np.linalg.norm(x)
        y = np.cross(z, x)
        R = np.stack([x, y, z])
        if focal_px is None:
            check(fov_deg is not None and 0 < fov_deg < 180, "Camera.look_at()", "fov_deg", "in (0, 180)", fov_deg)
            focal_px = 0.5 * width / np.tan(np.radians(fov_deg) / 2)
        K = np.array([[focal_px, 0, (width - 1) / 2], [0, focal_px, (height - 1) / 2], [0, 0, 1.0]])
        return cls(name=name, K=K, R=R, t=-R @ eye, width=width, height=height, **kw)

    def scaled(self, width: int) -> "Camera":
        """The same camera at another resolution (aspect kept; the intrinsics scale with it)."""
        check(int(width) >= 1, f"Camera({self.name!r}).scaled()", "width", ">= 1", width)
        s = int(width) / self.width
        h = max(1, int(round(self.height * s)))
        K = self.K.copy()
        K[0, 0] *= s
        K[1, 1] *= s
        K[0, 2] = (self.K[0, 2] + 0.5) * s - 0.5
        K[1, 2] = (self.K[1, 2] + 0.5) * s - 0.5
        return replace(self, K=K, width=int(width), height=h)

    # -- geometry -------------------------------------------------------------------------
    @property
    def center(self) -> np.ndarray:
        """(3,) camera centre in world coordinates."""
        return -self.R.T @ self.t

    @property
    def forward(self) -> np.ndarray:
        return self.R[2]

    def world_to_camera(self, X: np.ndarray) -> np.ndarray:
        return np.asarray(X, dtype=np.float64) @ self.R.T + self.t

    def project(self, X: np.ndarray) -> np.ndarray:
        """(N, 2) pixel coordinates of (N, 3) world points (distortion applied if set)."""
        Xc = self.world_to_camera(np.asarray(X, dtype=np.float64).reshape(-1, 3))
        x = Xc[:, 0] / Xc[:, 2]
        y = Xc[:, 1] / Xc[:, 2]
        k1, k2, p1, p2, k3 = self.dist
        if np.any(self.dist):
            r2 = x * x + y * y
            radial = 1 + k1 * r2 + k2 * r2**2 + k3 * r2**3
            x, y = (x * radial + 2 * p1 * x * y + p2 * (r2 + 2 * x * x),
                    y * radial + p1 * (r2 + 2 * y * y) + 2 * p2 * x * y)
        K = self.K
        return np.stack([K[0, 0] * x + K[0, 1] * y + K[0, 2], K[1, 1] * y + K[1, 2]], axis=1)

    def depth(self, X: np.ndarray) -> np.ndarray:
        """(N,) camera-space z of world points."""
        return self.world_to_camera(X)[:, 2]

    def rays(self, pixels: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World-space origins (N, 3) and unit directions (N, 3) through pixel coordinates;
        the inverse of :meth:`project`, lens distortion included (OpenCV's iterative
        ``undistortPoints`` with a criteria, converged to 1e-12 in normalized coordinates)."""
        p = np.asarray(pixels, dtype=np.float64).reshape(-1, 2)
        if np.any(self.dist) and len(p):
            import cv2

            crit = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 100, 1e-12)
            xy = cv2.undistortPoints(p.reshape(-1, 1, 2), self.K, self.dist, R=None, P=None, criteria=crit).reshape(-1, 2)
            d = np.c_[xy, np.ones(len(xy))] @ self.R
        else:
            d = np.c_[p, np.ones(len(p))] @ np.linalg.inv(self.K).T @ self.R
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        return np.broadcast_to(self.center, d.shape).copy(), d

    # -- Mitsuba --------------------------------------------------------------------------
    def to_world_matrix(self) -> np.ndarray:
        """4x4 camera-to-world for Mitsuba (local x left, y up, z forward)."""
        c2w = np.eye(4)
        c2w[:3, :3] = self.R.T @ np.diag([-1.0, -1.0, 1.0])
        c2w[:3, 3] = self.center
        return c2w

    def to_mitsuba(self, spp: int = 16, rfilter: str = "gaussian", pixel_format: str = "rgb",
                   near_clip: float = 0.01, far_clip: float = 100.0, sampler: str = "independent",
                   seed: int = 0) -> dict:
        """A ``perspective`` sensor dict whose pixels agree with :meth:`project`.

        Mitsuba's film puts pixel (u, v)'s centre at continuous (u + 0.5, v + 0.5) while
        OpenCV puts it at (u, v); the principal point offset accounts for that, and for
        K's principal point, in Mitsuba's units (fractions of the film size).
        """
        import mitsuba as mi

        check(int(spp) >= 1, f"Camera({self.name!r}).to_mitsuba()", "spp", ">= 1", spp)
        check(abs(self.K[0, 0] - self.K[1, 1]) <= 1e-6 * self.K[0, 0], f"Camera({self.name!r}).to_mitsuba()",
              "K", "square pixels (fx == fy) for Mitsuba's perspective sensor", (self.K[0, 0], self.K[1, 1]))
        fov_x = np.degrees(2.0 * np.arctan(self.width / (2.0 * self.K[0, 0])))
        cx = self.K[0, 2] + 0.5
        cy = self.K[1, 2] + 0.5
        return {
            "type": "perspective",
            "fov": float(fov_x),
            "fov_axis": "x",
            # Mitsuba's offsets are fractions of the film size with the opposite sign of
            # the principal point's shift in pixels (checked in tests/test_camera.py).
            "principal_point_offset_x": float((self.width / 2.0 - cx) / self.width),
            "principal_point_offset_y": float((self.height / 2.0 - cy) / self.height),
            "near_clip": near_clip,
            "far_clip": far_clip,
            "to_world": mi.ScalarTransform4f(self.to_world_matrix().tolist()),
            "sampler": {"type": sampler, "sample_count": int(spp), "seed": int(seed)},
            "film": {"type": "hdrfilm", "width": self.width, "height": self.height,
                     "pixel_format": pixel_format, "rfilter": {"type": rfilter}},
        }

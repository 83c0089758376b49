"""Sun shadows from a shadow map: the first surface seen from the sun, sampled once.

A field's geometry and its sun do not move during an episode, so what the sun sees is the
same for every frame. :class:`ShadowMap` samples it once on an orthographic grid of rays
along ``-sun`` (texel ``texel_m`` on a plane normal to the sun) and keeps, per texel, how far
towards the sun the topmost surface is. A rendered point is lit when nothing at its nearest
texel lies above the point's own plane continued to the texel centre (so a surface never
shadows itself, at any slope to the sun).

Against one shadow ray per pixel this trades a one-time build (1-2 s for a 30 m field at
1 cm, ``benchmarks/sim_fps.py``) for a lookup per pixel. Shadow edges are placed to within
half a texel, and occluders thinner than a texel (straw fibres) mostly cast none: on
strawberry and carrot views 6-10 % of the lit flags differ from a shadow ray's, RGB by 1-2
grey levels on average (tests/sim/test_shadow_map.py). Shadows only shade RGB and NIR: no
ground truth (depth, classes, instances) depends on them. ``Lighting.shadow_texel_m = 0``
keeps the exact per-pixel rays.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from agrivision.errors import ConfigError

#: A surface this little (m, along the sun) above the point's own plane at the texel centre is
#: that plane (float32 rounding tens of metres out, the bend between two ground triangles).
TOLERANCE_M = 1.5e-3
#: Triangles longer than this (m) are far-ground planes around the scene, not occluders of
#: anything in it: the map's extent leaves them out (points off the map are lit).
OCCLUDER_MAX_EXTENT_M = 100.0
#: Rays cast per chunk while building the map (bounds the temporary memory).
BUILD_CHUNK = 1 << 20

CastFn = Callable[[NDArray[np.float32], NDArray[np.float32]],
                  tuple[NDArray[np.float32], NDArray[np.int64], NDArray[np.float32]]]


class ShadowMap:
    """Topmost surface towards the sun on a grid of parallel sun rays.

    Args:
        cast: a ray cast ``(origins, directions) -> (t, triangle ids, normals)`` (``t`` inf
            on a miss), e.g. :meth:`agrivision.sim.render.Renderer.cast`.
        vertices: ``(V, 3)`` scene vertices (m).
        triangles: ``(T, 3)`` vertex indices.
        sun_direction: ``(3,)`` vector towards the sun.
        texel_m: grid spacing on the plane normal to the sun (m, > 0).
        max_texels: the spacing grows beyond ``texel_m`` where the scene would need more.
    """

    def __init__(self, cast: CastFn, vertices: NDArray[np.float32], triangles: NDArray[np.int32],
                 sun_direction: NDArray[np.floating], texel_m: float, max_texels: int = 8_000_000
                 ) -> None:
        if not texel_m > 0:
            raise ConfigError(f"shadow_texel_m: expected > 0 m, got {texel_m}")
        s = np.asarray(sun_direction, np.float64)
        s = s / np.linalg.norm(s)
        # Map axes: e_a horizontal and across the sun's azimuth, e_b completing the frame.
        e_a = np.cross([0.0, 0.0, 1.0], s)
        e_a = e_a / np.linalg.norm(e_a) if np.linalg.norm(e_a) > 1e-9 else np.array([1.0, 0.0, 0.0])
        e_b = np.cross(s, e_a)
        #: Rows a, b, h: map coordinates and height towards the sun of a field point.
        self.basis = np.stack([e_a, e_b, s])

        corners = vertices[triangles]
        occluders = np.ptp(corners, axis=1).max(axis=1) <= OCCLUDER_MAX_EXTENT_M
        pts = corners[occluders].reshape(-1, 3).astype(np.float64)
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        box = np.array([[x, y, z] for x in (lo[0], hi[0]) for y in (lo[1], hi[1]) for z in (lo[2], hi[2])])
        abh = box @ self.basis.T
        texel = float(texel_m)
        origin_ab = abh[:, :2].min(axis=0) - texel
        extent = abh[:, :2].max(axis=0) + texel - origin_ab
        if np.prod(np.ceil(extent / texel) + 1) > max_texels:
            texel = float(np.sqrt(np.prod(extent) / max_texels)) * 1.01
        self.texel_m = texel
        self.origin_ab = origin_ab
        n_a, n_b = (np.ceil(extent / texel).astype(int) + 1)
        top = float(abh[:, 2].max()) + 1.0  # rays start 1 m above the scene's highest corner

        a = origin_ab[0] + texel * np.arange(n_a)
        height = np.empty((n_b, n_a), np.float32)
        rows_per_chunk = max(1, BUILD_CHUNK // n_a)
        direction = np.broadcast_to((-s).astype(np.float32), (rows_per_chunk * n_a, 3))
        for j0 in range(0, n_b, rows_per_chunk):
            b = origin_ab[1] + texel * np.arange(j0, min(n_b, j0 + rows_per_chunk))
            grid = (a[None, :, None] * e_a + b[:, None, None] * e_b + top * s).reshape(-1, 3)
            t, _, _ = cast(grid.astype(np.float32), direction[: len(grid)])
            # A miss: nothing on that sun ray, so whatever a camera sees there is lit.
            height[j0: j0 + len(b)] = np.where(np.isfinite(t), top - t, -np.inf).reshape(len(b), n_a)
        self.height = height
        self._basis32 = self.basis.astype(np.float32)
        # Field point p -> (texel column, texel row, height towards the sun in m):
        # _to_grid @ p + _grid_offset (applied to (3, N) columns of points).
        self._to_grid = (self.basis / np.array([[texel], [texel], [1.0]])).astype(np.float32)
        self._grid_offset = np.array([-origin_ab[0] / texel, -origin_ab[1] / texel, 0.0], np.float32)

    @property
    def shape(self) -> tuple[int, int]:
        """``(n_b, n_a)`` texels."""
        return (self.height.shape[0], self.height.shape[1])

    def lit(self, points: NDArray[np.float32], normals: NDArray[np.float32]) -> NDArray[np.bool_]:
        """``(N,)`` True where the sun reaches the surface points.

        Args:
            points: ``(N, 3)`` points on the scene's surfaces (m, field frame).
            normals: ``(N, 3)`` unit normals of those surfaces (either side).
        """
        grid = np.dot(self._to_grid, np.asarray(points, np.float32).T) + self._grid_offset[:, None]
        return self._lit(grid, normals)

    def lit_along_rays(self, origin: NDArray[np.float32], directions: NDArray[np.float32],
                       distance: NDArray[np.float32], normals: NDArray[np.float32]) -> NDArray[np.bool_]:
        """:meth:`lit` for the points ``origin + distance * directions`` (a camera's hits),
        without forming them: ``(3,)``, ``(N, 3)``, ``(N,)``, ``(N, 3)`` -> ``(N,)``."""
        grid = np.dot(self._to_grid, directions.T)
        grid *= distance
        grid += (np.dot(self._to_grid, np.asarray(origin, np.float32)) + self._grid_offset)[:, None]
        return self._lit(grid, normals)

    def _lit(self, grid: NDArray[np.float32], normals: NDArray[np.float32]) -> NDArray[np.bool_]:
        """Lit flags from grid coordinates ``(3, N)``: texel column, row, height (m)."""
        n_b, n_a = self.shape
        # Rows of (3, N) arrays are contiguous: every step below streams through memory.
        # Points off the map take its border texels, which are empty (one texel of margin
        # around every occluder): lit, as nothing can shadow them.
        i = np.clip(np.rint(grid[0]), 0, n_a - 1)
        j = np.clip(np.rint(grid[1]), 0, n_b - 1)
        top = np.take(self.height.ravel(), (j * n_a + i).astype(np.intp))
        # The point's own plane continued to the texel centre: n . (x - p) = 0 in (a, b, h),
        # whichever side the normal faces. A surface seen there above it is an occluder.
        normal_a, normal_b, n_h = np.dot(self._basis32, np.asarray(normals, np.float32).T)
        n_h[np.abs(n_h) < 1e-6] = 1e-6
        i -= grid[0]
        i *= normal_a
        j -= grid[1]
        j *= normal_b
        i += j
        i *= np.float32(self.texel_m)
        i /= n_h
        return top <= grid[2] - i + np.float32(TOLERANCE_M)

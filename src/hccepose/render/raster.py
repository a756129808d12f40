"""The CPU rasteriser: a z-buffer visibility buffer compiled with numba.

For every pixel it keeps the triangle id and the barycentric coordinates of the NEAREST hit and, optionally,
of the FARTHEST hit along the pixel's ray (every triangle is considered; no back-face culling). Everything
else (depth, object coordinates, masks, shading) is derived from that buffer.

Conventions:

- pixel (i, j) (column i, row j) is sampled on the ray through image point (u, v) = (i, j) (OpenCV; no
  half-pixel shift);
- the depth of a hit is exact: the screen-space barycentrics are made perspective-correct
  (``b_k ~ l_k / z_k``, ``1/z = sum_k l_k / z_k``), which is the ray/plane intersection in float64;
- the edge test is inclusive with a tolerance of ``1e-7`` px, so pixels on a shared edge are never dropped
  (they may be hit by both neighbours, which gives the same depth);
- triangles with any vertex at ``z <= near`` are SKIPPED (not clipped): objects must lie in front of the
  camera; their count is returned in :attr:`VisibilityBuffer.n_skipped`. Triangles with zero projected area
  (seen exactly edge-on) cover no pixel and are ignored.

The kernels hold no global state, compile once (``cache=True``) and are safe in forked worker processes.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from hccepose.core.camera import check_intrinsics
from hccepose.core.geometry import rotation_problem

#: default near distance (mm): triangles with a vertex closer to the camera plane are skipped
NEAR_MM = 1.0
_EDGE_TOL_PX = 1e-7


@numba.njit(cache=True, nogil=True)
def _raster_kernel(
    verts_cam,
    faces,
    K,
    near,
    tri_offset,
    front_z,
    front_tri,
    front_bary,
    back_z,
    back_tri,
    back_bary,
    do_back,
):
    """Rasterise camera-frame triangles into the given buffers (updated in place); returns #skipped."""
    height, width = front_z.shape
    fx = K[0, 0]
    sk = K[0, 1]
    cx = K[0, 2]
    fy = K[1, 1]
    cy = K[1, 2]
    nv = verts_cam.shape[0]
    pu = np.empty(nv)
    pv = np.empty(nv)
    for k in range(nv):
        z = verts_cam[k, 2]
        if z > near:
            pu[k] = (fx * verts_cam[k, 0] + sk * verts_cam[k, 1]) / z + cx
            pv[k] = fy * verts_cam[k, 1] / z + cy
        else:
            pu[k] = 0.0
            pv[k] = 0.0
    skipped = 0
    for f in range(faces.shape[0]):
        a = faces[f, 0]
        b = faces[f, 1]
        c = faces[f, 2]
        za = verts_cam[a, 2]
        zb = verts_cam[b, 2]
        zc = verts_cam[c, 2]
        if not (za > near and zb > near and zc > near):
            skipped += 1
            continue
        ua = pu[a]
        va = pv[a]
        ub = pu[b]
        vb = pv[b]
        uc = pu[c]
        vc = pv[c]
        area = (ub - ua) * (vc - va) - (vb - va) * (uc - ua)
        if area == 0.0 or not np.isfinite(area):
            continue
        sgn = 1.0 if area > 0.0 else -1.0
        inv_area = 1.0 / area
        # tolerance on each edge function: distance 1e-7 px times that edge's length
        t0 = _EDGE_TOL_PX * np.sqrt((uc - ub) ** 2 + (vc - vb) ** 2)
        t1 = _EDGE_TOL_PX * np.sqrt((ua - uc) ** 2 + (va - vc) ** 2)
        t2 = _EDGE_TOL_PX * np.sqrt((ub - ua) ** 2 + (vb - va) ** 2)
        # clamp in floating point first: projections of vertices near the near plane can be huge
        i0 = int(np.ceil(max(min(ua, ub, uc) - _EDGE_TOL_PX, 0.0)))
        i1 = int(np.floor(min(max(ua, ub, uc) + _EDGE_TOL_PX, width - 1.0)))
        j0 = int(np.ceil(max(min(va, vb, vc) - _EDGE_TOL_PX, 0.0)))
        j1 = int(np.floor(min(max(va, vb, vc) + _EDGE_TOL_PX, height - 1.0)))
        if i0 > i1 or j0 > j1:
            continue
        iza = 1.0 / za
        izb = 1.0 / zb
        izc = 1.0 / zc
        tri_id = f + tri_offset
        for j in range(j0, j1 + 1):
            y = float(j)
            for i in range(i0, i1 + 1):
                x = float(i)
                # w0: signed area of (p, b, c), w1: (p, c, a), w2: (p, a, b)
                w0 = (ub - x) * (vc - y) - (vb - y) * (uc - x)
                if sgn * w0 < -t0:
                    continue
                w1 = (uc - x) * (va - y) - (vc - y) * (ua - x)
                if sgn * w1 < -t1:
                    continue
                w2 = (ua - x) * (vb - y) - (va - y) * (ub - x)
                if sgn * w2 < -t2:
                    continue
                q0 = w0 * inv_area * iza
                q1 = w1 * inv_area * izb
                q2 = w2 * inv_area * izc
                qs = q0 + q1 + q2
                if not qs > 0.0:
                    continue
                z = 1.0 / qs
                if z < front_z[j, i]:
                    front_z[j, i] = z
                    front_tri[j, i] = tri_id
                    front_bary[j, i, 0] = q0 * z
                    front_bary[j, i, 1] = q1 * z
                    front_bary[j, i, 2] = q2 * z
                if do_back and z > back_z[j, i]:
                    back_z[j, i] = z
                    back_tri[j, i] = tri_id
                    back_bary[j, i, 0] = q0 * z
                    back_bary[j, i, 1] = q1 * z
                    back_bary[j, i, 2] = q2 * z
    return skipped


@numba.njit(cache=True, nogil=True)
def _interpolate_kernel(tri, bary, z, verts, faces, tri_offset, x0, y0, out_xyz, out_depth):
    """Write xyz = sum_k b_k verts[face_k] and depth of every covered buffer pixel (i, j) into output pixel
    (x0 + i, y0 + j) (outputs are expected zero elsewhere)."""
    height, width = tri.shape
    for jj in range(height):
        j = jj + y0
        for ii in range(width):
            i = ii + x0
            f = tri[jj, ii] - tri_offset
            if tri[jj, ii] < 0 or f < 0 or f >= faces.shape[0]:
                continue
            b0 = bary[jj, ii, 0]
            b1 = bary[jj, ii, 1]
            b2 = bary[jj, ii, 2]
            a = faces[f, 0]
            b = faces[f, 1]
            c = faces[f, 2]
            for d in range(3):
                out_xyz[j, i, d] = b0 * verts[a, d] + b1 * verts[b, d] + b2 * verts[c, d]
            out_depth[j, i] = z[jj, ii]


@dataclass
class VisibilityBuffer:
    """Per pixel: id of the nearest (front) and farthest (back) triangle hit (-1: none), their barycentrics
    (H, W, 3) float64 (valid where the id >= 0) and exact depth z (mm; +inf / -inf where none).
    ``back_*`` are None when the buffer was built front-only. Triangle ids run over all instances drawn:
    instance k owns ids ``tri_offsets[k] .. tri_offsets[k + 1] - 1``."""

    front_tri: np.ndarray
    front_bary: np.ndarray
    front_z: np.ndarray
    back_tri: np.ndarray | None
    back_bary: np.ndarray | None
    back_z: np.ndarray | None
    tri_offsets: np.ndarray
    n_skipped: int

    @property
    def mask(self) -> np.ndarray:
        return self.front_tri >= 0


def check_camera(K, width, height) -> tuple[np.ndarray, int, int]:
    """Validate intrinsics and image size; returns (K float64, width, height)."""
    K = check_intrinsics(K)
    for name, value in (("width", width), ("height", height)):
        if isinstance(value, bool) or not float(value).is_integer() or int(value) <= 0:
            raise ValueError(f"{name} must be a positive integer, got {value!r}")
    return K, int(width), int(height)


def check_pose(R, t, name: str = "pose") -> tuple[np.ndarray, np.ndarray]:
    """Validate a pose (R a rotation, t (3,) finite); returns float64 copies."""
    R = np.asarray(R, dtype=np.float64)
    t = np.asarray(t, dtype=np.float64).reshape(-1)
    if R.shape != (3, 3) or t.shape != (3,):
        raise ValueError(f"{name}: R must have shape (3, 3) and t shape (3,), got {R.shape} and {t.shape}")
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise ValueError(f"{name}: R or t contains NaN or inf")
    problem = rotation_problem(R)
    if problem:
        raise ValueError(f"{name}: R is not a rotation matrix ({problem})")
    return R, t


def empty_buffer(width: int, height: int, back: bool) -> VisibilityBuffer:
    """A buffer with nothing drawn yet."""
    shape = (height, width)
    return VisibilityBuffer(
        front_tri=np.full(shape, -1, dtype=np.int64),
        front_bary=np.empty(shape + (3,), dtype=np.float64),
        front_z=np.full(shape, np.inf),
        back_tri=np.full(shape, -1, dtype=np.int64) if back else None,
        back_bary=np.empty(shape + (3,), dtype=np.float64) if back else None,
        back_z=np.full(shape, -np.inf) if back else None,
        tri_offsets=np.zeros(1, dtype=np.int64),
        n_skipped=0,
    )


def draw(buffer: VisibilityBuffer, verts_cam: np.ndarray, faces: np.ndarray, K: np.ndarray,
         near: float = NEAR_MM) -> None:
    """Add one instance (camera-frame vertices (N, 3), faces (M, 3)) to ``buffer`` in place; its triangle
    ids start after the previous instances'."""
    offset = int(buffer.tri_offsets[-1])
    verts_cam = np.ascontiguousarray(verts_cam, dtype=np.float64)
    faces = np.ascontiguousarray(faces, dtype=np.int64)
    do_back = buffer.back_tri is not None
    dummy_z = np.empty((1, 1))
    dummy_tri = np.empty((1, 1), dtype=np.int64)
    dummy_bary = np.empty((1, 1, 3))
    skipped = _raster_kernel(
        verts_cam,
        faces,
        np.ascontiguousarray(K, dtype=np.float64),
        float(near),
        offset,
        buffer.front_z,
        buffer.front_tri,
        buffer.front_bary,
        buffer.back_z if do_back else dummy_z,
        buffer.back_tri if do_back else dummy_tri,
        buffer.back_bary if do_back else dummy_bary,
        do_back,
    )
    buffer.tri_offsets = np.append(buffer.tri_offsets, offset + len(faces))
    buffer.n_skipped += int(skipped)


def rasterise(verts_cam: np.ndarray, faces: np.ndarray, K, width: int, height: int, back: bool = True,
              near: float = NEAR_MM) -> VisibilityBuffer:
    """Visibility buffer of one camera-frame mesh (front and, if ``back``, farthest hits)."""
    K, width, height = check_camera(K, width, height)
    buffer = empty_buffer(width, height, back)
    draw(buffer, verts_cam, faces, K, near)
    return buffer


def interpolate(tri: np.ndarray, bary: np.ndarray, z: np.ndarray, verts: np.ndarray, faces: np.ndarray,
                tri_offset: int = 0, window: Window | None = None, width: int | None = None,
                height: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Per-pixel interpolated vertex attribute (H, W, 3) float32 and depth (H, W) float32, 0 where the
    pixel's triangle is not one of ``faces`` (ids ``tri_offset .. tri_offset + len(faces) - 1``). With a
    ``window`` the buffer covers that part of a (height, width) image and the outputs are full-size."""
    if window is None:
        height, width = tri.shape
        x0 = y0 = 0
    else:
        x0, y0 = window[0], window[1]
    out_xyz = np.zeros((height, width, 3), dtype=np.float32)
    out_depth = np.zeros((height, width), dtype=np.float32)
    _interpolate_kernel(tri, bary, z, np.ascontiguousarray(verts, dtype=np.float64),
                        np.ascontiguousarray(faces, dtype=np.int64), int(tri_offset), int(x0), int(y0), out_xyz,
                        out_depth)
    return out_xyz, out_depth


#: an image window (x0, y0, x1, y1): columns x0..x1-1, rows y0..y1-1
Window = tuple[int, int, int, int]


def projected_window(verts_cam: np.ndarray, K: np.ndarray, width: int, height: int,
                     near: float = NEAR_MM) -> Window | None:
    """The smallest image window holding every pixel a triangle of these camera-frame vertices can cover
    (the pixel box of the projections of the vertices in front of the near plane); None if empty."""
    front = verts_cam[:, 2] > near
    if not np.any(front):
        return None
    v = verts_cam[front]
    uvw = v @ K.T
    u = uvw[:, 0] / uvw[:, 2]
    w = uvw[:, 1] / uvw[:, 2]
    x0 = max(0, int(np.ceil(u.min() - _EDGE_TOL_PX)))
    x1 = min(width, int(np.floor(u.max() + _EDGE_TOL_PX)) + 1)
    y0 = max(0, int(np.ceil(w.min() - _EDGE_TOL_PX)))
    y1 = min(height, int(np.floor(w.max() + _EDGE_TOL_PX)) + 1)
    if x1 <= x0 or y1 <= y0:
        return None
    return x0, y0, x1, y1


def window_camera(K: np.ndarray, window: Window) -> np.ndarray:
    """Intrinsics of a window: its pixel (i, j) is image pixel (x0 + i, y0 + j)."""
    Kw = np.array(K, dtype=np.float64)
    Kw[0, 2] -= window[0]
    Kw[1, 2] -= window[1]
    return Kw

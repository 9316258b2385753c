"""Small geometry helpers for the scene: unit meshes, polygon prisms, yaw quaternions, robot-frame
transforms, FoV wedge outlines and the ground intersection of a click ray. Numpy (and shapely for
triangulating polygons), no viser."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import shapely


def unit_cylinder(segments: int = 32) -> tuple[np.ndarray, np.ndarray]:
    """A closed cylinder of radius 1 and height 1, axis +Z, base at z = 0: (vertices [V, 3], faces [F, 3])."""
    a = np.linspace(0.0, 2.0 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a)], 1)  # [S, 2]
    bottom = np.concatenate([ring, np.zeros((segments, 1))], 1)
    top = np.concatenate([ring, np.ones((segments, 1))], 1)
    verts = np.concatenate([bottom, top, [[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]]]).astype(np.float32)
    s = segments
    cb, ct = 2 * s, 2 * s + 1  # centre of the bottom and top caps
    faces = []
    for k in range(s):
        k1 = (k + 1) % s
        faces += [(k, k1, s + k1), (k, s + k1, s + k)]  # side (outward, counter-clockwise)
        faces += [(cb, k1, k), (ct, s + k, s + k1)]  # caps
    return verts, np.asarray(faces, dtype=np.uint32)


def unit_box() -> tuple[np.ndarray, np.ndarray]:
    """An axis-aligned box of side 1 centred on the origin: (vertices [8, 3], faces [12, 3])."""
    v = np.array([[x, y, z] for z in (-0.5, 0.5) for y in (-0.5, 0.5) for x in (-0.5, 0.5)], dtype=np.float32)
    f = [
        (0, 2, 1), (1, 2, 3),  # bottom (z-)
        (4, 5, 6), (5, 7, 6),  # top (z+)
        (0, 1, 4), (1, 5, 4),  # y-
        (2, 6, 3), (3, 6, 7),  # y+
        (0, 4, 2), (2, 4, 6),  # x-
        (1, 3, 5), (3, 7, 5),  # x+
    ]  # fmt: skip
    return v, np.asarray(f, dtype=np.uint32)


def triangulate(ring: np.ndarray) -> np.ndarray:
    """Triangles ``[k - 2, 3]`` (indices into ``ring [k, 2]``, each counter-clockwise) that fill a
    simple, possibly concave polygon: GEOS's constrained Delaunay triangulation, which adds no
    vertex, so every triangle corner is one of the ring's."""
    ring = np.asarray(ring, np.float64).reshape(-1, 2)
    index = {(float(x), float(y)): i for i, (x, y) in enumerate(ring)}
    tris = []
    for t in shapely.constrained_delaunay_triangles(shapely.Polygon(ring)).geoms:
        corners = np.asarray(t.exterior.coords)[:3]
        try:
            ijk = [index[float(x), float(y)] for x, y in corners]
        except KeyError:
            raise ValueError(f"the triangulation of {ring.tolist()} made a corner that is not the polygon's") from None
        a, b, c = ring[ijk]
        if (b[0] - a[0]) * (c[1] - a[1]) - (b[1] - a[1]) * (c[0] - a[0]) < 0:
            ijk = [ijk[0], ijk[2], ijk[1]]
        tris.append(ijk)
    return np.asarray(tris, np.uint32).reshape(-1, 3)


def polygon_prisms(rings: Sequence[np.ndarray], height: float) -> tuple[np.ndarray, np.ndarray]:
    """Polygons ``[k, 2]`` (counter-clockwise) standing on the ground as prisms of ``height``, in one
    mesh: (vertices [V, 3], faces [F, 3]). Polygon g has 2 k vertices (its ring at z = 0, then at
    z = height), ``k - 2`` top faces and ``2 k`` side faces, outward; no bottom (it is on the ground)."""
    verts, faces, base = [], [], 0
    for ring in rings:
        ring = np.asarray(ring, np.float64).reshape(-1, 2)
        k = len(ring)
        verts += [np.c_[ring, np.zeros(k)], np.c_[ring, np.full(k, height)]]
        faces.append(base + k + triangulate(ring))  # top, facing up
        i = np.arange(k)
        j = (i + 1) % k
        side = np.stack([np.c_[i, j, k + j], np.c_[i, k + j, k + i]], 1).reshape(-1, 3)  # [2k, 3]
        faces.append(base + side)
        base += 2 * k
    if not verts:
        return np.zeros((0, 3), np.float32), np.zeros((0, 3), np.uint32)
    return np.concatenate(verts).astype(np.float32), np.concatenate(faces).astype(np.uint32)


def polygon_outlines(rings: Sequence[np.ndarray], z: float) -> np.ndarray:
    """Every polygon's edges ``[k, 2]`` rings as segments [sum k, 2, 3] float32 at height ``z``."""
    seg = [np.stack([np.asarray(r, np.float64), np.roll(np.asarray(r, np.float64), -1, axis=0)], 1) for r in rings]
    if not seg:
        return np.zeros((0, 2, 3), np.float32)
    s = np.concatenate(seg)  # [M, 2, 2]
    return np.concatenate([s, np.full((*s.shape[:2], 1), z)], -1).astype(np.float32)


def yaw_wxyz(yaw: np.ndarray) -> np.ndarray:
    """Quaternions (w, x, y, z) of rotations by ``yaw [N]`` about +Z: [N, 4] float32."""
    yaw = np.asarray(yaw, dtype=np.float64)
    q = np.zeros((*yaw.shape, 4), dtype=np.float32)
    q[..., 0] = np.cos(yaw / 2)
    q[..., 3] = np.sin(yaw / 2)
    return q


def robot_to_world(points: np.ndarray, pos: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Robot-frame points ``[R, ..., 2]`` to the world frame, for robots at ``pos [R, 2]`` with ``yaw [R]``."""
    c, s = np.cos(yaw), np.sin(yaw)
    extra = (1,) * (points.ndim - 2)
    c, s = c.reshape(-1, *extra), s.reshape(-1, *extra)
    px, py = points[..., 0], points[..., 1]
    out = np.empty(points.shape, dtype=np.float64)
    out[..., 0] = pos[:, 0].reshape(-1, *extra) + c * px - s * py
    out[..., 1] = pos[:, 1].reshape(-1, *extra) + s * px + c * py
    return out


def ground_point(ray_origin, ray_direction) -> tuple[float, float] | None:
    """Where a click ray meets the ground plane z = 0, or None when it points away from it."""
    o = np.asarray(ray_origin, dtype=np.float64)
    d = np.asarray(ray_direction, dtype=np.float64)
    if abs(d[2]) < 1e-9:
        return None
    t = -o[2] / d[2]
    if t < 0:
        return None
    p = o + t * d
    return float(p[0]), float(p[1])


def wedge_outline(fov: float, radius: float, arcs: int, z: float) -> np.ndarray:
    """Outline of a field-of-view wedge in the robot's frame (apex at the origin, centred on +X):
    ``arcs`` arc segments, then the two edges, as segments [arcs + 2, 2, 3] float32 at height ``z``.
    A full circle draws the two edges onto the heading."""
    ang = np.linspace(-fov / 2, fov / 2, arcs + 1)
    arc = radius * np.stack([np.cos(ang), np.sin(ang)], -1)  # [arcs+1, 2]
    seg = np.zeros((arcs + 2, 2, 3), np.float32)
    seg[:arcs, 0, :2], seg[:arcs, 1, :2] = arc[:-1], arc[1:]
    seg[arcs, 1, :2], seg[arcs + 1, 1, :2] = arc[0], arc[-1]
    seg[..., 2] = z
    return seg

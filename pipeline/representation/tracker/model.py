"""Sparse viewpoint model of a part (ICG's "sparse viewpoint model"), built from its CAD mesh.

    >>> from pipeline.representation.tracker.model import load_model
    >>> m = load_model("gear0")                 # built once (~1-2 s), then read from the cache
    >>> v = m.nearest_view(T_cam_part)          # index of the view closest to the current one
    >>> m.contour_pts[v], m.contour_normals[v]  # (Nc, 3) body frame, outward, ⟂ to the view axis
    >>> m.surface_pts[v], m.surface_normals[v]  # (Ns, 3) body frame, facing the camera

Views are the vertices of a subdivided icosahedron around the part's bounding-box centre. For each
view the mesh is ray-cast (Open3D ``RaycastingScene``) on a square grid of parallel rays:

* contour points: silhouette pixels of the hit mask (outer rim and holes such as a gear's bore),
  their 3-D hit point, and the outward 2-D normal of the silhouette (gradient of the blurred mask)
  lifted to 3-D in the view's image plane; plus the continuous lengths inside (foreground) and
  outside (background) along that normal, which the region modality uses to reject lines that
  would cross another part of the same body;
* surface points: hit points sampled uniformly over the visible surface with their face normals.

Simplifications against ICG (documented): orthographic rays instead of a perspective camera at
0.8 m (parts are <= 0.2 m at ~1 m, so the silhouette differs by well under a pixel), and 642 views
(3 subdivisions, ~8 deg apart) instead of 2562: our parts are small in the image, so the extra
views change nothing measurable while the build stays ~1 s per part.

The model is cached as ``runs/cache/tracker_models/<part>-<hash>.npz``; the hash covers the mesh
file's bytes and the build parameters, so a changed CAD is rebuilt automatically.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np
import open3d as o3d
import trimesh
from scipy import ndimage

from pipeline.product import CAD_DIR, ROOT

CACHE_DIR = ROOT / "runs" / "cache" / "tracker_models"
PARAMS = {"version": 1, "subdivisions": 3, "grid": 112, "n_contour": 200, "n_surface": 400, "seed": 0}


@dataclass(frozen=True)
class ViewpointModel:
    name: str
    centre: np.ndarray  # (3,) body-frame bounding-box centre (the view sphere's centre)
    radius: float  # bounding-sphere radius about ``centre``, m
    extent: np.ndarray  # (3,) bounding-box size, m
    views: np.ndarray  # (V, 3) unit directions from the centre towards the camera
    contour_pts: np.ndarray  # (V, Nc, 3)
    contour_normals: np.ndarray  # (V, Nc, 3)
    contour_fg_len: np.ndarray  # (V, Nc) continuous length inside the silhouette along -normal, m
    contour_bg_len: np.ndarray  # (V, Nc) continuous length outside along +normal, m
    surface_pts: np.ndarray  # (V, Ns, 3)
    surface_normals: np.ndarray  # (V, Ns, 3)
    vertices: np.ndarray  # (M, 3) mesh vertices (for overlays, ADD-S, boxes)

    def _view_cosines(self, T_cam_part: np.ndarray) -> np.ndarray:
        """(n_views,) cosine between each view direction and the direction from the part to the camera."""
        R, t = T_cam_part[:3, :3], T_cam_part[:3, 3]
        cam_in_body = -R.T @ t - self.centre
        return self.views @ (cam_in_body / max(np.linalg.norm(cam_in_body), 1e-9))

    def nearest_view(self, T_cam_part: np.ndarray) -> int:
        """The view whose direction is closest to the direction from the part to the camera."""
        return int(np.argmax(self._view_cosines(T_cam_part)))

    def nearest_views(self, T_cam_part: np.ndarray, k: int) -> np.ndarray:
        """The ``k`` views closest to the direction from the part to the camera (nearest first)."""
        return np.argsort(-self._view_cosines(T_cam_part))[:k]


def _icosphere_dirs(subdivisions: int) -> np.ndarray:
    v = trimesh.creation.icosphere(subdivisions=subdivisions).vertices
    return v / np.linalg.norm(v, axis=1, keepdims=True)


def _view_basis(d: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Image axes (a: columns, b: rows) of a view looking along -d, right-handed with the ray."""
    ref = np.array([0.0, 0.0, 1.0]) if abs(d[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    a = np.cross(ref, d)
    a /= np.linalg.norm(a)
    return a, np.cross(d, a)


def _march(mask: np.ndarray, rc: np.ndarray, n_rc: np.ndarray, sign: float, want: bool, max_steps: int) -> np.ndarray:
    """Steps (px) from each pixel ``rc`` along ``sign * n_rc`` until ``mask`` equals ``want``."""
    g = mask.shape[0]
    steps = np.full(len(rc), float(max_steps))
    done = np.zeros(len(rc), bool)
    for k in range(1, max_steps + 1):  # loop over steps, vectorised over points
        q = np.round(rc + sign * k * n_rc).astype(int)
        inside = (q[:, 0] >= 0) & (q[:, 0] < g) & (q[:, 1] >= 0) & (q[:, 1] < g)
        val = np.zeros(len(rc), bool)
        val[inside] = mask[q[inside, 0], q[inside, 1]]
        if not want:
            val |= ~inside  # leaving the grid counts as leaving the body
        hit = (val == want) & ~done
        steps[hit] = k
        done |= hit
    return steps


def build_model(name: str, mesh_path: Path, params: dict = PARAMS) -> ViewpointModel:
    mesh = trimesh.load(mesh_path, force="mesh")
    verts = np.asarray(mesh.vertices, float)
    lo, hi = verts.min(0), verts.max(0)
    centre = 0.5 * (lo + hi)
    radius = float(np.linalg.norm(verts - centre, axis=1).max())
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(verts.astype(np.float32)), o3d.core.Tensor(mesh.faces.astype(np.uint32)))
    g = params["grid"]
    half = 1.05 * radius
    px = 2 * half / g
    s = (np.arange(g) + 0.5) * px - half
    rng = np.random.default_rng(params["seed"])
    views = _icosphere_dirs(params["subdivisions"])
    nc, ns = params["n_contour"], params["n_surface"]
    out = {k: [] for k in ("cp", "cn", "fg", "bg", "sp", "sn")}
    for d in views:
        a, b = _view_basis(d)
        origins = centre + 2 * radius * d + s[None, :, None] * a + s[:, None, None] * b  # (rows, cols, 3)
        rays = np.concatenate([origins.reshape(-1, 3), np.broadcast_to(-d, (g * g, 3))], 1).astype(np.float32)
        ans = scene.cast_rays(o3d.core.Tensor(rays))
        t_hit = ans["t_hit"].numpy().reshape(g, g)
        nrm = ans["primitive_normals"].numpy().reshape(g, g, 3).astype(float)
        mask = np.isfinite(t_hit)
        pts = origins - np.where(mask, t_hit, 0.0)[..., None] * d
        # silhouette pixels and their outward normals (rows = b, cols = a)
        edge = mask & ~ndimage.binary_erosion(mask, border_value=0)
        blur = ndimage.gaussian_filter(mask.astype(float), 1.0)
        gr, gc = np.gradient(blur)
        er, ec = np.nonzero(edge)
        n_rc = -np.stack([gr[er, ec], gc[er, ec]], 1)
        n_rc /= np.maximum(np.linalg.norm(n_rc, axis=1, keepdims=True), 1e-9)
        pick = rng.choice(len(er), nc, replace=len(er) < nc)
        rc = np.stack([er, ec], 1)[pick].astype(float)
        n_pick = n_rc[pick]
        n3 = n_pick[:, 1:2] * a + n_pick[:, 0:1] * b
        cp = pts[er[pick], ec[pick]] + 0.5 * px * n3  # the silhouette lies half a pixel outwards
        out["cp"].append(cp)
        out["cn"].append(n3)
        out["fg"].append(_march(mask, rc, n_pick, -1.0, False, 60) * px)
        out["bg"].append(_march(mask, rc, n_pick, +1.0, True, 60) * px)
        hr, hc = np.nonzero(mask)
        pick = rng.choice(len(hr), ns, replace=len(hr) < ns)
        sn = nrm[hr[pick], hc[pick]]
        sn *= np.where(sn @ d < 0, -1.0, 1.0)[:, None]  # face the viewer
        out["sp"].append(pts[hr[pick], hc[pick]])
        out["sn"].append(sn)
    arr = {k: np.asarray(v, np.float64) for k, v in out.items()}
    return ViewpointModel(name, centre, radius, hi - lo, views, arr["cp"], arr["cn"], arr["fg"], arr["bg"],
                          arr["sp"], arr["sn"], verts)


def _key(mesh_path: Path, params: dict) -> str:
    h = hashlib.sha256(Path(mesh_path).read_bytes())
    h.update(repr(sorted(params.items())).encode())
    return h.hexdigest()[:16]


@lru_cache(maxsize=16)
def load_model(name: str, cad_dir: Path = CAD_DIR, cache_dir: Path = CACHE_DIR) -> ViewpointModel:
    """The viewpoint model of part ``name``: from the cache if its mesh hash matches, else built and cached."""
    mesh_path = Path(cad_dir) / f"{name}.obj"
    path = Path(cache_dir) / f"{name}-{_key(mesh_path, PARAMS)}.npz"
    if path.is_file():
        z = np.load(path)
        return ViewpointModel(name, z["centre"], float(z["radius"]), z["extent"], z["views"], z["contour_pts"],
                              z["contour_normals"], z["contour_fg_len"], z["contour_bg_len"], z["surface_pts"],
                              z["surface_normals"], z["vertices"])
    m = build_model(name, mesh_path)
    path.parent.mkdir(parents=True, exist_ok=True)
    for old in path.parent.glob(f"{name}-*.npz"):
        old.unlink(missing_ok=True)
    tmp = path.with_name(f".{path.stem}.tmp.npz")
    np.savez(tmp, centre=m.centre, radius=m.radius, extent=m.extent, views=m.views, contour_pts=m.contour_pts,
             contour_normals=m.contour_normals, contour_fg_len=m.contour_fg_len, contour_bg_len=m.contour_bg_len,
             surface_pts=m.surface_pts, surface_normals=m.surface_normals, vertices=m.vertices)
    tmp.replace(path)
    return m

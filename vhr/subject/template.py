"""The head template: the MakeHuman base mesh (CC0) cut to head and neck (seed 3.2).

Units are METRES (MakeHuman's decimetres x 0.1), Y up, the face looking +Z, the midpoint
of the two eye pivots at the origin. The template's vertex order *is* the template
topology: every subject, expression and frame has exactly these vertices in this order.

Vertex layout (``Template.part_ranges``): the skin (head + neck + mouth interior, kept
MakeHuman vertices in base-mesh order), the upper teeth, the lower teeth, the tongue
(MakeHuman helpers), then two generated rigid eyeballs (UV spheres fitted to MakeHuman's
eye helpers, iris along +Z). Texture coordinates are face-varying (``uvs`` indexed by
``face_uvs``, as in OBJ files); the skin's UV islands are repacked from MakeHuman's body
atlas into their own [0, 1]^2 atlas (face upright) so a 1K texture spends its texels on
the head. The face (hairline to under the chin, ear to ear) has a chart of its own on top:
its triangles are flattened near-isometrically (:func:`flatten_arap`) into a second
[0, 1]^2 square, so a 4K face map has about 0.06 mm texels (the seed's 4K scans, 3.3.4:
"the pores, blemishes, and fine wrinkles ... provide ample registration markers"). The rest
of the skin and the mouth interior keep the head atlas (:data:`CHARTS`).

Seed 3.2 symmetrizes the template for the Laplacian shape prior: each vertex averaged
with the mirror image of its bilateral twin (:func:`symmetrized`).
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np

from vhr.errors import check
from vhr.subject import assets

DM_TO_M = 0.1
NECK_CUT_DM = 5.7          # keep body faces whose vertices all lie above this height (dm)
EYE_RINGS, EYE_SEGMENTS = 18, 32

CHARTS = ("face", "head")   # the skin's texture charts: the face, and the rest of the head atlas
PARTS = ("skin", "mouth", "teeth-upper", "teeth-lower", "tongue", "eye-l", "eye-r")
_HELPERS = {"teeth-upper": "helper-upper-teeth", "teeth-lower": "helper-lower-teeth",
            "tongue": "helper-tongue"}


@dataclass(frozen=True, eq=False)
class BaseMesh:
    """The parsed MakeHuman ``base.obj`` (quads), in decimetres."""

    vertices: np.ndarray      # (19158, 3) float64 dm
    texcoords: np.ndarray     # (T, 2)
    faces: np.ndarray         # (Q, 4) vertex ids
    face_tex: np.ndarray      # (Q, 4) texcoord ids
    groups: np.ndarray        # (Q,) group name per face
    mirror: np.ndarray        # (19158,) bilateral twin of each vertex


@functools.lru_cache(maxsize=1)
def load_base() -> BaseMesh:
    """Parse ``base.obj`` keeping MakeHuman's vertex order (a plain reader: trimesh's default
    processing merges and reorders vertices)."""
    v, vt, f, ft, g = [], [], [], [], []
    group = ""
    with open(assets.base_obj()) as fh:
        for ln in fh:
            if ln.startswith("v "):
                v.append(ln.split()[1:4])
            elif ln.startswith("vt "):
                vt.append(ln.split()[1:3])
            elif ln.startswith("g "):
                group = ln.split()[1]
            elif ln.startswith("f "):
                p = [x.split("/") for x in ln.split()[1:]]
                if len(p) == 3:
                    p.append(p[2])
                f.append([int(a[0]) - 1 for a in p])
                ft.append([int(a[1]) - 1 for a in p])
                g.append(group)
    mirror = np.arange(len(v))
    with open(assets.mirror_path()) as fh:
        for ln in fh:
            a = ln.split()
            if len(a) >= 2:
                mirror[int(a[0])] = int(a[1])
    return BaseMesh(np.array(v, np.float64), np.array(vt, np.float64), np.array(f, np.int64),
                    np.array(ft, np.int64), np.array(g), mirror)


def _quads_to_tris(q: np.ndarray) -> np.ndarray:
    tri = np.stack([q[:, [0, 1, 2]], q[:, [0, 2, 3]]], axis=1).reshape(-1, 3)
    return tri[(tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])]


def fit_sphere(p: np.ndarray) -> tuple[np.ndarray, float]:
    """Least-squares sphere through points (N, 3): (centre, radius)."""
    A = np.c_[2 * p, np.ones(len(p))]
    b = (p ** 2).sum(1)
    x = np.linalg.lstsq(A, b, rcond=None)[0]
    c = x[:3]
    return c, float(np.sqrt(x[3] + c @ c))


def uv_sphere(rings: int = EYE_RINGS, segments: int = EYE_SEGMENTS):
    """Unit sphere, pole at +Z: (vertices (V,3), faces (F,3), uvs (T,2), face_uvs (F,3)).

    u = azimuth / 2 pi, v = 1 - polar angle / pi (v = 1 at the iris centre)."""
    th = np.linspace(0, np.pi, rings + 1)[1:-1]
    ph = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    T, P = np.meshgrid(th, ph, indexing="ij")
    ring = np.stack([np.sin(T) * np.cos(P), np.sin(T) * np.sin(P), np.cos(T)], -1).reshape(-1, 3)
    verts = np.vstack([[0, 0, 1], ring, [0, 0, -1]])
    uu = np.linspace(0, 1, segments + 1)
    uvr = np.stack(np.meshgrid(1 - th / np.pi, uu, indexing="ij")[::-1], -1).reshape(-1, 2)
    uvs = np.vstack([np.c_[(uu[:-1] + 0.5 / segments), np.ones(segments)], uvr,
                     np.c_[(uu[:-1] + 0.5 / segments), np.zeros(segments)]])
    nr = rings - 1
    faces, fuv = [], []
    vid = lambda r, s: 1 + r * segments + (s % segments)  # noqa: E731
    tid = lambda r, s: segments + r * (segments + 1) + s  # noqa: E731
    for s in range(segments):
        faces.append([0, vid(0, s), vid(0, s + 1)])
        fuv.append([s, tid(0, s), tid(0, s + 1)])
    for r in range(nr - 1):
        for s in range(segments):
            a, b, c, d = vid(r, s), vid(r + 1, s), vid(r + 1, s + 1), vid(r, s + 1)
            ta, tb, tc, td = tid(r, s), tid(r + 1, s), tid(r + 1, s + 1), tid(r, s + 1)
            faces += [[a, b, c], [a, c, d]]
            fuv += [[ta, tb, tc], [ta, tc, td]]
    last = len(verts) - 1
    tb0 = segments + nr * (segments + 1)
    for s in range(segments):
        faces.append([vid(nr - 1, s), last, vid(nr - 1, s + 1)])
        fuv.append([tid(nr - 1, s), tb0 + s, tid(nr - 1, s + 1)])
    f = np.array(faces, np.int64)
    # faces must be counter-clockwise seen from outside
    n = np.cross(verts[f[:, 1]] - verts[f[:, 0]], verts[f[:, 2]] - verts[f[:, 0]])
    if (np.einsum("ij,ij->i", n, verts[f].mean(1)) < 0).mean() > 0.5:
        f = f[:, [0, 2, 1]]
        fuv = np.array(fuv)[:, [0, 2, 1]]
    return verts, f, uvs, np.array(fuv, np.int64)


@dataclass(frozen=True, eq=False)
class Template:
    """The head template topology and its neutral (MakeHuman default) shape.

    Attributes
    ----------
    vertices: (V, 3) float64 metres, neutral shape.
    faces: (F, 3) int64 vertex ids, counter-clockwise from outside.
    uvs: (T, 2) float64 texture coordinates; face_uvs: (F, 3) ids into uvs.
    face_part: (F,) int8 index into :data:`PARTS`; vertex_part: (V,) int8.
    base_ids: (V,) int64 MakeHuman base-mesh vertex id, -1 for generated eyeball vertices.
    mirror: (V,) int64 template id of each vertex's bilateral twin.
    eye_pivots: (2, 3) metres (left = +X, right = -X); eye_radii: (2,) metres.
    eye_rest: (2, n, 3) unit-sphere eyeball vertices (before scale and pivot).
    uv_old: (T, 2) the MakeHuman body-atlas UV of each skin texcoord (NaN elsewhere), to
        sample MakeHuman's region masks.
    centre_dm: (3,) the base-mesh point (dm) moved to the origin.
    face_chart: (F,) bool, the skin triangles whose texcoords lie in the face chart (the
        other skin and mouth triangles use the head atlas; see :func:`chart_faces`).
    atlas_uvs: (F, 3) ids into uvs: every skin triangle in the head atlas, the face's too
        (the single atlas of vhr before the face chart: :mod:`vhr.subject.legacy_skin`).
    """

    vertices: np.ndarray
    faces: np.ndarray
    uvs: np.ndarray
    face_uvs: np.ndarray
    face_part: np.ndarray
    vertex_part: np.ndarray
    base_ids: np.ndarray
    mirror: np.ndarray
    eye_pivots: np.ndarray
    eye_radii: np.ndarray
    eye_rest: np.ndarray
    uv_old: np.ndarray
    centre_dm: np.ndarray
    face_chart: np.ndarray
    atlas_uvs: np.ndarray

    @property
    def n_vertices(self) -> int:
        return len(self.vertices)

    def part_vertices(self, name: str) -> np.ndarray:
        check(name in PARTS, "Template.part_vertices()", "name", f"one of {PARTS}", name)
        return np.flatnonzero(self.vertex_part == PARTS.index(name))

    def part_faces(self, name: str) -> np.ndarray:
        check(name in PARTS, "Template.part_faces()", "name", f"one of {PARTS}", name)
        return np.flatnonzero(self.face_part == PARTS.index(name))

    @property
    def skin_vertices(self) -> np.ndarray:
        return np.flatnonzero(self.vertex_part <= PARTS.index("mouth"))

    @property
    def non_skin(self) -> np.ndarray:
        """(V,) bool: the vertices that are not skin (teeth, tongue, eyes), which the mesh
        refinements hold where the warping put them."""
        return self.vertex_part > PARTS.index("mouth")

    def chart_faces(self, chart: str) -> np.ndarray:
        """(F,) bool: the triangles textured by ``chart`` ("face" or "head", :data:`CHARTS`;
        "atlas": every skin triangle in the single head atlas, for the legacy skin)."""
        check(chart in CHARTS + ("atlas",), "Template.chart_faces()", "chart", f"one of {CHARTS}", chart)
        if chart == "face":
            return self.face_chart
        skin = self.face_part <= PARTS.index("mouth")
        return skin if chart == "atlas" else skin & ~self.face_chart

    def chart_uvs(self, chart: str) -> np.ndarray:
        """(F, 3) texcoord ids of every triangle in ``chart``'s layout (see :meth:`chart_faces`)."""
        return self.atlas_uvs if chart == "atlas" else self.face_uvs


def _pack_skin_uvs(tex: np.ndarray, ftex: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Repack the skin's UV islands (face-varying ids ``ftex`` (F,3)) into [0,1]^2.

    Returns (new uv per used texcoord (T,2), used texcoord ids (T,)). One uniform scale for
    every island (equal texel density); the big head island rotated so the face is upright."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    used, inv = np.unique(ftex, return_inverse=True)
    inv = inv.reshape(ftex.shape)
    n = len(used)
    r = inv[:, [0, 1, 2]].ravel()
    c = inv[:, [1, 2, 0]].ravel()
    _, lab = connected_components(sp.coo_matrix((np.ones(len(r)), (r, c)), shape=(n, n)), directed=False)
    uv = tex[used].copy()
    islands = [np.flatnonzero(lab == k) for k in np.unique(lab)]
    islands.sort(key=lambda ids: -len(ids))
    rot = np.array([[0.0, 1.0], [-1.0, 0.0]])     # face's up (-u in MakeHuman's atlas) -> +v
    boxes = []
    for k, ids in enumerate(islands):
        p = uv[ids] @ rot.T if k == 0 else uv[ids]
        p = p - p.min(0)
        boxes.append(p)
    gap = 0.01
    # shelf packing: the head island on top, the others in one row below it
    head = boxes[0]
    row = boxes[1:]
    width = max(head[:, 0].max(), sum(b[:, 0].max() for b in row) + gap * (len(row) - 1))
    height = head[:, 1].max() + gap + max(b[:, 1].max() for b in row)
    s = (1.0 - 2 * gap) / max(width, height)
    out = np.zeros_like(uv)
    out[islands[0]] = gap + head * s + [0.0, (max(b[:, 1].max() for b in row) + gap) * s]
    x = gap
    for ids, b in zip(islands[1:], row):
        out[ids] = b * s + [x, gap]
        x += (b[:, 0].max() + gap) * s
    return out, used


# --------------------------------------------------------------------- the face chart
FACE_AZIMUTH_DEG = 80.0       # ear to ear: |azimuth| about a vertical axis 55 mm behind the eye pivots
FACE_AXIS_Z_MM = -55.0
HAIRLINE_MM, NECK_MM, CHIN_BACK_MM = 80.0, -135.0, -45.0
CHART_MARGIN = 0.02           # share of the chart left empty on each side (gutter for filtering)


def _face_chart_faces(v_mm: np.ndarray, faces: np.ndarray, cand: np.ndarray, uv_old_tri: np.ndarray,
                      eye_pivots_mm: np.ndarray, eye_radius_mm: float) -> np.ndarray:
    """(F,) bool: the skin triangles of the face chart, hairline to under the chin, ear to ear.

    ``cand`` (F,) bool: the skin triangles (not the mouth interior); ``uv_old_tri`` (F, 3, 2) their
    MakeHuman body-atlas UVs (the ears are MakeHuman's ``ears`` mask). Left out: the ears, the
    socket skin that folds in behind the eyelids (normals facing the eyeball: it would get almost
    no texels in any flattening and no camera sees it) and islands it leaves behind."""
    import scipy.sparse as sp
    from scipy.sparse.csgraph import connected_components

    c = v_mm[faces].mean(1)
    az = np.degrees(np.arctan2(c[:, 0], c[:, 2] - FACE_AXIS_Z_MM))
    ears = _mask_lookup("ears", uv_old_tri.mean(1))
    sel = (cand & (np.abs(az) < FACE_AZIMUTH_DEG) & (c[:, 1] < HAIRLINE_MM) & (c[:, 1] > NECK_MM) & (ears < 0.5)
           & ((c[:, 1] > -100.0) | (c[:, 2] > CHIN_BACK_MM)))
    fn = np.cross(v_mm[faces[:, 1]] - v_mm[faces[:, 0]], v_mm[faces[:, 2]] - v_mm[faces[:, 0]])
    fn /= np.maximum(np.linalg.norm(fn, axis=1, keepdims=True), 1e-12)
    dp = c[:, None, :] - eye_pivots_mm[None]
    k = np.argmin(np.linalg.norm(dp, axis=2), 1)
    rad = dp[np.arange(len(c)), k]
    dist = np.linalg.norm(rad, axis=1)
    socket = (dist < 1.5 * eye_radius_mm) & ((fn * rad).sum(1) < 0.3 * dist)
    sel &= ~socket
    # keep the largest edge-connected piece (the socket cut leaves slivers at the eye corners)
    ids = np.flatnonzero(sel)
    f = faces[ids]
    e = np.sort(np.concatenate([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]), 1)
    key = e[:, 0] * (len(v_mm) + 1) + e[:, 1]
    order = np.argsort(key, kind="stable")
    same = np.flatnonzero(key[order][1:] == key[order][:-1])
    tri = np.tile(np.arange(len(f)), 3)
    a, b = tri[order][same], tri[order][same + 1]
    _, lab = connected_components(sp.coo_matrix((np.ones(len(a)), (a, b)), shape=(len(f), len(f))), directed=False)
    keep = lab == np.bincount(lab).argmax()
    out = np.zeros(len(faces), bool)
    out[ids[keep]] = True
    return out


def _local_frames(P: np.ndarray, f: np.ndarray) -> np.ndarray:
    """(F, 3, 2) each triangle's corners in an isometric 2D frame of its own plane."""
    p0, p1, p2 = P[f[:, 0]], P[f[:, 1]], P[f[:, 2]]
    e1 = p1 - p0
    l1 = np.linalg.norm(e1, axis=1)
    e1 = e1 / l1[:, None]
    n = np.cross(p1 - p0, p2 - p0)
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    e2 = np.cross(n, e1)
    z = np.zeros(len(f))
    return np.stack([np.stack([z, z], -1), np.stack([l1, z], -1),
                     np.stack([((p2 - p0) * e1).sum(1), ((p2 - p0) * e2).sum(1)], -1)], 1)


def flatten_arap(P: np.ndarray, f: np.ndarray, iterations: int = 30) -> np.ndarray:
    """(V, 2) a flattening of a disk-like triangle mesh (P (V, 3), f (F, 3)) in P's units.

    Least-squares conformal maps (Levy et al. 2002) give the start, then the local/global
    as-rigid-as-possible iterations of Liu et al. 2008 (per-triangle closest rotations, one
    prefactored area-weighted Poisson solve per iteration) bring the texel area close to
    uniform: conformal maps alone shrink the nose and the chin 2-3 fold against the forehead.
    Hand-written (about 40 lines of scipy.sparse) because none of the design card's libraries
    exposes ARAP; pymeshlab's LSCM filter would give only the start."""
    import scipy.sparse as sp
    import scipy.sparse.linalg as sla

    X = _local_frames(P, f)
    nf, nv = len(f), len(P)
    A2 = (X[:, 1, 0] - X[:, 0, 0]) * (X[:, 2, 1] - X[:, 0, 1]) - (X[:, 2, 0] - X[:, 0, 0]) * (X[:, 1, 1] - X[:, 0, 1])
    rows = np.repeat(np.arange(nf), 3)
    # LSCM: per triangle sum_k W_k z_k = 0 (complex), W_k the rotated opposite edges
    Wr = np.stack([X[:, 2, 0] - X[:, 1, 0], X[:, 0, 0] - X[:, 2, 0], X[:, 1, 0] - X[:, 0, 0]], 1) / np.sqrt(A2)[:, None]
    Wi = np.stack([X[:, 2, 1] - X[:, 1, 1], X[:, 0, 1] - X[:, 2, 1], X[:, 1, 1] - X[:, 0, 1]], 1) / np.sqrt(A2)[:, None]
    cols = f.ravel()
    Ar = sp.csr_matrix((np.r_[Wr.ravel(), -Wi.ravel()], (np.r_[rows, rows], np.r_[cols, cols + nv])), (nf, 2 * nv))
    Ai = sp.csr_matrix((np.r_[Wi.ravel(), Wr.ravel()], (np.r_[rows, rows], np.r_[cols, cols + nv])), (nf, 2 * nv))
    A = sp.vstack([Ar, Ai]).tocsc()
    a, b = int(np.argmin(P[:, 0])), int(np.argmax(P[:, 0]))
    pins = np.array([a, b, a + nv, b + nv])
    free = np.setdiff1d(np.arange(2 * nv), pins)
    pv = np.array([P[a, 0], P[b, 0], P[a, 1], P[b, 1]])
    Af = A[:, free]
    U = np.zeros(2 * nv)
    U[pins] = pv
    U[free] = sla.spsolve((Af.T @ Af).tocsc(), Af.T @ (-(A[:, pins] @ pv)))
    uv = np.c_[U[:nv], U[nv:]]
    # ARAP: gradient operators of the P1 elements in each triangle's frame
    g = np.zeros((nf, 3, 2))
    for k in range(3):
        e = X[:, (k + 2) % 3] - X[:, (k + 1) % 3]
        g[:, k] = np.stack([-e[:, 1], e[:, 0]], -1) / A2[:, None]
    Gx = sp.csr_matrix((g[:, :, 0].ravel(), (rows, cols)), (nf, nv))
    Gy = sp.csr_matrix((g[:, :, 1].ravel(), (rows, cols)), (nf, nv))
    W = sp.diags(A2 / 2)
    L = (Gx.T @ W @ Gx + Gy.T @ W @ Gy).tocsc()
    L = L + sp.identity(nv, format="csc") * (1e-9 * L.diagonal().mean())   # fixes the free translation
    lu = sla.splu(L)
    for _ in range(int(iterations)):
        J = np.stack([np.stack([Gx @ uv[:, 0], Gy @ uv[:, 0]], -1), np.stack([Gx @ uv[:, 1], Gy @ uv[:, 1]], -1)], 1)
        Us, _, Vt = np.linalg.svd(J)
        flip = np.linalg.det(Us @ Vt) < 0
        Us[flip, :, 1] *= -1
        R = Us @ Vt
        uv = np.c_[lu.solve(Gx.T @ (W @ R[:, 0, 0]) + Gy.T @ (W @ R[:, 0, 1])),
                   lu.solve(Gx.T @ (W @ R[:, 1, 0]) + Gy.T @ (W @ R[:, 1, 1]))]
    return uv


def _folded_over(uv_tri: np.ndarray, score: np.ndarray, res: int = 1024) -> np.ndarray:
    """(F,) bool: triangles (F, 3, 2) UVs whose interior shares texel centres with another
    triangle of a higher ``score`` (F,) (a flattening that folds over itself: the lips' inner
    surfaces, the nostrils). Dropping them leaves every texel to one triangle."""
    px = np.stack([uv_tri[..., 0] * res - 0.5, (1 - uv_tri[..., 1]) * res - 0.5], -1)
    best = np.full((res, res), -np.inf)
    owned = []
    for p, sc in zip(px, score):
        lo = np.floor(p.min(0)).astype(int)
        hi = np.ceil(p.max(0)).astype(int) + 1
        xs, ys = np.meshgrid(np.arange(max(lo[0], 0), min(hi[0], res)), np.arange(max(lo[1], 0), min(hi[1], res)))
        a, b, c = p
        d = (b[1] - c[1]) * (a[0] - c[0]) + (c[0] - b[0]) * (a[1] - c[1])
        if abs(d) < 1e-12:
            owned.append((ys[:0], xs[:0]))
            continue
        l0 = ((b[1] - c[1]) * (xs - c[0]) + (c[0] - b[0]) * (ys - c[1])) / d
        l1 = ((c[1] - a[1]) * (xs - c[0]) + (a[0] - c[0]) * (ys - c[1])) / d
        inside = (l0 > 1e-4) & (l1 > 1e-4) & (1 - l0 - l1 > 1e-4)
        o = (ys[inside], xs[inside])
        owned.append(o)
        best[o] = np.maximum(best[o], sc)
    return np.array([bool((best[o] > sc + 1e-12).any()) for o, sc in zip(owned, score)])


def _face_chart_uvs(v_mm: np.ndarray, f: np.ndarray, up_from: np.ndarray, up_to: np.ndarray) -> tuple:
    """Flatten the face chart's triangles ``f`` (F, 3) into [0, 1]^2: (vertex ids (n,), uv (n, 2)).

    Upright (the flattened ``up_from`` -> ``up_to`` direction, two 3D points, along +v), the
    same orientation as the template's other charts (counter-clockwise), one scale for both axes,
    :data:`CHART_MARGIN` empty on each side."""
    vid, inv = np.unique(f, return_inverse=True)
    ff = inv.reshape(-1, 3)
    P = v_mm[vid]
    uv = flatten_arap(P, ff)
    # orientation: counter-clockwise like the 3D faces seen from outside
    q = uv[ff]
    area = (q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1]) - (q[:, 2, 0] - q[:, 0, 0]) * (q[:, 1, 1] - q[:, 0, 1])
    if np.median(area) < 0:
        uv[:, 0] *= -1
    w = np.linalg.norm(P[:, None] - np.stack([up_from, up_to])[None], axis=2)
    d = uv[np.argmin(w[:, 1])] - uv[np.argmin(w[:, 0])]
    ang = np.arctan2(d[0], d[1])
    c, s = np.cos(ang), np.sin(ang)
    uv = uv @ np.array([[c, -s], [s, c]]).T
    lo, hi = uv.min(0), uv.max(0)
    side = float((hi - lo).max())
    uv = (uv - (lo + hi) / 2) / side * (1 - 2 * CHART_MARGIN) + 0.5
    return vid, uv


@functools.lru_cache(maxsize=1)
def load_template() -> Template:
    """Build (once per process) the head template from MakeHuman's base mesh."""
    base = load_base()
    V = base.vertices
    groups = base.groups
    body = groups == "body"
    keep = body & (V[base.faces][:, :, 1].min(1) > NECK_CUT_DM)
    skin_q = np.flatnonzero(keep)
    helper_q = {p: np.flatnonzero(groups == g) for p, g in _HELPERS.items()}

    # eye pivots and radii from MakeHuman's eye helpers (dm)
    piv, rad = [], []
    for g in ("helper-l-eye", "helper-r-eye"):
        ids = np.unique(base.faces[groups == g])
        c, r = fit_sphere(V[ids])
        piv.append(c)
        rad.append(r)
    piv = np.array(piv)
    # left/right symmetric by construction
    c_mid = 0.5 * (piv[0] + piv[1] * [-1, 1, 1])
    piv = np.array([c_mid, c_mid * [-1, 1, 1]])
    rad = np.full(2, 0.5 * (rad[0] + rad[1]))
    centre = piv.mean(0)
    centre[0] = 0.0

    order = [("skin", skin_q)] + [(p, helper_q[p]) for p in ("teeth-upper", "teeth-lower", "tongue")]
    base_ids, vpart = [], []
    for p, q in order:
        ids = np.unique(base.faces[q])
        ids = ids[~np.isin(ids, np.concatenate(base_ids))] if base_ids else ids
        base_ids.append(ids)
        vpart.append(np.full(len(ids), PARTS.index(p) if p != "skin" else 0, np.int8))
    base_ids = np.concatenate(base_ids)
    vpart = np.concatenate(vpart)
    lut = np.full(len(V), -1, np.int64)
    lut[base_ids] = np.arange(len(base_ids))
    verts = (V[base_ids] - centre) * DM_TO_M

    # skin: mouth interior by UV island (MakeHuman's inside-mouth mask)
    skin_tri = _quads_to_tris(base.faces[skin_q])
    skin_ttri = _quads_to_tris(base.face_tex[skin_q])
    uv_new, used = _pack_skin_uvs(base.texcoords, skin_ttri)
    tex_lut = np.full(len(base.texcoords), -1, np.int64)
    tex_lut[used] = np.arange(len(used))
    faces = [lut[skin_tri]]
    fuv = [tex_lut[skin_ttri]]
    uvs = [uv_new]
    uv_old = [base.texcoords[used]]
    mouth_mask = _mask_lookup("inside-mouth", uv_old[0][fuv[0]].mean(1))
    fpart = [np.where(mouth_mask > 0.5, PARTS.index("mouth"), 0).astype(np.int8)]
    vpart[np.unique(faces[0][fpart[0] == PARTS.index("mouth")])] = PARTS.index("mouth")
    # the face chart: its triangles get texcoords of their own (appended), flattened in mm
    v_mm = verts * 1000.0
    cand = fpart[0] == 0
    fn = np.cross(v_mm[faces[0][:, 1]] - v_mm[faces[0][:, 0]], v_mm[faces[0][:, 2]] - v_mm[faces[0][:, 0]])
    fnz = fn[:, 2] / np.maximum(np.linalg.norm(fn, axis=1), 1e-12)
    for _ in range(4):   # triangles folded over at the mouth corners flip in any flattening: to the head atlas
        in_face = _face_chart_faces(v_mm, faces[0], cand, uv_old[0][fuv[0]],
                                    (piv - centre) * DM_TO_M * 1000.0, float(rad[0]) * DM_TO_M * 1000.0)
        fvid, fuv_face = _face_chart_uvs(v_mm, faces[0][in_face], np.array([0.0, -110.0, 15.0]),
                                         np.array([0.0, 40.0, 20.0]))
        q = fuv_face[np.searchsorted(fvid, faces[0][in_face])]
        flipped = ((q[:, 1, 0] - q[:, 0, 0]) * (q[:, 2, 1] - q[:, 0, 1])
                   - (q[:, 2, 0] - q[:, 0, 0]) * (q[:, 1, 1] - q[:, 0, 1])) <= 0
        if not flipped.any():
            break
        cand = cand.copy()
        cand[np.flatnonzero(in_face)[flipped]] = False
    # where the flattening folds over itself, the triangle facing a frontal view most keeps the
    # texels; the others (the lips' inner surfaces, the nostrils' insides) go to the head atlas
    ids = np.flatnonzero(in_face)
    hidden = _folded_over(fuv_face[np.searchsorted(fvid, faces[0][ids])], fnz[ids])
    in_face[ids[hidden]] = False
    fvid = np.unique(faces[0][in_face])
    keep = np.isin(np.unique(faces[0][ids]), fvid)
    fuv_face = fuv_face[keep]
    vlut = np.full(len(verts), -1, np.int64)
    vlut[fvid] = np.arange(len(fvid)) + len(uv_new)
    old_of = np.zeros(len(fvid), np.int64)                 # one old texcoord per chart vertex
    old_of[vlut[faces[0][in_face]].ravel() - len(uv_new)] = fuv[0][in_face].ravel()
    atlas_fuv = [fuv[0]]
    fuv[0] = np.where(in_face[:, None], vlut[faces[0]], fuv[0])
    uvs = [np.vstack([uv_new, fuv_face])]
    uv_old = [np.vstack([uv_old[0], uv_old[0][old_of]])]
    chart = [in_face]
    t0 = len(uvs[0])
    for p in ("teeth-upper", "teeth-lower", "tongue"):
        q = helper_q[p]
        tri = _quads_to_tris(base.faces[q])
        ttri = _quads_to_tris(base.face_tex[q])
        u, uinv = np.unique(ttri, return_inverse=True)
        t = base.texcoords[u]
        t = (t - t.min(0)) / np.maximum(np.ptp(t, 0), 1e-9)
        faces.append(lut[tri])
        fuv.append(uinv.reshape(ttri.shape) + t0)
        uvs.append(t)
        uv_old.append(np.full_like(t, np.nan))
        t0 += len(t)
        fpart.append(np.full(len(tri), PARTS.index(p), np.int8))
        chart.append(np.zeros(len(tri), bool))

    # eyeballs (generated, rigid)
    sv, sf, suv, sfuv = uv_sphere()
    mirror = np.full(len(verts) + 2 * len(sv), -1, np.int64)
    mirror[: len(verts)] = lut[base.mirror[base_ids]]
    bad = mirror[: len(verts)] < 0
    mirror[: len(verts)][bad] = np.flatnonzero(bad)  # twin cut away: its own twin
    rest = []
    for k, p in enumerate(("eye-l", "eye-r")):
        off = len(verts)
        pv = piv[k]
        ev = (sv * rad[k] + pv - centre) * DM_TO_M
        verts = np.vstack([verts, ev])
        faces.append(sf + off)
        fuv.append(sfuv + t0)
        uvs.append(suv)
        uv_old.append(np.full_like(suv, np.nan))
        t0 += len(suv)
        fpart.append(np.full(len(sf), PARTS.index(p), np.int8))
        chart.append(np.zeros(len(sf), bool))
        vpart = np.concatenate([vpart, np.full(len(sv), PARTS.index(p), np.int8)])
        base_ids = np.concatenate([base_ids, np.full(len(sv), -1)])
        rest.append(sv)
    ne = len(sv)
    a = len(verts) - 2 * ne
    # sphere vertex i of eye-l mirrors vertex j of eye-r where x -> -x
    key = {tuple(np.round(p * [-1, 1, 1], 6)): i for i, p in enumerate(sv)}
    twin = np.array([key.get(tuple(np.round(p, 6)), i) for i, p in enumerate(sv)])
    mirror[a: a + ne] = a + ne + twin
    mirror[a + ne:] = a + twin

    return Template(
        vertices=verts, faces=np.vstack(faces), uvs=np.vstack(uvs), face_uvs=np.vstack(fuv),
        face_part=np.concatenate(fpart), vertex_part=vpart, base_ids=base_ids, mirror=mirror,
        eye_pivots=(piv - centre) * DM_TO_M, eye_radii=rad * DM_TO_M, eye_rest=np.array(rest),
        uv_old=np.vstack(uv_old), centre_dm=centre, face_chart=np.concatenate(chart),
        atlas_uvs=np.vstack([atlas_fuv[0], np.vstack(fuv)[len(atlas_fuv[0]):]]))


@functools.lru_cache(maxsize=8)
def _mask_image(region: str) -> np.ndarray:
    import cv2

    img = cv2.imread(str(assets.mask_path(region)), cv2.IMREAD_GRAYSCALE)
    if img is None:
        raise FileNotFoundError(assets.mask_path(region))
    return img.astype(np.float32) / 255.0


def _mask_lookup(region: str, uv: np.ndarray) -> np.ndarray:
    """Sample a MakeHuman UV mask (nearest texel) at body-atlas UVs (N, 2) -> (N,) in [0, 1]."""
    img = _mask_image(region)
    h, w = img.shape
    uv = np.nan_to_num(uv, nan=0.0)
    x = np.clip((uv[:, 0] * w).astype(int), 0, w - 1)
    y = np.clip(((1 - uv[:, 1]) * h).astype(int), 0, h - 1)
    return img[y, x]


def symmetrized(vertices: np.ndarray | None = None) -> np.ndarray:
    """Seed 3.2: each vertex averaged with the mirror image (x -> -x) of its bilateral twin.

    vertices: (V, 3) in template order (default: the neutral template). Returns (V, 3)."""
    t = load_template()
    v = t.vertices if vertices is None else np.asarray(vertices, np.float64)
    check(v.shape == t.vertices.shape, "symmetrized()", "vertices",
          f"a {t.vertices.shape} array in template order", v.shape)
    return 0.5 * (v + v[t.mirror] * [-1.0, 1.0, 1.0])


def check_topology(vertices: np.ndarray, where: str = "vhr.subject", param: str = "vertices") -> np.ndarray:
    """Raise InputError unless ``vertices`` is (V, 3) with the template's V."""
    v = np.asarray(vertices, np.float64)
    n = load_template().n_vertices
    check(v.ndim == 2 and v.shape == (n, 3), where, param,
          f"a ({n}, 3) array in template vertex order", v.shape)
    return v

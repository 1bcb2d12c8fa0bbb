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
the head.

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
    t0 = len(uv_new)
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
        uv_old=np.vstack(uv_old), centre_dm=centre)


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

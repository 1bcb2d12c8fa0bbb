"""The viewer's HTTP server: the standard library's, on 127.0.0.1 only.

Routes (all GET unless noted; binary bodies are little-endian, row 0 at the top):

| route | body |
|---|---|
| ``/``, ``/viewer.js``, ``/viewer.css`` | the page (``static/``) |
| ``/api/meta`` | JSON: size, conditions (directions, power, solid angles), cameras, HDRIs, references, start state |
| ``/api/olat/<k>`` | (C, H, W, 3) float16 ``OLAT_i / (p_i scale)`` of camera k; header ``X-Vhr-Scale`` |
| ``/api/hdri/<id>`` | JSON: name, height, width, auto exposure |
| ``/api/hdri/<id>/cond`` | (H, W) uint16 condition of each map pixel at rotation 0 |
| ``/api/hdri/<id>/contrib`` | (H, W, 3) float32 radiance x solid angle of each map pixel |
| ``/api/hdri/<id>/thumb.png`` | a small sRGB preview of the map |
| ``/api/reference/<i>`` | (H, W, 3) float16 linear reference image |
| POST ``/api/hdri?name=F`` | an EXR/HDR file's bytes -> JSON ``{"id": ...}`` or 400 ``{"error": ...}`` |
"""

from __future__ import annotations

import contextlib
import errno
import json
import logging
import tempfile
import threading
from http import HTTPStatus
from http.server import BaseHTTPRequestHandler, ThreadingHTTPServer
from pathlib import Path
from urllib.parse import parse_qs, unquote, urlsplit

import numpy as np

from vhr.errors import InputError, check
from vhr.render.viewer.data import (
    ViewerSet,
    auto_exposure,
    hdri_tables,
    olat_texture,
    viewer_weights,
)

log = logging.getLogger("vhr.view")
STATIC = Path(__file__).resolve().parent / "static"
_STATIC_FILES = {"/": ("index.html", "text/html; charset=utf-8"),
                 "/index.html": ("index.html", "text/html; charset=utf-8"),
                 "/viewer.js": ("viewer.js", "text/javascript; charset=utf-8"),
                 "/viewer.css": ("viewer.css", "text/css; charset=utf-8")}
MAX_UPLOAD = 512 << 20
HOST = "127.0.0.1"


class ViewerState:
    """What the server knows: the set, the maps it has prepared, uploads (in a temporary folder)."""

    def __init__(self, vs: ViewerSet, hdri: str | None = None, rotate_deg: float = 0.0, camera: int = 0):
        from vhr.render.envmap import BUILTIN_HDRIS, hdri_path

        self.vs = vs
        self.lock = threading.Lock()
        self.hdris: dict[str, dict] = {}  # id -> {"name", "source"}
        for name in BUILTIN_HDRIS:
            try:
                hdri_path(name)
            except InputError:
                continue
            self.hdris[name] = {"name": name, "source": name}
        self.tables: dict[str, tuple] = {}
        self.textures: dict[int, tuple] = {}
        self.tmp = tempfile.TemporaryDirectory(prefix="vhr-view-")
        self.n_uploads = 0
        check(0 <= camera < len(vs.cameras), "vhr view", "--camera", f"in [0, {len(vs.cameras) - 1}]", camera)
        start = hdri or ("studio" if "studio" in self.hdris else next(iter(self.hdris), None))
        if start is not None and start not in self.hdris:
            start = self.add_hdri_file(start, Path(start).stem)
        self.start = {"hdri": start, "rotate": float(rotate_deg), "camera": int(camera)}

    def close(self) -> None:
        self.tmp.cleanup()

    def add_hdri_file(self, path, name: str) -> str:
        """Register a user map (checked: readable, 2:1, finite); returns its id."""
        from vhr.render.envmap import load_hdri

        load_hdri(path)  # raises InputError for a bad map
        with self.lock:
            self.n_uploads += 1
            hid = f"user{self.n_uploads}"
            self.hdris[hid] = {"name": name, "source": str(path)}
        return hid

    def hdri(self, hid: str):
        """(cond, contrib, info) of a registered map (prepared once)."""
        if hid not in self.hdris:
            raise KeyError(hid)
        with self.lock:
            if hid not in self.tables:
                cond, contrib = hdri_tables(self.vs, self.hdris[hid]["source"])
                w = viewer_weights(cond, contrib, self.vs.n_conditions, 0.0)
                info = {"id": hid, "name": self.hdris[hid]["name"], "height": int(cond.shape[0]),
                        "width": int(cond.shape[1]), "exposure": auto_exposure(self.vs, w, self.start["camera"])}
                self.tables[hid] = (cond, contrib, info)
            return self.tables[hid]

    def texture(self, k: int):
        with self.lock:
            if k not in self.textures:
                self.textures = {k: olat_texture(self.vs, k)}  # keep one camera's texture
            return self.textures[k]

    def meta(self) -> dict:
        m = self.vs.meta()
        m["hdris"] = [{"id": k, "name": v["name"]} for k, v in self.hdris.items()]
        m["start"] = self.start
        return m

    def thumb(self, hid: str) -> bytes:
        import cv2

        from vhr.io.images import to_srgb8

        _, contrib, info = self.hdri(hid)
        from vhr.render.envmap import latlong_directions

        _, sa = latlong_directions(contrib.shape[0])
        img = contrib / sa[..., None]
        img = cv2.resize(img, (256, 128), interpolation=cv2.INTER_AREA)
        hi = float(np.percentile(img, 99))
        rgb = to_srgb8(img, exposure=0.9 / hi if hi > 0 else 1.0)
        ok, buf = cv2.imencode(".png", rgb[..., ::-1])
        return buf.tobytes()


def _handler(state: ViewerState):
    class Handler(BaseHTTPRequestHandler):
        server_version = "vhr-view"

        def log_message(self, fmt, *args):  # quiet: debug log only
            log.debug("%s " + fmt, self.address_string(), *args)

        def _send(self, body: bytes, ctype: str, status=HTTPStatus.OK, headers=None):
            self.send_response(status)
            self.send_header("Content-Type", ctype)
            self.send_header("Content-Length", str(len(body)))
            self.send_header("Cache-Control", "no-store")
            for k, v in (headers or {}).items():
                self.send_header(k, v)
            self.end_headers()
            with contextlib.suppress(BrokenPipeError, ConnectionResetError):  # the page went away
                self.wfile.write(body)

        def _json(self, obj, status=HTTPStatus.OK):
            self._send(json.dumps(obj).encode(), "application/json", status)

        def _error(self, status, msg: str):
            self._json({"error": msg}, status)

        def do_GET(self):  # noqa: N802
            path = unquote(urlsplit(self.path).path)
            try:
                if path == "/favicon.ico":
                    return self._send(b"", "image/x-icon", HTTPStatus.NO_CONTENT)
                if path in _STATIC_FILES:
                    name, ctype = _STATIC_FILES[path]
                    return self._send((STATIC / name).read_bytes(), ctype)
                parts = [p for p in path.split("/") if p]
                if parts[:2] == ["api", "meta"] and len(parts) == 2:
                    return self._json(state.meta())
                if parts[:2] == ["api", "olat"] and len(parts) == 3:
                    k = int(parts[2])
                    if not 0 <= k < len(state.vs.cameras):
                        raise KeyError(k)
                    tex, scale = state.texture(k)
                    return self._send(tex.tobytes(), "application/octet-stream", headers={"X-Vhr-Scale": repr(float(scale))})
                if parts[:2] == ["api", "hdri"] and len(parts) in (3, 4):
                    hid = parts[2]
                    if len(parts) == 3:
                        return self._json(state.hdri(hid)[2])
                    cond, contrib, _ = state.hdri(hid)
                    if parts[3] == "cond":
                        return self._send(cond.astype("<u2").tobytes(), "application/octet-stream")
                    if parts[3] == "contrib":
                        return self._send(contrib.astype("<f4").tobytes(), "application/octet-stream")
                    if parts[3] == "thumb.png":
                        return self._send(state.thumb(hid), "image/png")
                if parts[:2] == ["api", "reference"] and len(parts) == 3:
                    ref = state.vs.references[int(parts[2])]
                    return self._send(ref["image"].astype("<f2").tobytes(), "application/octet-stream")
                return self._error(HTTPStatus.NOT_FOUND, f"no such resource: {path}")
            except (KeyError, IndexError, ValueError):
                return self._error(HTTPStatus.NOT_FOUND, f"no such resource: {path}")
            except InputError as exc:
                return self._error(HTTPStatus.BAD_REQUEST, str(exc))

        def do_POST(self):  # noqa: N802
            url = urlsplit(self.path)
            if url.path != "/api/hdri":
                return self._error(HTTPStatus.NOT_FOUND, f"no such resource: {url.path}")
            name = Path(parse_qs(url.query).get("name", ["upload.exr"])[0]).name
            n = int(self.headers.get("Content-Length") or 0)
            if n <= 0 or n > MAX_UPLOAD:
                return self._error(HTTPStatus.BAD_REQUEST,
                                   f"hdri: an upload must be 1 byte to {MAX_UPLOAD >> 20} MiB, got {n} bytes")
            body = self.rfile.read(n)
            suffix = Path(name).suffix.lower()
            if suffix not in (".exr", ".hdr"):
                return self._error(HTTPStatus.BAD_REQUEST, f"hdri: 'hdri' must be an .exr or .hdr lat-long map, got {name!r}")
            with state.lock:
                dest = Path(state.tmp.name) / f"{state.n_uploads + 1}{suffix}"
            dest.write_bytes(body)
            try:
                hid = state.add_hdri_file(dest, Path(name).stem)
                state.hdri(hid)
            except InputError as exc:
                return self._error(HTTPStatus.BAD_REQUEST, str(exc).replace(str(dest), name))
            return self._json({"id": hid, "name": Path(name).stem})

    return Handler


class ViewerServer(ThreadingHTTPServer):
    daemon_threads = True
    allow_reuse_address = True

    @property
    def url(self) -> str:
        return f"http://{HOST}:{self.server_address[1]}/"


def make_server(vs: ViewerSet, port: int = 0, hdri: str | None = None, rotate_deg: float = 0.0,
                camera: int = 0) -> ViewerServer:
    """A server for ``vs`` on 127.0.0.1:``port`` (0: a free one); run ``serve_forever()``,
    then ``shutdown()`` (from another thread) and ``server_close()``."""
    check(0 <= int(port) <= 65535, "vhr view", "--port", "in [0, 65535]", port)
    state = ViewerState(vs, hdri=hdri, rotate_deg=rotate_deg, camera=camera)
    try:
        srv = ViewerServer((HOST, int(port)), _handler(state))
    except OSError as exc:
        state.close()
        why = "in use" if exc.errno == errno.EADDRINUSE else exc.strerror
        raise InputError(f"vhr view: '--port' must be a free port on {HOST}, got {port} ({why})") from exc
    srv.state = state
    orig_close = srv.server_close

    def server_close():
        orig_close()
        state.close()

    srv.server_close = server_close
    return srv

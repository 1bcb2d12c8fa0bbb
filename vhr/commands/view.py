"""``vhr view OLAT_DIR``: a live WebGL2 relighting page for an OLAT set, served on 127.0.0.1.

The page (:mod:`vhr.render.viewer`) relights the set in the browser: the OLATs as one
texture array, one weighted sum per pixel in a shader, the weights the HDRI's projection
onto the stage's conditions. Ctrl-C stops the server.
"""

from __future__ import annotations

import logging
import os
import sys
import threading

from vhr.commands.common import add_leaf
from vhr.errors import check

log = logging.getLogger("vhr.view")


def _can_open_browser() -> bool:
    """A graphical browser is plausible (macOS, Windows, or an X11/Wayland display); a text
    browser would take over the terminal the server runs in."""
    return sys.platform in ("darwin", "win32") or bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def cmd_view(args) -> int:
    from vhr.render.viewer.data import load_viewer_set
    from vhr.render.viewer.server import make_server

    check(args.max_size >= 8, "vhr view", "--max-size", ">= 8 pixels", args.max_size)
    vs = load_viewer_set(args.olat_dir, max_size=args.max_size)
    server = make_server(vs, port=args.port, hdri=args.hdri, rotate_deg=args.rotate, camera=args.camera)
    H, W = vs.size
    note = "" if (H, W) == vs.original_size else f" (shown at {W}x{H})"
    print(f"vhr view: {vs.n_conditions} conditions x {len(vs.cameras)} camera(s), "
          f"{vs.original_size[1]}x{vs.original_size[0]}{note}, {len(vs.references)} reference(s)")
    print(f"vhr view: serving {server.url} (Ctrl-C stops)", flush=True)
    if args.browser and _can_open_browser():
        import webbrowser

        threading.Timer(0.3, webbrowser.open, args=(server.url,)).start()
    try:
        server.serve_forever(poll_interval=0.2)
    except KeyboardInterrupt:
        print("vhr view: stopped", flush=True)
    finally:
        server.server_close()
    return 0


def register(sub, groups: dict) -> None:
    p = add_leaf(sub, "view", "a live WebGL2 relighting page for an OLAT set (on 127.0.0.1)", cmd_view,
                 "Serve a page on 127.0.0.1 that relights an OLAT set (from 'vhr olat render') live in the "
                 "browser with WebGL2: any built-in HDRI or one loaded from disk, rotated with the mouse or a "
                 "slider, exposure, solo or mute a condition on the stage's sphere, side by side with the "
                 "ground truth in <OLAT_DIR>/reference/ when there is one. Opens the browser where one is "
                 "available, else prints the address. Ctrl-C stops the server. See docs/viewer.md.")
    p.add_argument("olat_dir", metavar="OLAT_DIR", help="OLAT directory (with manifest.json)")
    p.add_argument("--port", type=int, default=8765, help="port on 127.0.0.1 (0: any free port)")
    p.add_argument("--hdri", default=None, help="starting HDRI: a built-in name or an EXR/HDR path (default studio)")
    p.add_argument("--rotate", type=float, default=0.0, help="starting rotation of the HDRI (degrees)")
    p.add_argument("--camera", type=int, default=0, help="starting camera index of the set")
    p.add_argument("--max-size", type=int, default=512,
                   help="longest image side the page gets (larger sets are area-downsampled; a 768 MiB "
                        "texture budget per camera may shrink them further)")
    p.add_argument("--no-browser", dest="browser", action="store_false", help="only print the address")

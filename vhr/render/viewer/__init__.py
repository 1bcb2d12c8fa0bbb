"""The live WebGL2 relighting viewer behind ``vhr view`` (layer 3, standard library server).

:mod:`vhr.render.viewer.data` prepares what the page needs (the OLAT stack as half floats
divided by each condition's power, an HDRI's per-pixel condition map and radiance x solid
angle, the reference images beside an OLAT set) and holds :func:`viewer_weights`, the
Python twin of the page's weight computation. :mod:`vhr.render.viewer.server` serves it on
127.0.0.1; ``static/`` holds the page. :mod:`vhr.render.viewer.browser` drives headless
Chromium (tests, ``benchmarks/viewer_frame.py``). See ``docs/viewer.md``.
"""

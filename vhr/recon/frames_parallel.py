"""Frame-parallel work on Ray, resumable on disk (issue 16: phases 1-2, 4 and 6 are per frame).

:func:`map_frames` runs ``fn(item)`` for every item (a frame index, a frame folder...):
``fn`` is a picklable callable (a module-level function or a frozen dataclass with
``__call__``) that writes its own results under ``out_dir/<key>`` (``key(item)``: an int
``i`` becomes ``"0007"``-style 4 digits, a string stays itself) and returns something
small and picklable. When ``fn`` returns, the worker writes the completion marker
``out_dir/<key>/.vhr-done`` (atomically: a temporary file renamed, holding the pickled
return value and the seconds it took); a frame is done when that marker exists. A rerun
skips done frames and reads their results back from the markers, so a killed run loses at
most the frames in flight. ``fn`` should itself write atomically (e.g. the whole folder
through :func:`vhr.io.atomic.atomic_dir`), since a frame without a marker is simply redone.

Where it runs (``cluster``):

- ``"none"``: a plain loop in this process (no Ray needed);
- ``"local"`` (the default of the commands): Ray on this machine,
  ``ray.init(num_cpus=workers or os.cpu_count(), include_dashboard=False)``; with one worker
  (or one frame left to do) the plain loop, which skips Ray's few seconds of start-up;
- anything else: the address of a running Ray cluster, ``ray.init(address=cluster)``:
  ``auto`` on a cluster node, ``HOST:6379``, or ``ray://HOST:10001`` (Ray Client). Every
  node needs vhr installed (the same version) and ``out_dir`` on a file system all nodes
  share (NFS, a cloud file store). On a cluster::

      ray start --head --port=6379                      # on the head node
      ray start --address=HEAD:6379                     # on every other node
      vhr recon capture-sequence --cluster HEAD:6379 --out /shared/perf ...

A frame whose worker process dies (out of memory, a killed node) is retried by Ray up to
``retries`` times; so is a frame that raises an ordinary exception (also in the plain
loop). A frame that still fails leaves the others to finish (their results stay on disk),
then :func:`map_frames` raises a one-line :class:`FrameError` naming it; an
:class:`~vhr.errors.InputError` from ``fn`` is not retried and is raised again as a
one-line InputError naming the frame. If :func:`map_frames` starts Ray it shuts it down
when it returns; to share one Ray session across calls, use :func:`cluster_session`.
"""

from __future__ import annotations

import contextlib
import os
import pickle
import socket
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Callable, Iterable

from vhr.errors import InputError, VhrError, check
from vhr.io.atomic import atomic_path

DONE = ".vhr-done"
CLUSTER_HELP = ("where per-frame work runs: 'local' (Ray on this machine, --workers processes), 'none' (a plain "
                "loop in this process), or the address of a running Ray cluster ('auto' on a cluster node, "
                "HOST:6379, ray://HOST:10001); finished frames stay on disk, so a killed run resumes")
INSTALL_HINT = "pip install ray (or scripts/setup.sh, which installs it with vhr[all])"


class FrameError(VhrError, RuntimeError):
    """A frame failed on every try (the message names it; finished frames are kept)."""


def frame_key(item: Any) -> str:
    """The folder name of an item: ints as 4 digits (``7`` -> ``"0007"``), strings as
    themselves, paths as their name, anything else ``str(item)``."""
    import numpy as np

    if isinstance(item, (int, np.integer)) and not isinstance(item, bool):
        return f"{int(item):04d}"
    if isinstance(item, os.PathLike):
        return Path(item).name
    return str(item)


def import_ray():
    """The ``ray`` module, or an InputError saying how to install it."""
    try:
        import ray
    except ImportError:
        raise InputError(f"vhr.recon.frames_parallel: '--cluster' other than 'none' needs Ray, which is not "
                         f"installed: {INSTALL_HINT}; or run with --cluster none") from None
    return ray


def _check_cluster(cluster: str, workers: int | None, where: str) -> None:
    check(isinstance(cluster, str) and cluster.strip() != "", where, "cluster",
          "'local', 'none' or a Ray address", cluster)
    check(workers is None or (isinstance(workers, int) and not isinstance(workers, bool) and workers >= 1),
          where, "workers", "None or an int >= 1", workers)


def _import_path() -> str:
    """PYTHONPATH for local workers: this process's sys.path entries outside the Python
    installation (the environment's own are found anyway), then any PYTHONPATH set."""
    import sys

    own = tuple(os.path.realpath(p) for p in {sys.prefix, sys.base_prefix, sys.exec_prefix})
    extra = [p for p in sys.path if p and os.path.isdir(p) and not os.path.realpath(p).startswith(own)]
    prev = [p for p in os.environ.get("PYTHONPATH", "").split(os.pathsep) if p]
    return os.pathsep.join(dict.fromkeys(os.path.abspath(p) for p in extra + prev))


def init_cluster(cluster: str = "local", workers: int | None = None) -> bool:
    """Connect Ray for ``cluster`` ("local" or an address; module docstring). Returns
    whether this call started it (False when Ray was already initialized, which is kept)."""
    where = "init_cluster()"
    _check_cluster(cluster, workers, where)
    check(cluster != "none", where, "cluster", "'local' or a Ray address (there is nothing to start for 'none')",
          cluster)
    ray = import_ray()
    if ray.is_initialized():
        return False
    import logging

    # Ray's own INFO lines ("Started a local Ray instance") would land after a command's progress
    kw = dict(include_dashboard=False, ignore_reinit_error=True, log_to_driver=False, logging_level=logging.WARNING)
    if cluster == "local":   # workers see this process's import path (test modules, scripts' folders)
        ray.init(num_cpus=int(workers or os.cpu_count() or 1), runtime_env={"env_vars": {"PYTHONPATH": _import_path()}},
                 **kw)
    else:
        try:
            ray.init(address=cluster, **kw)
        except (ConnectionError, ValueError, RuntimeError) as exc:
            msg = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
            raise InputError(f"{where}: cannot connect to the Ray cluster {cluster!r} ({msg}); start one with "
                             "'ray start --head', or use --cluster local") from None
    return True


@contextlib.contextmanager
def cluster_session(cluster: str = "local", workers: int | None = None):
    """Keep one Ray session across several :func:`map_frames` calls (nothing for "none");
    shuts Ray down at the end if this started it."""
    started = False
    if cluster != "none":
        started = init_cluster(cluster, workers)
    try:
        yield
    finally:
        if started:
            import ray

            ray.shutdown()


def read_done(folder: str | os.PathLike):
    """(True, result) if ``folder`` holds a readable completion marker, else (False, None)."""
    p = Path(folder) / DONE
    if not p.is_file():
        return False, None
    try:
        with open(p, "rb") as fh:
            return True, pickle.load(fh)["result"]
    except (OSError, EOFError, pickle.UnpicklingError, KeyError, AttributeError, ImportError):
        return False, None      # a marker that cannot be read: the frame is done again


@dataclass(frozen=True)
class _InputFailure:
    """What a worker returns for an InputError (bad input: trying again cannot help)."""

    message: str


def _run_one(fn: Callable, item: Any, dest: str):
    """Run one frame and write its marker (in the worker, so a finished frame survives the
    driver). An InputError comes back as a value (not retried); other exceptions raise."""
    t0 = time.perf_counter()
    try:
        result = fn(item)
    except InputError as exc:
        return _InputFailure(str(exc))
    d = Path(dest)
    d.mkdir(parents=True, exist_ok=True)
    with atomic_path(d / DONE, suffix="") as tmp:
        with open(tmp, "wb") as fh:
            pickle.dump({"result": result, "seconds": time.perf_counter() - t0, "host": socket.gethostname(),
                         "pid": os.getpid()}, fh)
    return result


def _one_line(exc: BaseException) -> str:
    cause = getattr(exc, "cause", None) or exc
    text = str(cause).strip().splitlines()
    return f"{type(cause).__name__}: {text[0] if text else ''}".rstrip(": ")


def map_frames(fn: Callable, items: Iterable, *, out_dir: str | os.PathLike, cluster: str = "local",
               workers: int | None = None, retries: int = 2, desc: str = "frames",
               key: Callable[[Any], str] = frame_key, show_progress: bool = True) -> list:
    """``[fn(item) for item in items]`` frame-parallel and resumable (module docstring).

    fn: picklable, writes under ``out_dir/key(item)``; items: keys must be distinct file
    names; cluster: "none", "local" or a Ray address; workers: Ray's CPUs with "local"
    (default all cores); retries: extra tries per frame (worker deaths and exceptions);
    desc: the progress bar's label. Returns the results in input order (read back from the
    markers for frames done before).
    """
    where = "map_frames()"
    items = list(items)
    _check_cluster(cluster, workers, where)
    check(isinstance(retries, int) and not isinstance(retries, bool) and retries >= 0, where, "retries",
          "an int >= 0", retries)
    check(callable(fn), where, "fn", "a callable", type(fn).__name__)
    keys = [key(it) for it in items]
    for k in keys:
        check(isinstance(k, str) and k not in ("", ".", "..") and "/" not in k and os.sep not in k
              and not k.startswith("."), where, "key", "a file name (no '/', not hidden)", k)
    dup = sorted({k for k in keys if keys.count(k) > 1})
    check(not dup, where, "items", "items with distinct keys", dup[:3])
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    results: list = [None] * len(items)
    todo = []
    for i, k in enumerate(keys):
        done, res = read_done(out / k)
        if done:
            results[i] = res
        else:
            todo.append(i)
    n_workers = int(workers or os.cpu_count() or 1)
    local_loop = cluster == "none" or (cluster == "local" and (n_workers <= 1 or len(todo) <= 1))
    failures: dict[int, str] = {}
    input_errors: dict[int, str] = {}
    from vhr.progress import progress

    def _record(i, r, err):
        if err is not None:
            failures[i] = err
        elif isinstance(r, _InputFailure):
            input_errors[i] = r.message
        else:
            results[i] = r

    bar = progress(total=len(items), initial=len(items) - len(todo), desc=desc, disable=not show_progress)
    try:
        if local_loop:
            for i in todo:
                r, err = None, None
                for _ in range(retries + 1):
                    try:
                        r, err = _run_one(fn, items[i], os.fspath(out / keys[i])), None
                        break
                    except Exception as exc:  # noqa: BLE001 - retried, then reported naming the frame
                        err = _one_line(exc)
                _record(i, r, err)
                bar.update(1)
        elif todo:
            with cluster_session(cluster, workers):
                ray = import_ray()
                remote = ray.remote(max_retries=retries, retry_exceptions=True)(_run_one)
                fn_ref = ray.put(fn)
                pending = {remote.remote(fn_ref, items[i], os.fspath(out.resolve() / keys[i])): i for i in todo}
                waiting = list(pending)
                while waiting:
                    ready, waiting = ray.wait(waiting, num_returns=1)
                    for ref in ready:
                        try:
                            r, err = ray.get(ref), None
                        except Exception as exc:  # noqa: BLE001 - RayTaskError, WorkerCrashedError, ...
                            r, err = None, _one_line(exc)
                        _record(pending[ref], r, err)
                        bar.update(1)
    finally:
        bar.close()
    if input_errors:
        i = min(input_errors)
        raise InputError(f"{where}: frame {keys[i]!r}: {input_errors[i]}"
                         + (f" ({len(input_errors) - 1} more frames failed alike)" if len(input_errors) > 1 else ""))
    if failures:
        bad = sorted(failures)
        i = bad[0]
        more = "" if len(bad) == 1 else (f" (and {len(bad) - 1} more: {', '.join(keys[j] for j in bad[1:4])}"
                                         + ("..." if len(bad) > 4 else "") + ")")
        raise FrameError(f"{where}: frame {keys[i]!r} failed after {retries + 1} tries: {failures[i]}{more}; "
                         f"{len(items) - len(bad)} of {len(items)} frames are done and kept in {os.fspath(out)}; "
                         "rerun to resume")
    return results

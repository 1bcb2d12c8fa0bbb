"""Pick and initialize the Mitsuba variant.

``cuda_ad_rgb`` when a CUDA device works, else ``llvm_ad_rgb``; the environment
variable ``VHR_VARIANT`` overrides. Dr.Jit's LLVM backend needs a shared libLLVM of
version 16 or newer here: Debian 12's default LLVM 15 aborts the process on this CPU
(``LLVM ERROR: Cannot select ... fminimum``) and 14 is refused as too old, so
:func:`init` points Dr.Jit at the newest suitable libLLVM before it loads and raises
one clear :class:`~vhr.errors.BackendError` when there is none, instead of a crash.
"""

from __future__ import annotations

import contextlib
import glob
import logging
import os
import re
from pathlib import Path

from vhr.errors import BackendError

log = logging.getLogger(__name__)

MIN_LLVM = 16
_LLVM_HINT = "install it with: apt-get install -y libllvm19 (or set DRJIT_LIBLLVM_PATH)"
_LIB_DIRS = ("/usr/lib/x86_64-linux-gnu", "/usr/lib/aarch64-linux-gnu", "/usr/lib", "/usr/local/lib",
             "/usr/lib64", "/opt/homebrew/opt/llvm/lib", "/usr/local/opt/llvm/lib")


def find_libllvm() -> tuple[Path, int] | None:
    """Return (path, major version) of the newest libLLVM >= 16 found, or None."""
    best: tuple[Path, int] | None = None
    dirs = list(_LIB_DIRS) + sorted(glob.glob("/usr/lib/llvm-*/lib"))
    for d in dirs:
        for p in glob.glob(os.path.join(d, "libLLVM*.so*")) + glob.glob(os.path.join(d, "libLLVM*.dylib")):
            m = re.search(r"libLLVM[-.](?:so\.)?(\d+)", os.path.basename(p))
            if not m:
                m = re.search(r"llvm-(\d+)", p)
            if not m:
                continue
            major = int(m.group(1))
            if major >= MIN_LLVM and (best is None or major > best[1]):
                best = (Path(p), major)
    return best


def _prepare_llvm() -> None:
    env = os.environ.get("DRJIT_LIBLLVM_PATH")
    if env:
        if not Path(env).exists():
            raise BackendError(f"DRJIT_LIBLLVM_PATH={env} does not exist; {_LLVM_HINT}")
        return
    found = find_libllvm()
    if found is None:
        raise BackendError(
            f"Mitsuba's LLVM backend needs libLLVM >= {MIN_LLVM} and none was found "
            f"(Debian 12's LLVM 15 crashes with Dr.Jit 1.5); {_LLVM_HINT}")
    os.environ["DRJIT_LIBLLVM_PATH"] = str(found[0])


def _cuda_works() -> bool:
    import drjit as dr

    try:
        return bool(dr.has_backend(dr.JitBackend.CUDA))
    except Exception:  # noqa: BLE001 - any failure means no usable CUDA
        return False


def pick_variant() -> str:
    """The variant :func:`init` would set: ``VHR_VARIANT``, else CUDA if it works, else LLVM."""
    requested = os.environ.get("VHR_VARIANT")
    if requested:
        return requested
    if os.environ.get("VHR_NO_CUDA") != "1" and _cuda_works():
        return "cuda_ad_rgb"
    return "llvm_ad_rgb"


def init(variant: str | None = None):
    """Set the Mitsuba variant (idempotent), register vhr's plugins, return ``mitsuba``.

    Parameters
    ----------
    variant: a Mitsuba variant name; default :func:`pick_variant`.
    """
    import mitsuba as mi

    cur = mi.variant()
    if variant is None and cur is not None:
        _register()
        return mi
    variant = variant or pick_variant()
    if variant not in mi.variants():
        raise BackendError(f"backend.init(): 'variant' must be one of {sorted(mi.variants())}, got {variant!r}")
    if variant.startswith("llvm") or variant.startswith("scalar"):
        if variant.startswith("llvm"):
            _prepare_llvm()
    if cur != variant:
        try:
            mi.set_variant(variant)
        except Exception as exc:  # noqa: BLE001
            raise BackendError(f"could not set Mitsuba variant {variant!r}: {exc}; {_LLVM_HINT}") from exc
        # the first variant of the process at INFO; later switches (polarized renders and back) at DEBUG
        (log.info if cur is None else log.debug)("Mitsuba variant %s", variant)
    _register()
    return mi


def _register() -> None:
    from vhr.plugins import register

    register()


@contextlib.contextmanager
def use_variant(variant: str, hint: str = "pip install mitsuba (the wheel lists its variants in mi.variants())"):
    """Set a Mitsuba variant for the block, then restore the one before (or vhr's default),
    so that code run later in the process keeps its variant (e.g. polarized renders inside
    an RGB session). ``hint``: what the one-line error for a variant not compiled in says."""
    import mitsuba as mi

    if variant not in mi.variants():
        raise BackendError(f"Mitsuba variant {variant!r} is not compiled in this mitsuba; {hint}")
    prev = mi.variant()
    if prev is None:  # vhr's own variant first: its plugins bind to the variant they load in
        prev = pick_variant()
        init(prev)
    init(variant)
    try:
        yield mi
    finally:
        import gc

        gc.collect()  # drop this variant's scenes before switching back
        init(prev)

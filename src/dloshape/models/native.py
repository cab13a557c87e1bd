"""The native (C) kernel of the fast path: compiled on first use, cached, loaded with ctypes.

The kernel (``_fastlstm.c``, shipped as source) is built with the system C compiler for this very
CPU (``-O3 -march=native -ffast-math``) into ``$DLOSHAPE_CACHE`` (default ``~/.cache/dloshape``),
under a name that hashes the source, the flags, the compiler and the CPU, so a cache shared between
machines never loads a library built for another processor. Without a compiler, or with
``DLOSHAPE_NATIVE=0``, :func:`load` returns None and the fast path uses its Numba kernels instead.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import shutil
import subprocess
import tempfile
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

__all__ = ["SIGNATURES", "amx_available", "cache_dir", "call", "load"]

log = logging.getLogger(__name__)

FLAGS = ["-O3", "-march=native", "-mtune=native", "-ffast-math", "-fno-finite-math-only", "-fPIC", "-shared",
         "-std=gnu11", "-pthread"]
_X86_FLAGS = ["-mprefer-vector-width=512"]  # use the full width where AVX-512 exists (a no-op elsewhere)


def cache_dir() -> Path:
    return Path(os.environ.get("DLOSHAPE_CACHE", Path.home() / ".cache" / "dloshape")) / "native"


def _cpu_signature() -> str:
    """What -march=native depends on: the CPU model and its feature flags."""
    try:
        text = Path("/proc/cpuinfo").read_text()
        keep = [line for line in text.splitlines() if line.startswith(("model name", "flags", "Features", "CPU part"))]
        return "\n".join(sorted(set(keep)))
    except OSError:
        return platform.processor() + platform.machine()


def _compiler() -> str | None:
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


@cache
def load() -> ctypes.CDLL | None:
    """The compiled kernel, or None where it cannot be built here (then the caller falls back)."""
    if os.environ.get("DLOSHAPE_NATIVE", "1") == "0":
        return None
    cc = _compiler()
    if cc is None:
        log.info("no C compiler found: the fast path uses its Numba kernels")
        return None
    source = resources.files("dloshape.models").joinpath("_fastlstm.c").read_bytes()
    flags = FLAGS + (_X86_FLAGS if platform.machine() in ("x86_64", "AMD64") else [])
    try:
        version = subprocess.run([cc, "--version"], capture_output=True, text=True, timeout=30).stdout
    except (OSError, subprocess.SubprocessError):
        return None
    key = hashlib.sha256(b"\0".join([source, " ".join(flags).encode(), version.encode(),
                                     _cpu_signature().encode()])).hexdigest()[:16]
    target = cache_dir() / f"fastlstm-{key}.so"
    if not target.exists():
        try:
            target.parent.mkdir(parents=True, exist_ok=True)
            with tempfile.TemporaryDirectory(dir=target.parent) as tmp:
                src = Path(tmp) / "fastlstm.c"
                src.write_bytes(source)
                built = Path(tmp) / "fastlstm.so"
                done = subprocess.run([cc, *flags, str(src), "-o", str(built), "-lm"], capture_output=True,
                                      text=True, timeout=120)
                if done.returncode != 0:
                    log.warning("building the native fast path failed (%s); using Numba: %s", cc,
                                done.stderr.strip()[:500])
                    return None
                os.replace(built, target)  # atomic: concurrent first uses never load half a file
        except (OSError, subprocess.SubprocessError) as exc:
            log.warning("building the native fast path failed (%s); using Numba", exc)
            return None
    lib = ctypes.CDLL(str(target))
    for name, (restype, params) in SIGNATURES.items():
        function = getattr(lib, name)
        function.argtypes = [kind for _, kind in params]
        function.restype = restype
    return lib


_int, _ptr = ctypes.c_int, ctypes.c_void_p
# The kernel's entry points, each parameter by its name in _fastlstm.c: ``call`` passes arguments by
# these names, so that a reordered or missing argument is an error, not memory written in silence.
SIGNATURES: dict[str, tuple[Any, tuple[tuple[str, Any], ...]]] = {
    "dlo_forward": (None, (("B", _int), ("M", _int), ("S", _int), ("A", _int), ("MC", _int), ("H", _int),
                           ("L", _int), ("O", _int), ("states", _ptr), ("commands", _ptr), ("packed", _ptr),
                           ("out", _ptr), ("scratch", _ptr), ("threads", _int), ("packed_bf16", _ptr))),
    "dlo_rollout": (None, (("B", _int), ("M", _int), ("HZ", _int), ("S", _int), ("A", _int), ("H", _int),
                           ("L", _int), ("traj", _ptr), ("commands", _ptr), ("packed", _ptr), ("scratch", _ptr),
                           ("threads", _int), ("packed_bf16", _ptr), ("shared", _int))),
    "dlo_amx_init": (_int, ()),
    "dlo_amx_size": (ctypes.c_long, (("K", _int), ("N", _int))),
    "dlo_amx_pack": (None, (("K", _int), ("N", _int), ("w", _ptr), ("out", _ptr))),
    "dlo_scratch_size": (ctypes.c_long, (("B", _int), ("M", _int), ("H", _int), ("K0", _int))),
    "dlo_start_worker": (_int, ()),
}


def call(lib: ctypes.CDLL, name: str, **arguments: Any) -> Any:
    """``lib.name(...)`` with every parameter given by its name (``SIGNATURES``)."""
    params = [p for p, _ in SIGNATURES[name][1]]
    if set(arguments) != set(params):
        missing, extra = sorted(set(params) - set(arguments)), sorted(set(arguments) - set(params))
        raise TypeError(f"{name}: missing {missing}, unexpected {extra}")
    return getattr(lib, name)(*(arguments[p] for p in params))


@cache
def amx_available() -> bool:
    """Whether the kernel's bfloat16 path runs here: built for a CPU with AMX-BF16 (``-march=native``
    on one) and granted the tile state by Linux (``arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)``,
    asked once per process). ``DLOSHAPE_AMX=0`` turns it off."""
    if os.environ.get("DLOSHAPE_AMX", "1") == "0":
        return False
    lib = load()
    return lib is not None and bool(lib.dlo_amx_init())

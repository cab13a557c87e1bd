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

__all__ = ["amx_available", "cache_dir", "load"]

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
    c_int, ptr = ctypes.c_int, ctypes.c_void_p
    lib.dlo_forward.argtypes = [c_int] * 8 + [ptr] * 5 + [c_int, ptr]
    lib.dlo_forward.restype = None
    lib.dlo_rollout.argtypes = [c_int] * 7 + [ptr] * 4 + [c_int, ptr, c_int]
    lib.dlo_rollout.restype = None
    lib.dlo_amx_init.argtypes = []
    lib.dlo_amx_init.restype = c_int
    lib.dlo_amx_size.argtypes = [c_int, c_int]
    lib.dlo_amx_size.restype = ctypes.c_long
    lib.dlo_amx_pack.argtypes = [c_int, c_int, ptr, ptr]
    lib.dlo_amx_pack.restype = None
    lib.dlo_scratch_size.argtypes = [c_int, c_int, c_int, c_int]
    lib.dlo_scratch_size.restype = ctypes.c_long
    lib.dlo_start_worker.argtypes = []
    lib.dlo_start_worker.restype = c_int
    return lib


@cache
def amx_available() -> bool:
    """Whether the kernel's bfloat16 path runs here: built for a CPU with AMX-BF16 (``-march=native``
    on one) and granted the tile state by Linux (``arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)``,
    asked once per process). ``DLOSHAPE_AMX=0`` turns it off."""
    if os.environ.get("DLOSHAPE_AMX", "1") == "0":
        return False
    lib = load()
    return lib is not None and bool(lib.dlo_amx_init())

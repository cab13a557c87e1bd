"""The native (C) kernel of the fast path: compiled on first use, cached, loaded with ctypes.

The kernel (``_fastlstm.c``, shipped as source) is built with the system C compiler for this very
CPU (``-O3 -march=native -ffast-math``) into ``$DLOSHAPE_CACHE`` (default ``~/.cache/dloshape``),
under a name that hashes the source, the flags, the compiler and the CPU, so a cache shared between
machines never loads a library built for another processor. Without a compiler, or with
``DLOSHAPE_NATIVE=0``, :func:`load` returns None and ``make_fast`` gives the eager model instead.

The kernel's instruction-set path (``KERNEL_ISAS``: ``amx``, ``avx512-bf16``, ``avx512``, ``avx2``,
``generic``) is fixed when it is compiled: ``-march=native`` takes the best this CPU has. A lower one
is built on request (``load(isa=...)``, or ``DLOSHAPE_ISA=avx2`` for the whole process) by switching
the higher extensions off (``ISA_FLAGS``), so that every path the CPU can run can be timed and
tested on it; ``DLOSHAPE_AMX=0`` makes the default AVX512-BF16 on an AMX CPU.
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

from dloshape.errors import ConfigError

__all__ = ["ISA_FLAGS", "KERNEL_ISAS", "SIGNATURES", "amx_available", "bf16_available", "bind", "cache_dir", "call",
           "cpu_isas", "default_isa", "kernel_isa", "load", "unavailable"]

log = logging.getLogger(__name__)

FLAGS = ["-O3", "-march=native", "-mtune=native", "-ffast-math", "-fno-finite-math-only", "-fPIC", "-shared",
         "-std=gnu11", "-pthread"]
_X86_FLAGS = ["-mprefer-vector-width=512"]  # use the full width where AVX-512 exists (a no-op elsewhere)

# The kernel's paths as dlo_isa() numbers them, and what each needs of the CPU (/proc/cpuinfo flags).
KERNEL_ISAS = ("generic", "avx2", "avx512", "avx512-bf16", "amx")
_CPU_NEEDS = {"avx2": {"avx2", "fma"}, "avx512": {"avx512f"}, "avx512-bf16": {"avx512f", "avx512_bf16"},
              "amx": {"avx512f", "avx512_bf16", "amx_tile", "amx_bf16"}}
_NO_AMX = ["-mno-amx-tile", "-mno-amx-bf16", "-mno-amx-int8"]
# Added to -march=native to build a lower path than the CPU's best (x86 only).
ISA_FLAGS: dict[str, list[str]] = {"amx": [], "avx512-bf16": _NO_AMX, "avx512": ["-mno-avx512bf16", *_NO_AMX],
                                   "avx2": ["-mno-avx512f", *_NO_AMX]}


def _cpu_flags() -> set[str]:
    try:
        return next((set(line.split(":", 1)[1].split()) for line in Path("/proc/cpuinfo").read_text().splitlines()
                     if line.startswith("flags")), set())
    except OSError:
        return set()


def cpu_isas() -> tuple[str, ...]:
    """The kernel paths this CPU can run, best first (x86: from its flags; elsewhere ``generic``)."""
    if platform.machine() not in ("x86_64", "AMD64"):
        return ("generic",)
    flags = _cpu_flags()
    return tuple(isa for isa in reversed(KERNEL_ISAS[1:]) if _CPU_NEEDS[isa] <= flags)


def unavailable(isa: str) -> str | None:
    """Why this CPU cannot run the kernel path ``isa`` (a sentence naming the CPU flags it lacks),
    or None where it can."""
    if isa not in KERNEL_ISAS:
        return f"unknown kernel path {isa!r} (one of {', '.join(KERNEL_ISAS)})"
    runs = cpu_isas()
    if isa in runs:
        return None
    if isa not in _CPU_NEEDS:
        return f"the generic kernel path is not built on request on x86 (its paths: {', '.join(runs) or 'none'})"
    return (f"this CPU cannot run the {isa} kernel path: it lacks {', '.join(sorted(_CPU_NEEDS[isa] - _cpu_flags()))} "
            f"(its paths: {', '.join(runs) or 'none'})")


def _check_isa(isa: str) -> None:
    reason = unavailable(isa)
    if reason is not None:
        raise ConfigError(reason)


def default_isa() -> str | None:
    """The path :func:`load` builds by default: ``DLOSHAPE_ISA`` where set, else the CPU's best
    (AVX512-BF16 in place of AMX with ``DLOSHAPE_AMX=0``); None: whatever ``-march=native`` gives
    (not x86, or a CPU without even AVX2)."""
    forced = os.environ.get("DLOSHAPE_ISA", "")
    if forced and forced != "auto":
        _check_isa(forced)
        return forced
    runs = cpu_isas()
    if not runs or runs == ("generic",):
        return None
    best = runs[0]
    return "avx512-bf16" if best == "amx" and os.environ.get("DLOSHAPE_AMX", "1") == "0" else best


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
def load(isa: str | None = None) -> ctypes.CDLL | None:
    """The compiled kernel, or None where it cannot be built here (then the caller falls back).

    Args:
        isa: The path to build (``KERNEL_ISAS``; refused where the CPU cannot run it), or None: the
            default (:func:`default_isa`; on an AMX CPU whose tile state Linux refuses, AVX512-BF16).
    """
    if os.environ.get("DLOSHAPE_NATIVE", "1") == "0":
        return None
    if isa is None:
        isa = default_isa()
        lib = _build(isa)
        if isa == "amx" and lib is not None and not lib.dlo_amx_init():
            log.info("Linux refused the AMX tile state: the kernel's bfloat16 path uses AVX512-BF16")
            return _build("avx512-bf16")
        return lib
    _check_isa(isa)
    return _build(isa)


def _build(isa: str | None) -> ctypes.CDLL | None:
    cc = _compiler()
    if cc is None:
        log.info("no C compiler found: no fast path (the eager model runs)")
        return None
    source = resources.files("dloshape.models").joinpath("_fastlstm.c").read_bytes()
    x86 = platform.machine() in ("x86_64", "AMD64")
    flags = FLAGS + (_X86_FLAGS + ISA_FLAGS.get(isa or "", []) if x86 else [])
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
                    log.warning("building the native fast path failed (%s); using the eager model: %s", cc,
                                done.stderr.strip()[:500])
                    return None
                os.replace(built, target)  # atomic: concurrent first uses never load half a file
        except (OSError, subprocess.SubprocessError) as exc:
            log.warning("building the native fast path failed (%s); using the eager model", exc)
            return None
    return bind(ctypes.CDLL(str(target)))


def bind(lib: ctypes.CDLL) -> ctypes.CDLL:
    """``lib`` with the kernel's signatures (``SIGNATURES``) set on its functions."""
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
    "dlo_isa": (_int, ()),
    "dlo_amx_size": (ctypes.c_long, (("K", _int), ("N", _int))),
    "dlo_amx_pack": (None, (("K", _int), ("N", _int), ("w", _ptr), ("out", _ptr))),
    "dlo_scratch_size": (ctypes.c_long, (("B", _int), ("M", _int), ("H", _int), ("K0", _int))),
    "dlo_start_worker": (_int, ()),
    "dlo_panel_width": (_int, ()),  # the packed layout's, as dloshape.models.packing has it
    "dlo_head_offset": (ctypes.c_long, (("L", _int), ("K0", _int), ("H", _int))),
    "dlo_extras_offset": (ctypes.c_long, (("L", _int), ("K0", _int), ("H", _int), ("M", _int), ("O", _int))),
}


def call(lib: ctypes.CDLL, name: str, **arguments: Any) -> Any:
    """``lib.name(...)`` with every parameter given by its name (``SIGNATURES``)."""
    params = [p for p, _ in SIGNATURES[name][1]]
    if set(arguments) != set(params):
        missing, extra = sorted(set(params) - set(arguments)), sorted(set(arguments) - set(params))
        raise TypeError(f"{name}: missing {missing}, unexpected {extra}")
    return getattr(lib, name)(*(arguments[p] for p in params))


def kernel_isa(lib: ctypes.CDLL | None = None) -> str | None:
    """The instruction-set path ``lib`` (default: :func:`load`'s) was built for, or None: no kernel."""
    lib = load() if lib is None else lib
    return None if lib is None else KERNEL_ISAS[lib.dlo_isa()]


def bf16_available(lib: ctypes.CDLL | None = None) -> bool:
    """Whether ``lib`` (default: :func:`load`'s) runs the kernel's bfloat16 path here: built with
    AVX512-BF16 (dot products) or AMX-BF16 (tiles; then Linux must also grant the tile state,
    ``arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)``, asked once per process)."""
    lib = load() if lib is None else lib
    isa = kernel_isa(lib)
    return lib is not None and (isa == "avx512-bf16" or (isa == "amx" and bool(lib.dlo_amx_init())))


def amx_available() -> bool:
    """Whether the default kernel runs its bfloat16 path on AMX tiles (``DLOSHAPE_AMX=0``: never)."""
    return kernel_isa() == "amx" and bf16_available()

"""The native (C) kernel of the fast path: prebuilt with the package, else compiled on first use; loaded with ctypes.

The package build (``setup.py``) compiles the kernel (``_fastlstm.c``) once for each instruction-set
path (``KERNEL_ISAS``: ``amx``, ``avx512-bf16``, ``avx512``, ``avx2``, ``generic``) with portable
flags (:data:`~dloshape.models.kernel_build.PREBUILT_FLAGS`) into ``dloshape/models/kernels/``, so a
wheel carries them. :func:`load` takes the prebuilt library of the best path this CPU runs. Only
where there is none (a source checkout that was never built, a compiler that lacked the path's
flags at install time) or it does not load, it builds the kernel with the system C compiler for this
very CPU (``-O3 -march=native -ffast-math``) into ``$DLOSHAPE_CACHE`` (default ``~/.cache/dloshape``),
under a name that hashes the source, the flags, the compiler and the CPU, so a cache shared between
machines never loads a library built for another processor. Without either, or with
``DLOSHAPE_NATIVE=0``, :func:`load` returns None and ``make_fast`` gives the eager model instead;
``DLOSHAPE_NATIVE=build`` skips the prebuilt libraries. :func:`describe` says in one line which
path runs and where it came from.

The kernel's path is fixed when it is compiled. The default is the best this CPU has; a lower one is
loaded on request (``load(isa=...)``, or ``DLOSHAPE_ISA=avx2`` for the whole process; built at run
time by switching the higher extensions off, ``ISA_FLAGS``), so that every path the CPU can run can
be timed and tested on it; ``DLOSHAPE_AMX=0`` makes the default AVX512-BF16 on an AMX CPU.
"""

from __future__ import annotations

import ctypes
import hashlib
import logging
import os
import platform
import subprocess
import tempfile
from functools import cache
from importlib import resources
from pathlib import Path
from typing import Any

from dloshape.errors import ConfigError
from dloshape.models.kernel_build import COMMON_FLAGS, CPU_NEEDS, KERNEL_ISAS, compile_command, compiler, prebuilt_name

__all__ = ["ISA_FLAGS", "KERNEL_ISAS", "SIGNATURES", "amx_available", "bf16_available", "bind", "cache_dir", "call",
           "cpu_isas", "default_isa", "describe", "kernel_isa", "kernel_origin", "load", "prebuilt", "prebuilt_dir",
           "unavailable"]

log = logging.getLogger(__name__)

# The run-time build's flags: for this very CPU.
FLAGS = [COMMON_FLAGS[0], "-march=native", "-mtune=native", *COMMON_FLAGS[1:]]
_X86_FLAGS = ["-mprefer-vector-width=512"]  # use the full width where AVX-512 exists (a no-op elsewhere)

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
    return tuple(isa for isa in reversed(KERNEL_ISAS[1:]) if CPU_NEEDS[isa] <= flags)


def unavailable(isa: str) -> str | None:
    """Why this CPU cannot run the kernel path ``isa`` (a sentence naming the CPU flags it lacks),
    or None where it can."""
    if isa not in KERNEL_ISAS:
        return f"unknown kernel path {isa!r} (one of {', '.join(KERNEL_ISAS)})"
    runs = cpu_isas()
    if isa in runs:
        return None
    if isa not in CPU_NEEDS:
        return f"the generic kernel path is not built on request on x86 (its paths: {', '.join(runs) or 'none'})"
    return (f"this CPU cannot run the {isa} kernel path: it lacks {', '.join(sorted(CPU_NEEDS[isa] - _cpu_flags()))} "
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


_compiler = compiler
_ORIGIN: dict[str, str] = {}  # a loaded library's path -> "prebuilt" or "built at run time"


def prebuilt_dir() -> Path:
    """Where the package build puts the prebuilt kernels (``dloshape/models/kernels/``)."""
    return Path(__file__).resolve().parent / "kernels"


@cache
def load(isa: str | None = None) -> ctypes.CDLL | None:
    """The kernel, prebuilt or else built here, or None where there is neither (then the caller falls back).

    Args:
        isa: The path to load (``KERNEL_ISAS``; refused where the CPU cannot run it), or None: the
            default (:func:`default_isa`; on an AMX CPU whose tile state Linux refuses, AVX512-BF16).
    """
    if os.environ.get("DLOSHAPE_NATIVE", "1") == "0":
        return None
    if isa is None:
        isa = default_isa()
        lib = _open(isa)
        if isa == "amx" and lib is not None and not lib.dlo_amx_init():
            log.info("Linux refused the AMX tile state: the kernel's bfloat16 path uses AVX512-BF16")
            lib = _open("avx512-bf16")
        _announce(lib)
        return lib
    _check_isa(isa)
    return _open(isa)


def _open(isa: str | None) -> ctypes.CDLL | None:
    """The prebuilt library of path ``isa`` (None: the generic one) where one loads, else one built here."""
    if os.environ.get("DLOSHAPE_NATIVE", "1") != "build":
        lib = prebuilt(isa or "generic")
        if lib is not None:
            return lib
    return _build(isa)


def _source() -> bytes:
    return resources.files("dloshape.models").joinpath("_fastlstm.c").read_bytes()


def prebuilt(isa: str) -> ctypes.CDLL | None:
    """The library of path ``isa`` the package build made for this source, or None where there is
    none or it does not load here (said in the log). The CPU is not checked: see :func:`load`."""
    path = prebuilt_dir() / prebuilt_name(isa, _source())
    if not path.exists():
        stale = any(prebuilt_dir().glob(f"fastlstm-{isa}-*.so"))
        log.info("no prebuilt %s kernel%s (the fallback: building it at run time)", isa,
                 " of this source (the one there is of another: reinstall to rebuild it)" if stale else "")
        return None
    try:
        lib = bind(ctypes.CDLL(str(path)))
    except (OSError, AttributeError) as exc:  # not loadable here, or missing an entry point
        log.warning("the prebuilt %s kernel does not load (%s); the fallback: building it at run time", isa, exc)
        return None
    if KERNEL_ISAS[lib.dlo_isa()] != isa:
        log.warning("the prebuilt %s kernel runs the %s path; the fallback: building it at run time", isa,
                    KERNEL_ISAS[lib.dlo_isa()])
        return None
    _ORIGIN[str(path)] = "prebuilt"
    return lib


def _build(isa: str | None) -> ctypes.CDLL | None:
    source = _source()
    cc = compiler()
    if cc is None:
        log.info("no C compiler found: no fast path (the eager model runs)")
        return None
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
                done = subprocess.run(compile_command(cc, flags, src, built), capture_output=True, text=True,
                                      timeout=120)
                if done.returncode != 0:
                    log.warning("building the native fast path failed (%s); using the eager model: %s", cc,
                                done.stderr.strip()[:500])
                    return None
                os.replace(built, target)  # atomic: concurrent first uses never load half a file
        except (OSError, subprocess.SubprocessError) as exc:
            log.warning("building the native fast path failed (%s); using the eager model", exc)
            return None
    lib = bind(ctypes.CDLL(str(target)))
    _ORIGIN[str(target)] = "built at run time"
    return lib


def _announce(lib: ctypes.CDLL | None) -> None:
    """Log which kernel the default is, once per library (``load()`` and ``load(None)`` are cached apart)."""
    line = _describe(lib)
    if line not in _ANNOUNCED:
        _ANNOUNCED.add(line)
        log.info("%s", line)


_ANNOUNCED: set[str] = set()


def kernel_origin(lib: ctypes.CDLL) -> str:
    """Where ``lib`` came from: ``prebuilt`` (with the package) or ``built at run time`` (into the cache)."""
    return _ORIGIN.get(lib._name, "loaded by the caller")


def describe(lib: ctypes.CDLL | None = None) -> str:
    """One line naming the kernel path that runs and whether it is prebuilt or built at run time
    (default: :func:`load`'s kernel)."""
    return _describe(load() if lib is None else lib)


def _describe(lib: ctypes.CDLL | None) -> str:
    if lib is None:
        mode = os.environ.get("DLOSHAPE_NATIVE", "1")
        why = {"0": "DLOSHAPE_NATIVE=0",
               "build": "DLOSHAPE_NATIVE=build skips the prebuilt kernels and no C compiler builds one"}.get(
            mode, "no prebuilt kernel loads and no C compiler builds one")
        return f"native kernel: none ({why}); the eager model runs"
    return f"native kernel: {KERNEL_ISAS[lib.dlo_isa()]} path, {kernel_origin(lib)} ({Path(lib._name).name})"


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

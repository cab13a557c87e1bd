"""How the native kernel (``_fastlstm.c``) is compiled, for each of its instruction-set paths.

Two builds use it: the package build (``setup.py`` compiles every path this compiler can target,
with the portable flags of :data:`PREBUILT_FLAGS`, into ``dloshape/models/kernels/``, so a wheel
carries them) and the run-time fallback of :mod:`dloshape.models.native` (``-march=native``, into a
cache, where no prebuilt kernel loads). This module imports nothing of the package: ``setup.py``
loads it by its path, before the package and its dependencies are installed.
"""

from __future__ import annotations

import hashlib
import os
import platform
import shutil
from pathlib import Path

__all__ = ["COMMON_FLAGS", "CPU_NEEDS", "KERNEL_ISAS", "PREBUILT_FLAGS", "X86", "compile_command", "compiler",
           "prebuilt_isas", "prebuilt_name", "source_digest"]

# The kernel's paths as dlo_isa() numbers them, and what each needs of the CPU (/proc/cpuinfo flags).
KERNEL_ISAS = ("generic", "avx2", "avx512", "avx512-bf16", "amx")
CPU_NEEDS: dict[str, frozenset[str]] = {
    "avx2": frozenset({"avx2", "fma"}), "avx512": frozenset({"avx512f"}),
    "avx512-bf16": frozenset({"avx512f", "avx512_bf16"}),
    "amx": frozenset({"avx512f", "avx512_bf16", "amx_tile", "amx_bf16"})}

# Every build's flags but the target's. -fno-finite-math-only: the kernel must pass NaN through.
COMMON_FLAGS = ["-O3", "-ffast-math", "-fno-finite-math-only", "-fPIC", "-shared", "-std=gnu11", "-pthread"]

X86 = platform.machine() in ("x86_64", "AMD64")
# The prebuilt paths' targets: each names the extensions it uses (those CPU_NEEDS checks, no more),
# never -march=native, so a library built on one machine runs on every CPU that has them.
_BASE = ["-march=x86-64", "-mtune=generic", "-mprefer-vector-width=512"]  # full width where AVX-512 exists
_AVX512 = [*_BASE, "-mavx2", "-mfma", "-mavx512f"]
PREBUILT_FLAGS: dict[str, list[str]] = (
    {"generic": _BASE, "avx2": [*_BASE, "-mavx2", "-mfma"], "avx512": _AVX512,
     "avx512-bf16": [*_AVX512, "-mavx512bf16"], "amx": [*_AVX512, "-mavx512bf16", "-mamx-tile", "-mamx-bf16"]}
    if X86 else {"generic": []})  # elsewhere one path: the compiler's default target


def prebuilt_isas() -> tuple[str, ...]:
    """The paths the package build compiles on this platform, best first."""
    return tuple(isa for isa in reversed(KERNEL_ISAS) if isa in PREBUILT_FLAGS)


def source_digest(source: bytes) -> str:
    """A short digest of the kernel's source, part of a prebuilt library's name: a library built
    from another version of the source (an editable install after an edit) is never loaded."""
    return hashlib.sha256(source).hexdigest()[:12]


def prebuilt_name(isa: str, source: bytes) -> str:
    """The file name of the prebuilt library of path ``isa`` for the kernel ``source``."""
    return f"fastlstm-{isa}-{source_digest(source)}.so"


def compiler() -> str | None:
    """The C compiler to use: ``$CC``, else ``cc``, ``gcc`` or ``clang``, or None where none is found."""
    for name in (os.environ.get("CC"), "cc", "gcc", "clang"):
        if name and shutil.which(name):
            return name
    return None


def compile_command(cc: str, flags: list[str], source: str | Path, out: str | Path) -> list[str]:
    """The command line that compiles the kernel ``source`` into the shared library ``out``."""
    return [cc, *flags, str(source), "-o", str(out), "-lm"]


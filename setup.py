"""Build the native kernel at install time, once per instruction-set path (the metadata is pyproject.toml's).

``src/dloshape/models/_fastlstm.c`` is compiled for every path of
``dloshape.models.kernel_build.PREBUILT_FLAGS`` (portable flags, never ``-march=native``) into
``dloshape/models/kernels/``, in a wheel and, for ``pip install -e .``, in the source tree. A path the
compiler cannot target is skipped with a message, and with no C compiler at all nothing is built:
the install never fails for the kernel, whose run-time build (:mod:`dloshape.models.native`) stays the
fallback. The libraries are plain shared objects loaded with ctypes, not Python extensions; they
ride on ``build_ext`` so that setuptools puts them in the wheel and, in editable mode, in place.
"""

from __future__ import annotations

import importlib.util
import subprocess
import sys
import tempfile
from pathlib import Path

from setuptools import Extension, setup
from setuptools.command.bdist_wheel import bdist_wheel
from setuptools.command.build_ext import build_ext

ROOT = Path(__file__).resolve().parent
SOURCE = "src/dloshape/models/_fastlstm.c"
PACKAGE = "dloshape.models.kernels"  # a folder of libraries, not an importable package


def _kernel_build():  # type: ignore[no-untyped-def]
    """``dloshape.models.kernel_build``, loaded by its path: the package is not installed yet."""
    path = ROOT / "src" / "dloshape" / "models" / "kernel_build.py"
    spec = importlib.util.spec_from_file_location("_dloshape_kernel_build", path)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


kb = _kernel_build()


class BuildKernels(build_ext):
    """``build_ext`` for the kernel's libraries: our own compile line, and a path that fails is skipped."""

    def get_ext_filename(self, fullname: str) -> str:
        *package, isa = fullname.split(".")  # asked with the full name and with the last part alone
        return str(Path(*package, kb.prebuilt_name(isa, (ROOT / SOURCE).read_bytes())))

    def get_ext_fullname(self, ext_name: str) -> str:
        return ext_name  # the names are ours (PACKAGE + the path), not dotted module names to resolve

    def run(self) -> None:
        self._cc = kb.compiler()
        if self._cc is None:
            print("dloshape: no C compiler (CC, cc, gcc, clang): no prebuilt native kernel; "
                  "it is built on first use where a compiler exists", file=sys.stderr)
            self.extensions = []
        in_place = ROOT.joinpath("src", *PACKAGE.split("."))
        if self.inplace:  # an editable install: the libraries go beside the source (setuptools makes no folder)
            in_place.mkdir(exist_ok=True)
        super().run()
        if self.inplace:  # and those of an older source go
            keep = {Path(self.get_ext_filename(ext.name)).name for ext in self.extensions}
            for old in in_place.glob("fastlstm-*.so"):
                if old.name not in keep:
                    old.unlink()

    def build_extension(self, ext: Extension) -> None:
        isa = ext.name.rsplit(".", 1)[-1]
        out = Path(self.get_ext_fullpath(ext.name))
        out.parent.mkdir(parents=True, exist_ok=True)
        flags = kb.COMMON_FLAGS + kb.PREBUILT_FLAGS[isa]
        with tempfile.TemporaryDirectory() as tmp:  # built aside, moved in whole
            built = Path(tmp) / out.name
            done = subprocess.run(kb.compile_command(self._cc, flags, ROOT / SOURCE, built), capture_output=True,
                                  text=True)
            if done.returncode != 0:
                error = (done.stderr.strip().splitlines() or ["no message"])[-1]
                print(f"dloshape: skipping the {isa} kernel path: {self._cc} cannot build it with "
                      f"{' '.join(kb.PREBUILT_FLAGS[isa])} ({error})", file=sys.stderr)
                return
            built.replace(out)
        print(f"dloshape: built the {isa} kernel path ({out.name})", file=sys.stderr)


class PlatformWheel(bdist_wheel):
    """A wheel for any Python 3 on this platform: the libraries use no Python API (ctypes loads them)."""

    def get_tag(self) -> tuple[str, str, str]:
        _, _, plat = super().get_tag()
        return "py3", "none", plat


setup(
    ext_modules=[Extension(f"{PACKAGE}.{isa}", [SOURCE], optional=True) for isa in kb.prebuilt_isas()],
    cmdclass={"build_ext": BuildKernels, "bdist_wheel": PlatformWheel},
)

"""The native kernel built at install time (setup.py): each prebuilt path this CPU runs loads and agrees
with the eager model, the build skips a path its compiler cannot target, and a prebuilt library that
does not load falls back to the run-time build."""

from __future__ import annotations

import ctypes
import os
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest
import torch

from dloshape.models import ModelSpec, build_model, native
from dloshape.models.fast import FastTimeSeries
from dloshape.models.kernel_build import X86, prebuilt_isas, prebuilt_name, source_digest

SETUP = Path(__file__).resolve().parents[2] / "setup.py"
_SOURCE = Path(native.__file__).with_name("_fastlstm.c").read_bytes()


def _why_not(isa: str) -> str | None:
    """Why the prebuilt path ``isa`` cannot be tested here, or None."""
    if not any(native.prebuilt_dir().glob("fastlstm-*.so")):
        return "no prebuilt kernels: the package was not built (pip install -e . builds them)"
    if isa != "generic" and native.unavailable(isa) is not None:
        return native.unavailable(isa)
    if not (native.prebuilt_dir() / prebuilt_name(isa, _SOURCE)).exists():
        if any(native.prebuilt_dir().glob(f"fastlstm-*-{source_digest(_SOURCE)}.so")):
            return f"the {isa} path was not prebuilt (its compiler could not target it)"
        return "the prebuilt kernels are of another version of _fastlstm.c (reinstall: pip install -e .)"
    return None


@pytest.mark.parametrize("isa", [pytest.param(isa, marks=pytest.mark.skipif(_why_not(isa) is not None,
                                                                            reason=f"{isa}: {_why_not(isa)}"))
                                 for isa in prebuilt_isas()])
def test_each_prebuilt_path_this_cpu_runs_loads_and_agrees_with_the_eager_model(
        isa: str, monkeypatch: pytest.MonkeyPatch) -> None:
    lib = native.prebuilt(isa)
    assert lib is not None, f"the prebuilt {isa} kernel is there but does not load (or is of another source)"
    assert native.kernel_isa(lib) == isa and native.kernel_origin(lib) == "prebuilt"
    assert f"native kernel: {isa} path, prebuilt" in native.describe(lib)
    torch.manual_seed(0)
    model = build_model(ModelSpec("timeseries", "pos", 5, 24)).eval()
    monkeypatch.setattr(native, "load", lambda isa=None: lib)
    fast = FastTimeSeries(model)
    assert fast.isa == isa
    g = torch.Generator().manual_seed(1)
    for batch in (1, 7):
        states, commands = torch.randn(batch, 5, 24, 3, generator=g) * 0.1, torch.randn(batch, 5, 12, generator=g)
        with torch.no_grad():
            assert float((fast(states, commands) - model(states, commands)).abs().max()) < 1e-5


def test_the_default_kernel_is_the_prebuilt_one_where_there_is_one() -> None:
    best = native.default_isa() or "generic"
    if _why_not(best) is not None:
        pytest.skip(f"{best}: {_why_not(best)}")
    lib = native.load.__wrapped__()
    assert lib is not None and native.kernel_origin(lib) == "prebuilt"


def test_a_prebuilt_library_that_does_not_load_falls_back_to_the_run_time_build(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    if native.compiler() is None:
        pytest.skip("no C compiler: no run-time build to fall back to")
    isa = native.default_isa() or "generic"
    (tmp_path / "kernels").mkdir()
    (tmp_path / "kernels" / prebuilt_name(isa, _SOURCE)).write_bytes(b"not a library")
    monkeypatch.setattr(native, "prebuilt_dir", lambda: tmp_path / "kernels")
    monkeypatch.setenv("DLOSHAPE_CACHE", str(tmp_path / "cache"))
    assert native.prebuilt(isa) is None
    lib = native.load.__wrapped__()
    assert lib is not None and native.kernel_origin(lib) == "built at run time"
    assert native.describe(lib).startswith(f"native kernel: {isa} path, built at run time")


_FAKE_CC = """\
    #!{python}
    # A compiler that cannot target AMX and writes a stand-in for every other library.
    import sys
    if "-mamx-tile" in sys.argv:
        sys.exit("cc: error: unrecognized command-line option '-mamx-tile'")
    open(sys.argv[sys.argv.index("-o") + 1], "wb").write(b"stand-in")
"""


def _build_ext(tmp_path: Path, path: str, cc: str | None) -> subprocess.CompletedProcess[str]:
    """``setup.py build_ext`` into ``tmp_path/lib`` with only ``path`` on PATH."""
    env = {k: v for k, v in os.environ.items() if k != "CC"} | {"PATH": path}
    if cc is not None:
        env["CC"] = cc
    return subprocess.run([sys.executable, str(SETUP), "-q", "build_ext", "--build-lib", str(tmp_path / "lib"),
                           "--build-temp", str(tmp_path / "temp")], cwd=SETUP.parent, env=env,
                          capture_output=True, text=True, timeout=300)


def _setup_skip() -> str | None:
    if not SETUP.exists():
        return "no setup.py: the tests run from an installed package, not a source tree"
    from importlib.metadata import PackageNotFoundError, version

    try:
        major = int(version("setuptools").split(".")[0])
    except (PackageNotFoundError, ValueError):
        return "no setuptools here (the package build's tool)"
    if major < 77:  # pip builds in its own environment, with what pyproject.toml asks for
        return f"setuptools {version('setuptools')} here reads no PEP 639 license (pyproject.toml asks for >= 77)"
    return None


@pytest.mark.skipif(not X86, reason="one kernel path outside x86: nothing to skip")
@pytest.mark.skipif(_setup_skip() is not None, reason=str(_setup_skip()))
def test_the_package_build_skips_a_path_its_compiler_cannot_target(tmp_path: Path) -> None:
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    (bin_dir / "cc").write_text(textwrap.dedent(_FAKE_CC.format(python=sys.executable)))
    (bin_dir / "cc").chmod(0o755)
    done = _build_ext(tmp_path, str(bin_dir), None)
    assert done.returncode == 0, done.stderr
    assert "skipping the amx kernel path" in done.stderr and "-mamx-tile" in done.stderr
    built = sorted(p.name.rsplit("-", 1)[0] for p in (tmp_path / "lib").rglob("fastlstm-*.so"))
    assert built == sorted(f"fastlstm-{isa}" for isa in prebuilt_isas() if isa != "amx")


@pytest.mark.skipif(_setup_skip() is not None, reason=str(_setup_skip()))
def test_the_package_build_without_a_compiler_builds_nothing_and_does_not_fail(tmp_path: Path) -> None:
    (tmp_path / "empty").mkdir()
    done = _build_ext(tmp_path, str(tmp_path / "empty"), "/nonexistent")
    assert done.returncode == 0, done.stderr
    assert "no C compiler" in done.stderr
    assert not list(tmp_path.rglob("fastlstm-*.so"))


def test_a_kernel_library_names_its_path() -> None:
    lib = native.load()
    if lib is None:
        pytest.skip("no native kernel here")
    assert isinstance(lib, ctypes.CDLL)
    assert native.describe().startswith(f"native kernel: {native.kernel_isa(lib)} path, ")


def test_bench_names_the_kernel_its_timings_are_of(monkeypatch: pytest.MonkeyPatch,
                                                   capsys: pytest.CaptureFixture[str]) -> None:
    import json

    from dloshape import bench
    from dloshape.cli import main

    monkeypatch.setattr(bench, "bench_model", lambda repeats: {"repeats": repeats})
    assert main(["bench", "model", "--json", "--repeats", "1"]) == 0
    assert json.loads(capsys.readouterr().out)["kernel"] == native.describe()

"""The native kernel's interface: the ctypes signatures are the C source's, parameter by name, and the
C side reads the packed-weight layout that models.packing writes."""

from __future__ import annotations

import re
from importlib import resources

import pytest

from dloshape.models import native


def _c_parameters(source: str, name: str) -> list[str]:
    """Parameter names of the exported C function ``name`` in ``source``."""
    match = re.search(rf"^(?:void|int|long) {name}\(([^)]*)\)\s*{{", source, re.M)
    assert match is not None, f"{name} is not defined in _fastlstm.c"
    params = [p.strip() for p in match.group(1).replace("\n", " ").split(",") if p.strip() and p.strip() != "void"]
    return [re.split(r"[\s*]+", p)[-1] for p in params]


def test_every_signature_is_the_c_sources_by_name() -> None:
    source = resources.files("dloshape.models").joinpath("_fastlstm.c").read_text()
    for name, (_restype, params) in native.SIGNATURES.items():
        assert [p for p, _ in params] == _c_parameters(source, name), name


def test_a_call_with_a_missing_or_unknown_argument_is_refused() -> None:
    with pytest.raises(TypeError, match=r"dlo_amx_size: missing \['N'\], unexpected \['n'\]"):
        native.call(object(), "dlo_amx_size", K=1, n=2)  # type: ignore[arg-type]


@pytest.mark.skipif(native.load() is None, reason="no C compiler")
@pytest.mark.parametrize(("layers", "inputs", "hidden", "history", "outputs"),
                         [(1, 84, 64, 5, 72), (3, 33, 128, 1, 21), (2, 7, 5, 10, 3)])
def test_the_c_kernel_reads_the_packed_layout_python_writes(layers: int, inputs: int, hidden: int, history: int,
                                                            outputs: int) -> None:
    from dloshape.models.packing import PANEL, PackedLayout

    lib = native.load()
    layout = PackedLayout(layers, inputs, hidden, history, outputs, bf16=True)
    assert native.call(lib, "dlo_panel_width") == PANEL
    assert native.call(lib, "dlo_head_offset", L=layers, K0=inputs, H=hidden) == layout.head_offset
    assert (native.call(lib, "dlo_extras_offset", L=layers, K0=inputs, H=hidden, M=history, O=outputs)
            == layout.extras_offset)


def test_the_numba_backend_is_gone_with_a_sentence() -> None:
    from dloshape import ConfigError
    from dloshape.models import ModelSpec, build_model
    from dloshape.models.fast import FastTimeSeries

    with pytest.raises(ConfigError, match="Numba backend was removed"):
        FastTimeSeries(build_model(ModelSpec("timeseries", "pos", 2, 24)), backend="numba")


def test_the_c_side_fills_its_jobs_by_field_name() -> None:
    # A positional initialiser would take a reordered job_t field in silence.
    source = resources.files("dloshape.models").joinpath("_fastlstm.c").read_text()
    initialisers = re.findall(r"job_t \w+ = \{([^}]*)\}", source)
    assert initialisers
    for fields in initialisers:
        assert all(re.match(r"\s*\.\w+\s*=", part) for part in fields.split(",") if part.strip()), fields

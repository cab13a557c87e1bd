"""The native kernel's interface: the ctypes signatures are the C source's, parameter by name."""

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

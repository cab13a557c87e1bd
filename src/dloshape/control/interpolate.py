"""Node-count mapping (paper §IV-B, Eq. 8) and an arc-length variant.

``index``: the paper's method. Nodes of the source cable sit at normalised positions
(i - 1) / (n_in - 1), those of the target at (i' - 1) / (n_out - 1); each coordinate is linearly
interpolated between the source nodes.

``arclength`` (beyond the paper): the source nodes are placed by the cumulative length of the
polyline through them, and the target nodes are read off at the arc-length fractions of dloshape's
node convention, (j + 0.5) / n_out of the cable (extrapolating linearly beyond the first and last
source nodes, which themselves sit half a node spacing inside the cable's ends). Index-based
interpolation assumes equally spaced nodes at the ends; the arc-length variant follows the geometry.
"""

from __future__ import annotations

import numpy as np

from dloshape.errors import ConfigError

__all__ = ["METHODS", "interpolation_matrix", "resample_nodes"]

METHODS = ("index", "arclength")


def resample_nodes(states: np.ndarray, n_out: int, method: str = "index") -> np.ndarray:
    """Map ``states (..., n_in, D)`` to ``(..., n_out, D)``; positions are the first 3 entries of D."""
    x = np.asarray(states, dtype=float)
    if method not in METHODS:
        raise ConfigError(f"interpolation method must be one of {', '.join(METHODS)}, got {method!r}")
    if x.ndim < 2 or x.shape[-2] < 2:
        raise ConfigError(f"need at least 2 nodes to interpolate, got shape {x.shape}")
    if n_out < 2:
        raise ConfigError(f"n_out must be >= 2, got {n_out}")
    n_in = x.shape[-2]
    if n_in == n_out:
        return x.copy()
    flat = x.reshape(-1, n_in, x.shape[-1])
    out = np.empty((flat.shape[0], n_out, x.shape[-1]))
    for b, item in enumerate(flat):
        if method == "index":
            src = np.linspace(0.0, 1.0, n_in)
            dst = np.linspace(0.0, 1.0, n_out)
        else:
            seg = np.linalg.norm(np.diff(item[:, :3], axis=0), axis=1)
            arc = np.concatenate([[0.0], np.cumsum(seg)])
            spacing = arc[-1] / (n_in - 1)
            length = arc[-1] + spacing  # node j at (j + 0.5) spacing: half a spacing beyond each end node
            src = (arc + 0.5 * spacing) / length
            dst = (np.arange(n_out) + 0.5) / n_out
        out[b] = _interp_extrapolate(dst, src, item)
    return out.reshape(*x.shape[:-2], n_out, x.shape[-1])


def _interp_extrapolate(xq: np.ndarray, xp: np.ndarray, fp: np.ndarray) -> np.ndarray:
    """Piecewise-linear interpolation of the rows of ``fp`` at ``xq``, extended linearly at both ends."""
    k = np.clip(np.searchsorted(xp, xq) - 1, 0, len(xp) - 2)
    w = (xq - xp[k]) / np.maximum(xp[k + 1] - xp[k], 1e-12)
    return fp[k] + w[:, None] * (fp[k + 1] - fp[k])


def interpolation_matrix(n_in: int, n_out: int, method: str = "index") -> np.ndarray:
    """(n_out, n_in) linear map taking node values of an n_in-node cable to n_out nodes.

    For ``index`` it is Eq. (8). For ``arclength`` the nodes are placed at dloshape's arc-length
    fractions (j + 0.5) / n of an inextensible cable, which is what :func:`resample_nodes` does for
    evenly spaced nodes; as a fixed matrix it can map batched predictions cheaply.
    """
    if method not in METHODS:
        raise ConfigError(f"interpolation method must be one of {', '.join(METHODS)}, got {method!r}")
    if method == "index":
        src, dst = np.linspace(0.0, 1.0, n_in), np.linspace(0.0, 1.0, n_out)
    else:
        src, dst = (np.arange(n_in) + 0.5) / n_in, (np.arange(n_out) + 0.5) / n_out
    return _interp_extrapolate(dst, src, np.eye(n_in))

"""The native kernel's packed-weight layout, defined once on the Python side.

The kernel (``_fastlstm.c``) reads the time-series bi-LSTM's weights from one float32 buffer. This
module says where each part lies (:class:`PackedLayout`) and writes matrices in the kernel's panel
order; the C side exports the same offsets (``dlo_panel_width``, ``dlo_head_offset``,
``dlo_extras_offset``), and :class:`~dloshape.models.fast.FastTimeSeries` refuses a kernel whose
offsets differ (a test pins them too). The buffer, in order:

- per layer ``l`` (inputs K_l: S + A for the first, 2H after it): w_ih forward (K_l, 4H) |
  w_ih backward (K_l, 4H) | bias (8H, forward first) | w_hh forward (H, 4H) | w_hh backward (H, 4H);
- the head: w_head (M * 2H, O) | b_head (O);
- bfloat16 path only: input mean (K_0) | 1 / input std (K_0) | the first layer's unfolded bias
  (8H) | 32 zeros (the tiles read a bias row up to 32 columns past its end).

Every matrix is in panels of ``PANEL`` columns (:func:`panelled`), a bias plain. Glossary: S state
floats (N x D), A commands, H hidden units, M history, O outputs (= S), L layers.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["PANEL", "PackedLayout", "panelled", "panelled_size", "stacked"]

PANEL = 16  # columns per panel (PW in _fastlstm.c)
BIAS_OVERREAD = 32  # floats the bfloat16 tiles may read past the first layer's bias


def panelled_size(k: int, n: int, width: int = PANEL) -> int:
    """Floats a (K, N) matrix takes in panels (N padded to a multiple of ``width``)."""
    return k * -(-n // width) * width


def panelled(w: np.ndarray, width: int = PANEL) -> np.ndarray:
    """A row-major (K, N) matrix as the native kernel reads it: panels of ``width`` columns, each
    contiguous over the rows (N padded with zeros to a multiple of ``width``), flattened."""
    k, n = w.shape
    padded = np.zeros((k, panelled_size(1, n, width)), np.float32)
    padded[:, :n] = w
    return np.ascontiguousarray(padded.reshape(k, -1, width).transpose(1, 0, 2)).ravel()


def stacked(w_ih: np.ndarray, w_hh: np.ndarray, tile: int = 32) -> np.ndarray:
    """[W_ih; W_hh] as one (K, 4H) matrix for the bfloat16 paths, each part's rows padded with zeros
    to a multiple of ``tile``: the kernel multiplies [x_t, h] by it in one pass (``recurrence_fused``),
    or x_t and h by its parts (packed by ``dlo_amx_pack``)."""
    kx, kh = -(-w_ih.shape[0] // tile) * tile, -(-w_hh.shape[0] // tile) * tile
    out = np.zeros((kx + kh, w_ih.shape[1]), np.float32)
    out[:w_ih.shape[0]] = w_ih
    out[kx:kx + w_hh.shape[0]] = w_hh
    return out


@dataclass(frozen=True)
class PackedLayout:
    """Where each part of the float32 buffer lies, in floats from its start.

    Attributes:
        layers: L.
        inputs: K_0 = S + A, the first layer's inputs.
        hidden: H.
        history: M.
        outputs: O.
        bf16: Whether the buffer ends with the bfloat16 path's extras.
    """

    layers: int
    inputs: int
    hidden: int
    history: int
    outputs: int
    bf16: bool = False

    def layer_size(self, layer: int) -> int:
        """Floats of layer ``layer``'s part: both w_ih, the bias, both w_hh."""
        k = self.inputs if layer == 0 else 2 * self.hidden
        four_h = 4 * self.hidden
        return 2 * panelled_size(k, four_h) + 2 * four_h + 2 * panelled_size(self.hidden, four_h)

    @property
    def head_offset(self) -> int:
        """Where the head starts (the layers' weights end); ``dlo_head_offset`` in C."""
        return sum(self.layer_size(layer) for layer in range(self.layers))

    @property
    def head_size(self) -> int:
        """Floats of the head: its panelled weights and its bias."""
        return panelled_size(self.history * 2 * self.hidden, self.outputs) + self.outputs

    @property
    def extras_offset(self) -> int:
        """Where the bfloat16 path's extras start; ``dlo_extras_offset`` in C."""
        return self.head_offset + self.head_size

    @property
    def size(self) -> int:
        """Floats of the whole buffer."""
        extras = 2 * self.inputs + 8 * self.hidden + BIAS_OVERREAD if self.bf16 else 0
        return self.extras_offset + extras

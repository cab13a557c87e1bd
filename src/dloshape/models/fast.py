"""The fast inference path for the time-series bi-LSTM at small batch sizes.

At batch 1 a PyTorch LSTM spends most of its time in per-operator overhead. Here the recurrences
— every time step of both directions of a layer, with h @ W_hh and the gates fused — run in one
Numba-compiled call per layer, with a rational tanh (the approximation Eigen uses for float32,
error ~1e-7). The input projections of all time steps (one small matrix product per layer) and
the head stay in PyTorch, whose small-batch GEMM is the fastest here, and the normalisation is
folded into their weights. ``FastTimeSeries`` takes and returns the same tensors as the model and
is tested against it to 1e-5. Measured speed-up: see ``dloshape bench model`` and the README.
"""

from __future__ import annotations

import numpy as np
import torch

from dloshape.errors import ConfigError
from dloshape.models.base import DynamicsModel
from dloshape.models.timeseries import TimeSeriesBiLSTM

__all__ = ["FastTimeSeries", "fast_available", "make_fast"]

try:  # Numba is a dependency, but the package keeps working (eager) without it.
    import numba
    from numba import njit
except ImportError:  # pragma: no cover - exercised only where numba is missing
    numba = None  # type: ignore[assignment]


def fast_available() -> bool:
    return numba is not None


if numba is not None:

    @njit(cache=True, fastmath=True, inline="always")
    def _tanh1(v):  # pragma: no cover - compiled
        # Rational approximation of tanh on [-7.9, 7.9] (Eigen's float32 kernel), error ~1e-7.
        v = min(max(v, np.float32(-7.90531110763549805)), np.float32(7.90531110763549805))
        v2 = v * v
        p = v2 * np.float32(-2.76076847742355e-16) + np.float32(2.00018790482477e-13)
        p = p * v2 + np.float32(-8.60467152213735e-11)
        p = p * v2 + np.float32(5.12229709037114e-08)
        p = p * v2 + np.float32(1.48572235717979e-05)
        p = p * v2 + np.float32(6.37261928875436e-04)
        p = p * v2 + np.float32(4.89352455891786e-03)
        q = v2 * np.float32(1.19825839466702e-06) + np.float32(1.18534705686654e-04)
        q = q * v2 + np.float32(2.26843463243900e-03)
        q = q * v2 + np.float32(4.89352518554385e-03)
        return v * p / q

    @njit(cache=True, fastmath=True)
    def _tanh(x: np.ndarray) -> np.ndarray:  # pragma: no cover - compiled
        """Element-wise rational tanh of a 1-D float32 array, in place."""
        for i in range(x.shape[0]):
            x[i] = _tanh1(x[i])
        return x

    @njit(cache=True, fastmath=True)
    def _matmul_into(h: np.ndarray, w: np.ndarray, out: np.ndarray) -> None:  # pragma: no cover - compiled
        """out (B, N) = h (B, K) @ w (K, N). Row-of-w outer loop: each weight row is read once per sample
        and the inner loop is a contiguous multiply-add the compiler vectorises (no BLAS threads)."""
        b, k_dim = h.shape
        n = w.shape[1]
        for r in range(b):
            o = out[r]
            for j in range(n):
                o[j] = 0.0
            for k in range(k_dim):
                hk = h[r, k]
                row = w[k]
                for j in range(n):
                    o[j] += hk * row[j]

    @njit(cache=True, fastmath=True)
    def _recurrence(pre: np.ndarray, w_hh_f: np.ndarray, w_hh_b: np.ndarray) -> np.ndarray:  # pragma: no cover
        """Both directions of one bi-LSTM layer. pre: (B, M, 8H) input projections + biases, forward
        direction's gates first; w_hh_*: (H, 4H). Returns (B, M, 2H): [forward h_t, backward h_t]."""
        b, m, eight_h = pre.shape
        hid = eight_h // 8
        out = np.empty((b, m, 2 * hid), np.float32)
        gates = np.empty((b, 4 * hid), np.float32)
        zbuf = np.empty((b, 4 * hid), np.float32)
        tc = np.empty(hid, np.float32)
        half = np.float32(0.5)
        scale = np.full(4 * hid, half, np.float32)
        scale[2 * hid: 3 * hid] = 1.0
        for direction in range(2):
            w_hh = w_hh_f if direction == 0 else w_hh_b
            off = 4 * hid * direction
            col = hid * direction
            h = np.zeros((b, hid), np.float32)
            c = np.zeros((b, hid), np.float32)
            for s in range(m):
                t = m - 1 - s if direction == 1 else s
                if s == 0:
                    gates[:] = 0.0
                elif b <= 2:
                    _matmul_into(h, w_hh, gates)  # gates i, f, g, o
                else:
                    gates[:] = np.dot(h, w_hh)  # BLAS wins once there are several rows
                for r in range(b):
                    z = zbuf[r]
                    pr = pre[r, t]
                    g = gates[r]
                    for j in range(4 * hid):  # pre-activations; sigmoid(x) = (tanh(x / 2) + 1) / 2
                        z[j] = (g[j] + pr[off + j]) * scale[j]
                    _tanh(z)
                    hr = h[r]
                    cr = c[r]
                    for j in range(hid):
                        cj = (half * z[hid + j] + half) * cr[j] + (half * z[j] + half) * z[2 * hid + j]
                        cr[j] = cj
                        tc[j] = cj
                    _tanh(tc)
                    for j in range(hid):
                        hj = (half * z[3 * hid + j] + half) * tc[j]
                        hr[j] = hj
                        out[r, t, col + j] = hj
        return out


class FastTimeSeries:
    """Compiled forward pass of a :class:`TimeSeriesBiLSTM`, same call signature as the model.

    Weights are copied at construction; call :meth:`refresh` after changing the model's weights
    (online learning does, for the head). Batches larger than ``max_batch`` go to the eager model,
    whose batched kernels win there.
    """

    max_batch = 4

    def __init__(self, model: DynamicsModel):
        if numba is None:
            raise ConfigError("the fast path needs numba (pip install numba)")
        if not isinstance(model, TimeSeriesBiLSTM):
            raise ConfigError(f"the fast path supports the timeseries model, not {model.spec.model!r}")
        self.model = model
        self.spec = model.spec
        self.refresh()
        self(torch.zeros(1, self.spec.history, self.spec.nodes, self.spec.dim),
             torch.zeros(1, self.spec.history, 12))  # compile now, not in the first control step

    def refresh(self) -> None:
        """Re-read the model's weights and normalisation."""
        m = self.model
        lstm = m.lstm

        def arr(t: torch.Tensor) -> np.ndarray:
            return np.ascontiguousarray(t.detach().cpu().numpy().astype(np.float32))

        # Normalisation is folded into the weights: the first projection takes raw [X, U] (its
        # weights divided by the input std, its bias shifted by the mean), and the head directly
        # gives the physical change of state (weights and bias scaled by the delta std, plus its mean).
        spec = self.spec
        in_mean = torch.cat([m.state_mean.reshape(-1), m.command_mean]).detach().cpu().double()
        in_std = torch.cat([m.state_std.reshape(-1), m.command_std]).detach().cpu().double()
        layers = []
        for layer in range(lstm.num_layers):
            p = {name: getattr(lstm, f"{name}_l{layer}") for name in ("weight_ih", "weight_hh", "bias_ih", "bias_hh")}
            r = {name: getattr(lstm, f"{name}_l{layer}_reverse") for name in p}
            w_ih = torch.cat([p["weight_ih"], r["weight_ih"]], 0).detach().cpu().double()  # (8H, I)
            bias = torch.cat([p["bias_ih"] + p["bias_hh"], r["bias_ih"] + r["bias_hh"]]).detach().cpu().double()
            if layer == 0:
                w_ih = w_ih / in_std
                bias = bias - w_ih @ in_mean
            # Input projections stay in PyTorch (its small-batch GEMM is the fastest here).
            layers.append((w_ih.t().contiguous().float(), bias.float(), arr(p["weight_hh"].T), arr(r["weight_hh"].T)))
        self._layers = layers
        self._out_shape = (spec.nodes, spec.dim)
        self.refresh_head()

    def refresh_head(self) -> None:
        """Re-read only the head (what online learning changes), scaled to the physical change of state."""
        m = self.model
        d_std = m.delta_std.reshape(-1).detach().cpu().double()
        d_mean = m.delta_mean.reshape(-1).detach().cpu().double()
        head_w = m.head.weight.detach().cpu().double() * d_std[:, None]
        head_b = m.head.bias.detach().cpu().double() * d_std + d_mean
        self._head = (head_w.t().contiguous().float(), head_b.float())

    def forward_unchecked(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """The fast forward without shape checks (inputs: float32 CPU tensors without grad)."""
        b, m = states.shape[:2]
        x = torch.cat([states.reshape(b, m, -1), commands[:, :m]], dim=-1).reshape(b * m, -1)
        for w_ih, bias, w_f, w_b in self._layers:
            pre = torch.addmm(bias, x, w_ih).reshape(b, m, -1).numpy()
            x = torch.from_numpy(_recurrence(pre, w_f, w_b)).reshape(b * m, -1)
        delta = torch.addmm(self._head[1], x.reshape(b, -1), self._head[0])
        return states[:, -1] + delta.reshape(b, *self._out_shape)

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """X_k (B, N, D) from ``states (B, M, N, D)`` and ``commands (B, >=M, A)``, like the model."""
        self.model.check_inputs(states, commands)
        with torch.no_grad():
            if states.shape[0] > self.max_batch:  # large batches: PyTorch's batched kernels are faster
                return self.model(states, commands)
            return self.forward_unchecked(states.detach().cpu().float(), commands.detach().cpu().float())


def make_fast(model: DynamicsModel) -> FastTimeSeries | DynamicsModel:
    """The fast path where one exists for ``model`` (timeseries + numba), else the model itself."""
    if numba is not None and isinstance(model, TimeSeriesBiLSTM):
        return FastTimeSeries(model)
    return model

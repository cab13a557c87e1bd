"""The fast inference path for the time-series bi-LSTM at small batch sizes.

At batch 1 a PyTorch LSTM spends most of its time in per-operator overhead. Two backends:

- ``native`` (preferred): the whole forward — input projections, both directions of every layer,
  the gates, the head and the residual — in one call of a small C kernel (``_fastlstm.c``) that is
  compiled for this CPU on first use (see :mod:`dloshape.models.native`).
- ``numba`` (where no C compiler exists): the recurrences of each layer in one Numba call, the
  input projections and the head in PyTorch.

Both use a rational tanh (the approximation Eigen uses for float32, error ~1e-7) and fold the
normalisation into the first projection and the head. ``FastTimeSeries`` takes and returns the
same tensors as the model and is tested against it to 1e-5. Measured speed-up: see
``dloshape bench model`` and the README.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import torch

from dloshape.errors import ConfigError
from dloshape.models import native
from dloshape.models.base import N_COMMANDS, DynamicsModel
from dloshape.models.timeseries import TimeSeriesBiLSTM

__all__ = ["KERNEL_PATHS", "PRECISIONS", "BF16Predictor", "EagerPredictor", "FastTimeSeries", "Predictor",
           "bf16_kernel", "bf16_supported", "default_threads", "fast_available", "kernel_paths", "make_fast",
           "path_name", "resolve_precision"]

PRECISIONS = ("fp32", "bf16", "bf16-checked", "auto")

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


PANEL = 16  # columns per panel of the native kernel (PW in _fastlstm.c)


def _panelled_size(k: int, n: int, width: int = PANEL) -> int:
    """Floats a (K, N) matrix takes in panels (N padded to a multiple of ``width``)."""
    return k * -(-n // width) * width


def _panelled(w: np.ndarray, width: int = PANEL) -> np.ndarray:
    """A row-major (K, N) matrix as the native kernel reads it: panels of ``width`` columns, each
    contiguous over the rows (N padded with zeros to a multiple of ``width``), flattened."""
    k, n = w.shape
    padded = np.zeros((k, _panelled_size(1, n, width)), np.float32)
    padded[:, :n] = w
    return np.ascontiguousarray(padded.reshape(k, -1, width).transpose(1, 0, 2)).ravel()


def _stacked(w_ih: np.ndarray, w_hh: np.ndarray, tile: int = 32) -> np.ndarray:
    """[W_ih; W_hh] as one (K, 4H) matrix for the AMX path, each part's rows padded with zeros to a
    multiple of ``tile``: the kernel multiplies [x_t, h] by it in one pass (``recurrence_fused``), or
    x_t and h by its parts."""
    kx, kh = -(-w_ih.shape[0] // tile) * tile, -(-w_hh.shape[0] // tile) * tile
    out = np.zeros((kx + kh, w_ih.shape[1]), np.float32)
    out[:w_ih.shape[0]] = w_ih
    out[kx:kx + w_hh.shape[0]] = w_hh
    return out


@runtime_checkable
class Predictor(Protocol):
    """What the MPC calls: the one-step prediction of a model, maybe compiled.

    ``predictor(states (B, M, N, D), commands (B, >=M, A))`` gives X_k (B, N, D), as the model does.
    ``refresh`` re-reads the model's weights after they change (``head_only``: only the last layer
    changed, as in online learning). ``threads`` is how many cores one call keeps busy.
    """

    threads: int

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor: ...

    def refresh(self, head_only: bool = False) -> None: ...


class EagerPredictor:
    """A model as a :class:`Predictor`, through its own PyTorch forward pass (reads live weights)."""

    threads = 1

    def __init__(self, model: DynamicsModel):
        self.model = model
        self.spec = model.spec

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        with torch.no_grad():
            return self.model(states, commands)

    def refresh(self, head_only: bool = False) -> None:
        """Nothing to do: the forward pass reads the model's weights as they are."""


def bf16_supported() -> bool:
    """Whether this CPU runs bfloat16 GEMMs natively (AVX512-BF16 or AMX-BF16, through oneDNN)."""
    try:
        return bool(torch.backends.mkldnn.is_available() and torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def bf16_kernel() -> str:
    """Which bfloat16 path ``precision bf16`` takes here: ``amx`` (the native kernel on AMX tiles),
    ``avx512-bf16`` (the native kernel's VDPBF16PS dot products, where AMX is missing or off),
    ``onednn`` (:class:`BF16Predictor`: PyTorch's oneDNN kernels; no native kernel with bf16 here)
    or ``none``."""
    if native.load() is not None and native.bf16_available():
        return "amx" if native.kernel_isa() == "amx" else "avx512-bf16"
    return "onednn" if bf16_supported() else "none"


# The native kernel's paths, by the name ``dloshape bench`` reports: (instruction set it is built
# for, precision). Each is what the kernel runs when built for that set alone: AMX tiles, AVX512-BF16
# dot products (bfloat16 weights, float32 sums and gates), AVX-512 or AVX2 float32.
KERNEL_PATHS: dict[str, tuple[str, str]] = {"amx": ("amx", "bf16"), "avx512-bf16": ("avx512-bf16", "bf16"),
                                             "avx512": ("avx512", "fp32"), "avx2": ("avx2", "fp32")}


def kernel_paths() -> dict[str, tuple[str, str]]:
    """The native kernel's paths this CPU can run (``KERNEL_PATHS``, best first), or none without a
    compiler. AMX needs Linux's grant of the tile state too."""
    if native.load() is None:
        return {}
    runs = native.cpu_isas()
    paths = {name: path for name, path in KERNEL_PATHS.items() if path[0] in runs}
    if "amx" in paths and not native.bf16_available(native.load("amx")):
        del paths["amx"]
    return paths


def path_name(predictor: object) -> str:
    """The instruction-set path a predictor runs: ``amx`` or ``avx512-bf16`` (the native kernel in
    bfloat16), ``avx512``, ``avx2`` or ``generic`` (the native kernel in float32), ``numba``,
    ``onednn`` (:class:`BF16Predictor`) or ``eager`` (PyTorch's own forward pass)."""
    if isinstance(predictor, BF16Predictor):
        return "onednn"
    if not isinstance(predictor, FastTimeSeries):
        return "eager"
    if predictor.backend != "native" or predictor.isa is None:
        return predictor.backend
    if predictor.precision == "bf16":
        return predictor.isa
    return "avx512" if predictor.isa in ("amx", "avx512-bf16") else predictor.isa


class BF16Predictor:
    """A model's network in bfloat16, its normalisation and residual add in float32.

    The weights are cast once (``refresh`` casts them again after they change). Inputs are normalised
    in float32 and cast to bfloat16; oneDNN then runs the LSTM and head GEMMs with float32
    accumulation, on AMX tiles where the CPU has them (oneDNN asks Linux for the tile state itself)
    and AVX512-BF16 otherwise. The network's output, the normalised change of state, comes back in
    float32 and is added to the float32 state: bfloat16's 8-bit mantissa would otherwise round node
    positions of half a metre to 2 mm.
    """

    threads = 1

    def __init__(self, model: DynamicsModel):
        if not bf16_supported():
            raise ConfigError("this CPU has no native bfloat16 (AVX512-BF16 or AMX); use precision fp32")
        self.model = model
        self.spec = model.spec
        self._net: DynamicsModel = model
        self.refresh()

    def refresh(self, head_only: bool = False) -> None:
        import copy

        if head_only:
            self._net.head.load_state_dict({k: v.to(torch.bfloat16) for k, v in self.model.head.state_dict().items()})
            return
        self._net = copy.deepcopy(self.model).to(torch.bfloat16).eval()

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        m = self.model
        m.check_inputs(states, commands)
        with torch.no_grad():
            xs = ((states - m.state_mean) / m.state_std).to(torch.bfloat16)
            us = ((commands[:, : self.spec.history] - m.command_mean) / m.command_std).to(torch.bfloat16)
            delta = self._net.core(xs, us).float()
            return states[:, -1] + delta * m.delta_std + m.delta_mean


class FastTimeSeries:
    """Compiled forward pass of a :class:`TimeSeriesBiLSTM`, same call signature as the model.

    Weights are copied at construction; call :meth:`refresh` after changing the model's weights
    (online learning does, for the head). Batches larger than ``max_batch`` go to the eager model,
    whose batched kernels win there. ``threads=2`` (native backend) runs the two directions of each
    layer on two cores; use it only where a core is free — with every core busy (parallel trials)
    its spinning barrier makes it slower, not faster.
    """

    NATIVE_MAX_BATCH = 64  # the native kernel takes the whole batch in one pass (an MPC population)
    NUMBA_MAX_BATCH = 4

    def __init__(self, model: DynamicsModel, backend: str = "auto", threads: int = 1, precision: str = "fp32",
                 isa: str | None = None):
        if not isinstance(model, TimeSeriesBiLSTM):
            raise ConfigError(f"the fast path supports the timeseries model, not {model.spec.model!r}")
        if backend not in ("auto", "native", "numba"):
            raise ConfigError(f"unknown fast-path backend {backend!r} (auto, native or numba)")
        if isa is not None and backend == "numba":
            raise ConfigError("a kernel instruction set (isa) is the native backend's, not numba's")
        lib = native.load(isa) if backend in ("auto", "native") else None
        if (backend == "native" or isa is not None) and lib is None:
            raise ConfigError("the native fast path needs a C compiler (cc, gcc or clang; see DLOSHAPE_NATIVE)")
        if lib is None and numba is None:
            raise ConfigError("the fast path needs a C compiler or numba (pip install numba)")
        if threads not in (1, 2):
            raise ConfigError(f"the fast path runs on 1 or 2 threads, not {threads}")
        if threads == 2 and (lib is None or not lib.dlo_start_worker()):
            raise ConfigError("two fast-path threads need the native backend (a C compiler) and pthreads")
        if precision not in ("fp32", "bf16"):
            raise ConfigError(f"the fast path runs in fp32 or bf16, not {precision!r}")
        if precision == "bf16" and (lib is None or not native.bf16_available(lib)):
            raise ConfigError("the fast path's bf16 needs AVX512-BF16 or AMX-BF16 (with Linux granting the tile "
                              f"state) and a C compiler; the kernel here is {native.kernel_isa(lib) if lib else 'none'}"
                              "; use precision fp32")
        self.precision = precision
        self.isa = native.kernel_isa(lib) if lib is not None else None  # the kernel's build (native.KERNEL_ISAS)
        self.share_prefix = True  # see rollout; bench mpc measures what it saves
        self._lib = lib
        self.max_batch = self.NATIVE_MAX_BATCH if lib is not None else self.NUMBA_MAX_BATCH
        self.threads = threads
        self.backend = "native" if lib is not None else "numba"
        self.model = model
        self.spec = model.spec
        self.refresh()
        self(torch.zeros(1, self.spec.history, self.spec.nodes, self.spec.dim),
             torch.zeros(1, self.spec.history, 12))  # compile now, not in the first control step

    def refresh(self, head_only: bool = False) -> None:
        """Re-read the model's weights and normalisation (``head_only``: only the head's)."""
        if head_only:
            self.refresh_head()
            return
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
        self._size = spec.nodes * spec.dim
        if self._lib is not None:
            # One buffer in the kernel's order: per layer w_ih fwd (K, 4H) | w_ih bwd | bias (8H) |
            # w_hh fwd (H, 4H) | w_hh bwd,
            # then the head (M * 2H, O) | its bias, every matrix in 16-column panels (see _fastlstm.c);
            # the head's slice is rewritten by refresh_head.
            four_h = 4 * lstm.hidden_size
            parts = [np.concatenate([_panelled(w.numpy()[:, :four_h]), _panelled(w.numpy()[:, four_h:]),
                                     b.numpy().ravel(), _panelled(wf), _panelled(wb)])
                     for w, b, wf, wb in layers]
            body = np.concatenate(parts)
            size = spec.nodes * spec.dim
            head_size = _panelled_size(spec.history * 2 * lstm.hidden_size, size) + size
            extras = np.zeros(0, np.float32)
            if self.precision == "bf16":  # see _fastlstm.c: the bf16 path normalises its inputs itself
                w0, b0 = layers[0][0].double(), layers[0][1].double()  # folded: w / std, b - (w / std) @ mean
                extras = np.concatenate([in_mean.numpy(), 1.0 / in_std.numpy(),
                                         (b0 + in_mean @ w0).numpy(), np.zeros(32)]).astype(np.float32)
                # (the zeros: the tiles read a bias row up to 32 columns past its end)
            self._packed = np.concatenate([body, np.zeros(head_size, np.float32), extras])
            self._head_offset = body.size
            self._packed_ptr = self._packed.ctypes.data
            self._hidden, self._num_layers = lstm.hidden_size, lstm.num_layers
            self._scratch = np.zeros(self._lib.dlo_scratch_size(self.max_batch, spec.history, lstm.hidden_size,
                                                                size + N_COMMANDS), np.float32)
            self._scratch_ptr = self._scratch.ctypes.data
            self._bf16_ptr: int | None = None
            if self.precision == "bf16":
                unfolded = [(w * in_std[:, None].float() if i == 0 else w, wf, wb)
                            for i, (w, _, wf, wb) in enumerate(layers)]
                self._pack_bf16([_stacked(ih, hh) for w, wf, wb in unfolded
                                 for ih, hh in ((w.numpy()[:, :four_h], wf), (w.numpy()[:, four_h:], wb))])
        self.refresh_head()

    def _pack_bf16(self, matrices: list[np.ndarray]) -> None:
        """The AMX path's copy of the weights: every matrix of the body (per layer and direction
        ``_stacked(W_ih, W_hh)``, forward first) and room for the head, in bfloat16 tiles
        (``dlo_amx_pack``); the head is packed by refresh_head."""
        assert self._lib is not None
        lib = self._lib
        sizes = [lib.dlo_amx_size(*w.shape) for w in matrices]
        head_k, head_n = self.spec.history * 2 * self._hidden, self.spec.nodes * self.spec.dim
        self._bf16 = np.zeros(sum(sizes) + lib.dlo_amx_size(head_k, head_n), np.uint16)
        offset = 0
        for w, size in zip(matrices, sizes, strict=True):
            w = np.ascontiguousarray(w, np.float32)
            lib.dlo_amx_pack(w.shape[0], w.shape[1], w.ctypes.data, self._bf16.ctypes.data + 2 * offset)
            offset += size
        self._bf16_head_offset = offset
        self._bf16_ptr = self._bf16.ctypes.data

    def refresh_head(self) -> None:
        """Re-read only the head (what online learning changes), scaled to the physical change of state."""
        m = self.model
        d_std = m.delta_std.reshape(-1).detach().cpu().double()
        d_mean = m.delta_mean.reshape(-1).detach().cpu().double()
        head_w = m.head.weight.detach().cpu().double() * d_std[:, None]
        head_b = m.head.bias.detach().cpu().double() * d_std + d_mean
        self._head = (head_w.t().contiguous().float(), head_b.float())
        if self._lib is not None:
            w, b = _panelled(self._head[0].numpy()), self._head[1].numpy()
            o = self._head_offset
            self._packed[o:o + w.size] = w
            self._packed[o + w.size:o + w.size + b.size] = b
            if self.precision == "bf16":
                head = np.ascontiguousarray(self._head[0].numpy(), np.float32)
                self._lib.dlo_amx_pack(head.shape[0], head.shape[1], head.ctypes.data,
                                       self._bf16.ctypes.data + 2 * self._bf16_head_offset)

    def _forward_native(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        b, m = states.shape[:2]
        s = states.contiguous()
        u = commands.contiguous()
        out = torch.empty(b, *self._out_shape)
        assert self._lib is not None
        native.call(self._lib, "dlo_forward", B=b, M=m, S=self._size, A=u.shape[-1], MC=u.shape[1], H=self._hidden,
                    L=self._num_layers, O=self._size, states=s.data_ptr(), commands=u.data_ptr(),
                    packed=self._packed_ptr, out=out.data_ptr(), scratch=self._scratch_ptr, threads=self.threads,
                    packed_bf16=self._bf16_ptr)
        return out

    def forward_unchecked(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """The fast forward without shape checks (inputs: float32 CPU tensors without grad)."""
        if self._lib is not None:
            return self._forward_native(states, commands)
        b, m = states.shape[:2]
        x = torch.cat([states.reshape(b, m, -1), commands[:, :m]], dim=-1).reshape(b * m, -1)
        for w_ih, bias, w_f, w_b in self._layers:
            pre = torch.addmm(bias, x, w_ih).reshape(b, m, -1).numpy()
            x = torch.from_numpy(_recurrence(pre, w_f, w_b)).reshape(b * m, -1)
        delta = torch.addmm(self._head[1], x.reshape(b, -1), self._head[0])
        return states[:, -1] + delta.reshape(b, *self._out_shape)

    def rollout(self, states: torch.Tensor, commands: torch.Tensor, horizon: int) -> torch.Tensor | None:
        """:func:`~dloshape.models.base.rollout` in one native call (the window shifted in C, no Python
        between the steps): ``states (B, M, N, D)``, ``commands (B, M - 1 + H, A)`` -> ``(B, H, N, D)``.
        None where the native kernel does not take the batch (the caller then rolls out step by step).

        Where every sample has the same measured states and past commands (an MPC population, whose
        candidates differ only in the commands they try), the first layer's forward direction runs
        the shared time steps once and the input projections skip their copies (``share_prefix``,
        on by default; the same arithmetic, so the result differs only by float rounding).
        :meth:`rollout_population` takes such a population without the tensors or the test."""
        b, m = states.shape[:2]
        if self._lib is None or b > self.max_batch or states.requires_grad or commands.requires_grad:
            return None
        self.model.check_inputs(states, commands[:, :m])
        if commands.shape[1] < m - 1 + horizon:
            raise ConfigError(f"a rollout of {horizon} steps needs {m - 1 + horizon} commands, got {commands.shape[1]}")
        traj = np.empty((b, m + horizon, self._size), np.float32)
        traj[:, :m] = _plain(states).numpy().reshape(b, m, self._size)
        u = np.ascontiguousarray(_plain(commands[:, :m - 1 + horizon]).numpy())
        shared = (b > 1 and (states.stride(0) == 0 or bool((traj[:, :m] == traj[:1, :m]).all()))  # stride 0: expanded
                  and bool((u[:, :m - 1] == u[:1, :m - 1]).all()))
        return torch.from_numpy(self._rollout_native(traj, u, horizon, shared))

    def rollout_population(self, history: np.ndarray, past_commands: np.ndarray, commands: np.ndarray,
                           horizon: int) -> np.ndarray | None:
        """An MPC population's rollout in one native call, NumPy in and out (at a population's size
        each torch operation costs microseconds): every sample starts from the measured states
        ``history (M, N, D)`` and the commands applied between them ``past_commands (M - 1, A)``,
        and tries its own ``commands (B, H, A)``. Returns float32 ``(B, H, N, D)``, what
        :meth:`rollout` gives for the same inputs, or None where the native kernel does not take
        the batch."""
        m, b = self.spec.history, commands.shape[0]
        if self._lib is None or b > self.max_batch:
            return None
        if history.shape != (m, *self._out_shape) or past_commands.shape != (m - 1, N_COMMANDS) \
                or commands.shape[1:] != (horizon, N_COMMANDS):
            raise ConfigError(f"a population rollout needs history ({m}, {', '.join(map(str, self._out_shape))}), "
                              f"past commands ({m - 1}, {N_COMMANDS}) and commands (B, {horizon}, {N_COMMANDS}); "
                              f"got {history.shape}, {past_commands.shape} and {commands.shape}")
        traj = np.empty((b, m + horizon, self._size), np.float32)
        traj[:, :m] = history.reshape(m, self._size)
        u = np.empty((b, m - 1 + horizon, N_COMMANDS), np.float32)
        u[:, :m - 1] = past_commands
        u[:, m - 1:] = commands
        return self._rollout_native(traj, u, horizon, b > 1)

    def _rollout_native(self, traj: np.ndarray, u: np.ndarray, horizon: int, shared: bool) -> np.ndarray:
        """The kernel's rollout: ``traj (B, M + H, S)`` holds the measured states in its first M
        frames and gets the predictions; ``u (B, M - 1 + H, A)``; both contiguous float32.
        ``shared``: every sample has the same history (used where ``share_prefix`` is on)."""
        assert self._lib is not None
        b, m = traj.shape[0], traj.shape[1] - horizon
        native.call(self._lib, "dlo_rollout", B=b, M=m, HZ=horizon, S=self._size, A=u.shape[-1], H=self._hidden,
                    L=self._num_layers, traj=traj.ctypes.data, commands=u.ctypes.data, packed=self._packed_ptr,
                    scratch=self._scratch_ptr, threads=self.threads, packed_bf16=self._bf16_ptr,
                    shared=int(shared and self.share_prefix))
        return traj[:, m:].reshape(b, horizon, *self._out_shape)

    def __call__(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """X_k (B, N, D) from ``states (B, M, N, D)`` and ``commands (B, >=M, A)``, like the model."""
        self.model.check_inputs(states, commands)
        if states.shape[0] > self.max_batch:  # large batches: PyTorch's batched kernels are faster
            with torch.no_grad():
                return self.model(states, commands)
        return self.forward_unchecked(_plain(states), _plain(commands))


def _plain(t: torch.Tensor) -> torch.Tensor:
    """``t`` as a float32 CPU tensor outside autograd (itself when it is one already: no copies on the
    fast path's batch-1 calls, where each tensor operation costs about a microsecond)."""
    if t.dtype is torch.float32 and t.device.type == "cpu" and not t.requires_grad:
        return t
    return t.detach().cpu().float()


def resolve_precision(model: DynamicsModel, precision: str) -> str:
    """What ``precision`` means for ``model`` here: ``auto`` is ``bf16-checked`` where the native
    kernel runs the model in bfloat16, on AMX tiles or AVX512-BF16 dot products (bf16's speed, and
    an MPC that settles in fp32 the comparisons bf16's error could decide otherwise: ``dloshape
    bench mpc`` and ``bench decisions``; the AVX512-BF16 path is not yet measured on a CPU of its
    class), else ``fp32`` (oneDNN's bfloat16, the other bf16 path, measured slower than the fp32
    kernel on the MPC's batches)."""
    if precision not in PRECISIONS:
        raise ConfigError(f"precision must be one of {', '.join(PRECISIONS)}, got {precision!r}")
    if precision != "auto":
        return precision
    native_bf16 = bf16_kernel() in ("amx", "avx512-bf16")
    return "bf16-checked" if isinstance(model, TimeSeriesBiLSTM) and native_bf16 else "fp32"


def make_fast(model: DynamicsModel, threads: int = 1, precision: str = "fp32") -> Predictor:
    """The fast path where one exists for ``model`` (timeseries, with a C compiler or numba), else
    the model's own forward pass (:class:`EagerPredictor`). ``threads=2`` asks for the two-core
    native kernel and falls back to one thread where it cannot run. ``precision``: ``fp32`` (exact,
    the default), ``bf16`` (the native kernel on AMX tiles or AVX512-BF16 where the CPU has them,
    else :class:`BF16Predictor` on oneDNN; refused where the CPU has no native bfloat16),
    ``bf16-checked`` (the same predictor: the MPC's :class:`~dloshape.control.mpc.ExactCheck` adds
    the fp32 one) or ``auto`` (:func:`resolve_precision`: bf16-checked where the kernel runs bf16,
    else fp32)."""
    if resolve_precision(model, precision) in ("bf16", "bf16-checked"):
        if bf16_kernel() in ("amx", "avx512-bf16") and isinstance(model, TimeSeriesBiLSTM):
            return FastTimeSeries(model, threads=2 if threads >= 2 else 1, precision="bf16")
        return BF16Predictor(model)
    if isinstance(model, TimeSeriesBiLSTM) and (numba is not None or native.load() is not None):
        two = threads >= 2 and native.load() is not None
        return FastTimeSeries(model, threads=2 if two else 1)
    return EagerPredictor(model)


def default_threads() -> int:
    """Threads for the fast path of a single trial: two where the machine has two cores to spare."""
    import os

    return 2 if (os.cpu_count() or 1) >= 2 else 1

"""The fast inference path for the time-series bi-LSTM at small batch sizes.

At batch 1 a PyTorch LSTM spends most of its time in per-operator overhead. The fast path runs the
whole forward — input projections, both directions of every layer, the gates, the head and the
residual — and the whole MPC rollout in one call of a small C kernel (``_fastlstm.c``), prebuilt
with the package for each instruction-set path, else compiled for this CPU on first use
(:mod:`dloshape.models.native`; its weight layout: :mod:`dloshape.models.packing`). Without either,
:func:`make_fast` gives the model's own forward pass (:class:`EagerPredictor`).

The kernel uses a rational tanh (the approximation Eigen uses for float32, error ~1e-7) and folds
the normalisation into the first projection and the head. ``FastTimeSeries`` takes and returns the
same tensors as the model and is tested against it to 1e-5. Measured speed-up: ``dloshape bench
model`` and ``docs/results/``.
"""

from __future__ import annotations

import numpy as np
import torch

from dloshape.errors import ConfigError
from dloshape.models import native
from dloshape.models.base import N_COMMANDS, DynamicsModel
from dloshape.models.packing import PackedLayout, panelled, stacked
from dloshape.models.predictors import BF16Predictor, EagerPredictor, Predictor, bf16_supported
from dloshape.models.timeseries import TimeSeriesBiLSTM

__all__ = ["KERNEL_PATHS", "PRECISIONS", "BF16Predictor", "EagerPredictor", "FastTimeSeries", "Predictor",
           "bf16_kernel", "bf16_supported", "default_threads", "kernel_paths", "make_fast",
           "path_name", "resolve_precision"]

PRECISIONS = ("fp32", "bf16", "bf16-checked", "auto")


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
    bfloat16), ``avx512``, ``avx2`` or ``generic`` (the native kernel in float32),
    ``onednn`` (:class:`BF16Predictor`) or ``eager`` (PyTorch's own forward pass)."""
    if isinstance(predictor, BF16Predictor):
        return "onednn"
    if not isinstance(predictor, FastTimeSeries):
        return "eager"
    if predictor.precision == "bf16":
        return predictor.isa
    return "avx512" if predictor.isa in ("amx", "avx512-bf16") else predictor.isa


class FastTimeSeries:
    """Compiled forward pass of a :class:`TimeSeriesBiLSTM`, same call signature as the model.

    Weights are copied at construction; call :meth:`refresh` after changing the model's weights
    (online learning does, for the head). Batches larger than ``max_batch`` go to the eager model,
    whose batched kernels win there. ``threads=2`` runs the two directions of each
    layer on two cores; use it only where a core is free — with every core busy (parallel trials)
    its spinning barrier makes it slower, not faster.
    """

    NATIVE_MAX_BATCH = 64  # the native kernel takes the whole batch in one pass (an MPC population)

    def __init__(self, model: DynamicsModel, backend: str = "native", threads: int = 1, precision: str = "fp32",
                 isa: str | None = None):
        if not isinstance(model, TimeSeriesBiLSTM):
            raise ConfigError(f"the fast path supports the timeseries model, not {model.spec.model!r}")
        if backend == "numba":
            raise ConfigError("the Numba backend was removed (it had no rollout, so an MPC step ran no faster "
                              "than eager PyTorch); the fast path is the native kernel (a C compiler), and "
                              "make_fast gives the eager model where there is none")
        if backend not in ("auto", "native"):
            raise ConfigError(f"unknown fast-path backend {backend!r} (native)")
        lib = native.load(isa)
        if lib is None:
            raise ConfigError("the fast path needs the prebuilt kernel or a C compiler (cc, gcc or clang; see "
                              "DLOSHAPE_NATIVE); make_fast gives the eager model where there is neither")
        if threads not in (1, 2):
            raise ConfigError(f"the fast path runs on 1 or 2 threads, not {threads}")
        if threads == 2 and not lib.dlo_start_worker():
            raise ConfigError("two fast-path threads need pthreads")
        if precision not in ("fp32", "bf16"):
            raise ConfigError(f"the fast path runs in fp32 or bf16, not {precision!r}")
        if precision == "bf16" and not native.bf16_available(lib):
            raise ConfigError("the fast path's bf16 needs AVX512-BF16 or AMX-BF16 (with Linux granting the tile "
                              f"state); the kernel here is {native.kernel_isa(lib)}; use precision fp32")
        self.precision = precision
        self.isa: str = native.KERNEL_ISAS[lib.dlo_isa()]  # the kernel's build
        self.share_prefix = True  # see rollout; bench mpc measures what it saves
        self._lib = lib
        self.max_batch = self.NATIVE_MAX_BATCH
        self.threads = threads
        self.backend = "native"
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
            layers.append((w_ih.t().contiguous().float(), bias.float(), arr(p["weight_hh"].T), arr(r["weight_hh"].T)))
        self._out_shape = (spec.nodes, spec.dim)
        self._size = size = spec.nodes * spec.dim
        self._hidden, self._num_layers = lstm.hidden_size, lstm.num_layers
        layout = PackedLayout(layers=lstm.num_layers, inputs=size + N_COMMANDS, hidden=lstm.hidden_size,
                              history=spec.history, outputs=size, bf16=self.precision == "bf16")
        if (native.call(self._lib, "dlo_head_offset", L=layout.layers, K0=layout.inputs, H=layout.hidden)
                != layout.head_offset):
            raise ConfigError("the native kernel's weight layout is not models.packing's (a stale build?)")
        # One buffer in the kernel's order (models.packing); the head's slice is rewritten by refresh_head.
        four_h = 4 * lstm.hidden_size
        body = np.concatenate([np.concatenate([panelled(w.numpy()[:, :four_h]), panelled(w.numpy()[:, four_h:]),
                                               b.numpy().ravel(), panelled(wf), panelled(wb)])
                               for w, b, wf, wb in layers])
        self._packed = np.zeros(layout.size, np.float32)
        self._packed[:body.size] = body
        if layout.bf16:  # the bf16 path normalises its inputs itself (see _fastlstm.c)
            w0, b0 = layers[0][0].double(), layers[0][1].double()  # folded: w / std, b - (w / std) @ mean
            extras = np.concatenate([in_mean.numpy(), 1.0 / in_std.numpy(), (b0 + in_mean @ w0).numpy()])
            self._packed[layout.extras_offset:layout.extras_offset + extras.size] = extras
        self._layout = layout
        self._packed_ptr = self._packed.ctypes.data
        self._scratch = np.zeros(self._lib.dlo_scratch_size(self.max_batch, spec.history, lstm.hidden_size,
                                                            size + N_COMMANDS), np.float32)
        self._scratch_ptr = self._scratch.ctypes.data
        self._bf16_ptr: int | None = None
        if layout.bf16:
            unfolded = [(w * in_std[:, None].float() if i == 0 else w, wf, wb)
                        for i, (w, _, wf, wb) in enumerate(layers)]
            self._pack_bf16([stacked(ih, hh) for w, wf, wb in unfolded
                             for ih, hh in ((w.numpy()[:, :four_h], wf), (w.numpy()[:, four_h:], wb))])
        self.refresh_head()

    def _pack_bf16(self, matrices: list[np.ndarray]) -> None:
        """The AMX path's copy of the weights: every matrix of the body (per layer and direction
        ``packing.stacked(W_ih, W_hh)``, forward first) and room for the head, in bfloat16 tiles
        (``dlo_amx_pack``); the head is packed by refresh_head."""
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
        w, b = panelled(self._head[0].numpy()), self._head[1].numpy()
        o = self._layout.head_offset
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
        native.call(self._lib, "dlo_forward", B=b, M=m, S=self._size, A=u.shape[-1], MC=u.shape[1], H=self._hidden,
                    L=self._num_layers, O=self._size, states=s.data_ptr(), commands=u.data_ptr(),
                    packed=self._packed_ptr, out=out.data_ptr(), scratch=self._scratch_ptr, threads=self.threads,
                    packed_bf16=self._bf16_ptr)
        return out

    def forward_unchecked(self, states: torch.Tensor, commands: torch.Tensor) -> torch.Tensor:
        """The fast forward without shape checks (inputs: float32 CPU tensors without grad)."""
        return self._forward_native(states, commands)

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
        if b > self.max_batch or states.requires_grad or commands.requires_grad:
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
        if b > self.max_batch:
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
    """The fast path where one exists for ``model`` (timeseries, with the native kernel), else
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
    if isinstance(model, TimeSeriesBiLSTM) and native.load() is not None:
        return FastTimeSeries(model, threads=2 if threads >= 2 else 1)
    return EagerPredictor(model)


def default_threads() -> int:
    """Threads for the fast path of a single trial: two where the machine has two cores to spare."""
    import os

    return 2 if (os.cpu_count() or 1) >= 2 else 1

from __future__ import annotations

import numpy as np
import pytest
import torch

from dloshape import ConfigError
from dloshape.models import ModelSpec, Normalization, build_model, native
from dloshape.models.fast import EagerPredictor, FastTimeSeries, bf16_supported, make_fast

BACKENDS = [pytest.param("native", marks=pytest.mark.skipif(native.load() is None, reason="no C compiler"))]


def _model(state: str, history: int, nodes: int = 24, **kw) -> torch.nn.Module:  # type: ignore[no-untyped-def]
    torch.manual_seed(1)
    model = build_model(ModelSpec("timeseries", state, history, nodes, **kw)).eval()
    g = torch.Generator().manual_seed(2)
    d = model.spec.dim
    norm = Normalization(state_mean=torch.rand(nodes, d, generator=g).numpy(),
                         state_std=(0.5 + torch.rand(nodes, d, generator=g)).numpy(),
                         delta_mean=0.01 * torch.rand(nodes, d, generator=g).numpy(),
                         delta_std=(0.01 + 0.01 * torch.rand(nodes, d, generator=g)).numpy(),
                         command_mean=torch.rand(12, generator=g).numpy(),
                         command_std=(0.5 + torch.rand(12, generator=g)).numpy())
    model.set_normalization(norm)
    return model


@pytest.mark.slow
@pytest.mark.skipif(native.load() is None, reason="no C compiler")
def test_the_second_thread_takes_a_job_posted_before_it_runs() -> None:
    # In a fresh process the first two-thread call can post its job before the second thread has
    # run at all; a thread that then looked up the job count itself took that job for an old one,
    # and its caller waited forever (6 of 10 fresh processes hung with this small model).
    import subprocess
    import sys

    script = ("import torch\n"
              "from dloshape.models import ModelSpec, build_model\n"
              "from dloshape.models.fast import FastTimeSeries\n"
              "model = build_model(ModelSpec('timeseries', 'pos', 5, 24, 64, 1)).eval()\n"
              "FastTimeSeries(model, threads=1)\n"
              "fast = FastTimeSeries(model, threads=2)\n"
              "print(tuple(fast(torch.zeros(3, 5, 24, 3), torch.zeros(3, 5, 12)).shape))\n")
    for _ in range(5):
        done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
        assert done.returncode == 0 and done.stdout.strip() == "(3, 24, 3)", done.stderr[-800:]


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize(("state", "history", "batch"), [("pos", 5, 1), ("pos", 1, 2), ("pos-vel", 3, 4),
                                                         ("pos", 5, 3), ("pos", 10, 1)])
@pytest.mark.parametrize("threads", [1, 2])
def test_fast_path_matches_eager(state: str, history: int, batch: int, backend: str, threads: int) -> None:
    model = _model(state, history)
    fast = FastTimeSeries(model, backend=backend, threads=threads)
    assert fast.backend == backend
    states = torch.randn(batch, history, 24, model.spec.dim)
    commands = torch.randn(batch, history, 12)
    with torch.no_grad():
        expected = model(states, commands)
    got = fast(states, commands)
    assert got.shape == expected.shape
    assert (got - expected).abs().max() < 1e-5


@pytest.mark.parametrize("backend", BACKENDS)
def test_fast_path_real_architecture_and_refresh(backend: str) -> None:
    model = _model("pos", 5, nodes=7, hidden=128, layers=3)
    fast = FastTimeSeries(model, backend=backend)
    states, commands = torch.randn(1, 5, 7, 3), torch.randn(1, 5, 12)
    with torch.no_grad():
        model.head.bias.add_(0.5)
        expected = model(states, commands)
    assert (fast(states, commands) - expected).abs().max() > 1e-4  # still the old weights
    fast.refresh()
    assert (fast(states, commands) - expected).abs().max() < 1e-5


def test_fast_path_large_batches_use_eager_kernels() -> None:
    model = _model("pos", 2)
    fast = FastTimeSeries(model)
    batch = fast.max_batch + 3
    states, commands = torch.randn(batch, 2, 24, 3), torch.randn(batch, 2, 12)
    with torch.no_grad():
        assert (fast(states, commands) - model(states, commands)).abs().max() < 1e-6


@pytest.mark.skipif(native.load() is None, reason="no C compiler")
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [9, 32, 64])
def test_native_kernel_takes_population_sized_batches(batch: int, threads: int) -> None:
    model = _model("pos", 5)
    fast = FastTimeSeries(model, backend="native", threads=threads)
    assert fast.max_batch >= 32
    states, commands = torch.randn(batch, 5, 24, 3), torch.randn(batch, 6, 12)
    with torch.no_grad():
        expected = model(states, commands[:, :5])
    assert (fast(states, commands) - expected).abs().max() < 1e-5


def test_fast_path_checks_inputs_and_model() -> None:
    fast = FastTimeSeries(_model("pos", 2))
    with pytest.raises(ConfigError, match="shape"):
        fast(torch.randn(1, 3, 24, 3), torch.randn(1, 3, 12))
    with pytest.raises(ConfigError, match="timeseries"):
        FastTimeSeries(build_model(ModelSpec("chain-bilstm", "pos", 1, 24)))


@pytest.mark.parametrize("backend", BACKENDS)
def test_refresh_head_follows_a_changed_head(backend: str) -> None:
    model = _model("pos", 3)
    fast = FastTimeSeries(model, backend=backend)
    states, commands = torch.randn(1, 3, 24, 3), torch.randn(1, 3, 12)
    with torch.no_grad():
        model.head.weight.mul_(1.5)
        expected = model(states, commands)
    fast.refresh_head()
    assert (fast(states, commands) - expected).abs().max() < 1e-5


@pytest.mark.parametrize("backend", BACKENDS)
def test_fast_path_takes_longer_command_windows_and_strided_inputs(backend: str) -> None:
    # The controller passes commands for more steps than the history, and views of expanded tensors.
    model = _model("pos", 4, nodes=12, hidden=40, layers=1)
    fast = FastTimeSeries(model, backend=backend)
    states = torch.randn(1, 4, 12, 3).expand(3, -1, -1, -1)
    commands = torch.randn(3, 9, 12)
    with torch.no_grad():
        expected = model(states.contiguous(), commands[:, :4].contiguous())
    assert (fast(states, commands) - expected).abs().max() < 1e-5


def test_the_fast_path_runs_on_one_or_two_threads() -> None:
    with pytest.raises(ConfigError, match="1 or 2"):
        FastTimeSeries(_model("pos", 2), threads=3)


def test_native_kernel_can_be_switched_off(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("DLOSHAPE_NATIVE", "0")
    assert native.load.__wrapped__() is None
    with pytest.raises(ConfigError, match="C compiler"):
        monkeypatch.setattr(native, "load", native.load.__wrapped__)
        FastTimeSeries(_model("pos", 2), backend="native")
    assert isinstance(make_fast(_model("pos", 2)), EagerPredictor)  # without a kernel, the eager model


@pytest.mark.skipif(native.load() is None, reason="no C compiler")
def test_native_kernel_is_built_once_into_the_cache(monkeypatch: pytest.MonkeyPatch, tmp_path) -> None:  # type: ignore[no-untyped-def]
    monkeypatch.setenv("DLOSHAPE_CACHE", str(tmp_path))
    monkeypatch.setenv("DLOSHAPE_NATIVE", "build")  # past the prebuilt kernels, to the run-time build
    assert native.load.__wrapped__() is not None
    built = list(native.cache_dir().glob("fastlstm-*.so"))
    assert len(built) == 1
    stamp = built[0].stat().st_mtime_ns
    assert native.load.__wrapped__() is not None
    assert built[0].stat().st_mtime_ns == stamp  # reused, not rebuilt


def test_every_model_has_a_predictor_and_the_eager_one_reads_live_weights() -> None:
    from dloshape.models.fast import EagerPredictor, Predictor, make_fast

    chain = build_model(ModelSpec("chain-bilstm", "pos", 1, 24)).eval()
    predictor = make_fast(chain)
    assert isinstance(predictor, EagerPredictor) and isinstance(predictor, Predictor) and predictor.threads == 1
    states, commands = torch.randn(3, 1, 24, 3), torch.randn(3, 1, 12)
    with torch.no_grad():
        torch.testing.assert_close(predictor(states, commands), chain(states, commands))
        chain.head.bias.add_(1.0)  # weights changed (as online learning does): no refresh needed
        torch.testing.assert_close(predictor(states, commands), chain(states, commands))
    assert isinstance(make_fast(_model("pos", 2)), Predictor)


@pytest.mark.skipif(not __import__("dloshape.models.fast", fromlist=["bf16_supported"]).bf16_supported(),
                    reason="this CPU has no native bfloat16")
def test_the_bf16_path_predicts_what_fp32_does_within_bf16s_precision() -> None:
    from dloshape.models.fast import BF16Predictor, EagerPredictor, make_fast

    model = _model("pos", 5)
    bf16, exact = BF16Predictor(model), EagerPredictor(model)
    g = torch.Generator().manual_seed(3)
    states = model.state_mean + model.state_std * torch.randn(32, 5, 24, 3, generator=g)
    commands = torch.randn(32, 5, 12, generator=g) * 0.3
    delta = exact(states, commands) - states[:, -1]
    error = bf16(states, commands) - exact(states, commands)
    # bfloat16 keeps 8 bits of mantissa: the change of state is right to about 1 % of its spread, and
    # the state itself is not rounded at all (the residual add is float32).
    assert float(error.abs().max()) < 0.05 * float(delta.abs().max())
    assert bf16(states, commands).dtype == torch.float32
    with torch.no_grad():
        model.head.bias.add_(0.5)
    assert not torch.allclose(bf16(states, commands), exact(states, commands), atol=1e-3)
    bf16.refresh(head_only=True)  # online learning changed the head: the bf16 copy follows
    changed = exact(states, commands) - states[:, -1]
    assert float((bf16(states, commands) - exact(states, commands)).abs().max()) < 0.05 * float(changed.abs().max())
    with pytest.raises(ConfigError, match="precision must be one of"):
        make_fast(model, precision="fp16")


def _path_skip(name: str) -> str | None:
    """Why the kernel path ``name`` (fast.KERNEL_PATHS) cannot be tested here, or None."""
    from dloshape.models import fast

    if native.load() is None:
        return "no C compiler"
    isa = fast.KERNEL_PATHS[name][0]
    reason = native.unavailable(isa)
    if reason is None and name not in fast.kernel_paths():
        reason = "this CPU has AMX but Linux refused the tile state"
    return reason


def _paths(*names: str) -> list:  # type: ignore[type-arg]
    """The kernel paths as parameters, each skipped with the reason (a CPU-flag check) where it cannot run."""
    from dloshape.models import fast

    names = names or tuple(fast.KERNEL_PATHS)
    return [pytest.param(n, marks=pytest.mark.skipif(_path_skip(n) is not None, reason=f"{n}: {_path_skip(n)}"))
            for n in names]


def _forced(model: torch.nn.Module, path: str, threads: int = 1) -> FastTimeSeries:
    from dloshape.models import fast

    isa, precision = fast.KERNEL_PATHS[path]
    predictor = FastTimeSeries(model, threads=threads, precision=precision, isa=isa)
    assert fast.path_name(predictor) == path  # the path asked for is the one that runs
    return predictor


@pytest.mark.parametrize("path", _paths())
def test_every_kernel_path_builds_for_what_it_names(path: str) -> None:
    from dloshape.models import fast

    isa = fast.KERNEL_PATHS[path][0]
    assert native.kernel_isa(native.load(isa)) == isa


@pytest.mark.parametrize("path", _paths("amx", "avx512-bf16"))
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [1, 7, 32, 64])
def test_the_kernels_bf16_predicts_what_fp32_does_within_bf16s_precision(batch: int, threads: int,
                                                                         path: str) -> None:
    model = _model("pos", 5)
    amx, exact = _forced(model, path, threads), EagerPredictor(model)
    g = torch.Generator().manual_seed(batch)
    states = model.state_mean + model.state_std * torch.randn(batch, 5, 24, 3, generator=g)
    commands = torch.randn(batch, 5, 12, generator=g) * 0.3
    delta = exact(states, commands) - states[:, -1]
    error = amx(states, commands) - exact(states, commands)
    assert float(error.abs().max()) < 0.05 * float(delta.abs().max())
    assert float(error.abs().max()) > 1e-7  # it is bfloat16, not the fp32 kernel under another name
    # each sample is its own: the same window alone gives the same prediction (no cross-talk between
    # rows or from the padding of the tiles; alone it may take the few-row dot-product path, whose
    # float32 sums run in another order: differences of float32 rounding, far below bfloat16's)
    torch.testing.assert_close(amx(states[-1:], commands[-1:])[0], amx(states, commands)[-1], rtol=0, atol=2e-5)
    with torch.no_grad():
        model.head.bias.add_(0.5)
    amx.refresh(head_only=True)  # online learning changed the head: the packed bf16 copy follows
    changed = exact(states, commands) - states[:, -1]
    assert float((amx(states, commands) - exact(states, commands)).abs().max()) < 0.05 * float(changed.abs().max())


def test_auto_takes_the_kernels_bf16_on_avx512_bf16_without_amx(monkeypatch: pytest.MonkeyPatch) -> None:
    # the choice alone (the path itself is tested where the CPU runs it): a kernel built for
    # AVX512-BF16, as on an AMD Zen 4 or an AMX CPU with DLOSHAPE_AMX=0
    from dloshape.models import fast

    if native.load() is None:
        pytest.skip("no C compiler")
    monkeypatch.setattr(native, "kernel_isa", lambda lib=None: "avx512-bf16")
    monkeypatch.setattr(native, "bf16_available", lambda lib=None: True)
    assert fast.bf16_kernel() == "avx512-bf16"
    assert fast.resolve_precision(_model("pos", 5), "auto") == "bf16-checked"


def test_the_kernel_paths_follow_the_cpus_flags(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(native.platform, "machine", lambda: "x86_64")
    zen4 = {"avx2", "fma", "avx512f", "avx512_bf16"}
    monkeypatch.setattr(native, "_cpu_flags", lambda: zen4)
    assert native.cpu_isas() == ("avx512-bf16", "avx512", "avx2")
    assert native.default_isa() == "avx512-bf16"
    monkeypatch.setattr(native, "_cpu_flags", lambda: zen4 | {"amx_tile", "amx_bf16"})
    assert native.cpu_isas()[0] == native.default_isa() == "amx"
    monkeypatch.setenv("DLOSHAPE_AMX", "0")  # the AVX512-BF16 path forced on an AMX CPU
    assert native.default_isa() == "avx512-bf16"
    monkeypatch.setattr(native, "_cpu_flags", lambda: {"avx2", "fma"})
    assert native.cpu_isas() == ("avx2",)
    assert native.unavailable("avx512-bf16") == ("this CPU cannot run the avx512-bf16 kernel path: it lacks "
                                                 "avx512_bf16, avx512f (its paths: avx2)")
    monkeypatch.setenv("DLOSHAPE_ISA", "avx512")
    with pytest.raises(ConfigError, match="cannot run the avx512 kernel path: it lacks avx512f"):
        native.default_isa()
    monkeypatch.setenv("DLOSHAPE_ISA", "sse9")
    with pytest.raises(ConfigError, match="unknown kernel path 'sse9'"):
        native.default_isa()
    with pytest.raises(ConfigError, match="unknown kernel path"):
        native.load("sse9")


def test_the_avx512_bf16_path_compiles_where_the_compiler_targets_it(tmp_path) -> None:  # type: ignore[no-untyped-def]
    # Built, not run: a CPU without AVX512-BF16 cannot execute it (its tests above skip there).
    import shutil
    import subprocess
    from importlib import resources

    cc = native._compiler()
    if cc is None:
        pytest.skip("no C compiler")
    source = tmp_path / "fastlstm.c"
    source.write_bytes(resources.files("dloshape.models").joinpath("_fastlstm.c").read_bytes())
    flags = ["-O2", "-std=gnu11", "-mavx2", "-mfma", "-mavx512f", "-mavx512bw", "-mavx512vl", "-mavx512bf16",
             "-ffast-math", "-fPIC", "-c"]
    probe = subprocess.run([cc, *flags, "-x", "c", "-", "-o", str(tmp_path / "probe.o")], input="int x;",
                           capture_output=True, text=True)
    if probe.returncode != 0:
        pytest.skip(f"{cc} cannot target AVX512-BF16")
    built = subprocess.run([cc, *flags, "-Werror", "-Wall", str(source), "-o", str(tmp_path / "bf16.o")],
                           capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    if shutil.which("objdump"):
        code = subprocess.run(["objdump", "-d", str(tmp_path / "bf16.o")], capture_output=True, text=True).stdout
        assert "vdpbf16ps" in code and "tdpbf16ps" not in code  # the dot products, no tiles


def test_precision_picks_amx_then_onednn_then_refuses(monkeypatch: pytest.MonkeyPatch) -> None:
    from dloshape.models import fast, native

    model = _model("pos", 5)
    assert isinstance(fast.make_fast(model, precision="fp32"), FastTimeSeries)
    assert fast.make_fast(model, precision="fp32").precision == "fp32"
    if fast.bf16_kernel() in ("amx", "avx512-bf16"):  # the kernel's own bf16
        chosen = fast.make_fast(model, precision="bf16")
        assert isinstance(chosen, FastTimeSeries) and chosen.precision == "bf16"
        # auto is bf16-checked: the bf16 predictor, and the MPC adds the fp32 check
        assert fast.resolve_precision(model, "auto") == "bf16-checked"
        assert fast.make_fast(model, precision="auto").precision == "bf16"
        assert fast.make_fast(model, precision="bf16-checked").precision == "bf16"
    monkeypatch.setattr(native, "bf16_available", lambda lib=None: False)  # the kernel has no bf16 here
    if bf16_supported():
        assert fast.bf16_kernel() == "onednn"
        assert isinstance(fast.make_fast(model, precision="bf16"), fast.BF16Predictor)
        # auto does not take oneDNN's bf16: it measured slower than the fp32 kernel
        assert fast.resolve_precision(model, "auto") == "fp32"
        assert fast.make_fast(model, precision="auto").precision == "fp32"
    with pytest.raises(ConfigError, match="needs AVX512-BF16 or AMX-BF16"):
        FastTimeSeries(model, precision="bf16")
    monkeypatch.setattr(fast, "bf16_supported", lambda: False)  # no bfloat16 at all
    assert fast.bf16_kernel() == "none"
    assert fast.make_fast(model, precision="auto").precision == "fp32"
    with pytest.raises(ConfigError, match="no native bfloat16"):
        fast.make_fast(model, precision="bf16")


def test_bf16_keeps_the_mpcs_decisions(tiny_data) -> None:  # type: ignore[no-untyped-def]
    # Issue 13: for the same seed and states, bf16's command must cost (evaluated in fp32) within 1 %
    # of fp32's. Here 6 windows of a dataset; `dloshape bench mpc` reports the gap on its state too.
    from dloshape.control.mpc import MPC, ExactCheck
    from dloshape.data.store import load_episodes
    from dloshape.models import load_model
    from dloshape.models.fast import EagerPredictor, bf16_supported, make_fast
    from dloshape.pretrained import default_checkpoint

    if not bf16_supported():
        pytest.skip("this CPU has no native bfloat16")
    model = load_model(default_checkpoint())
    m = model.spec.history
    episodes = load_episodes(tiny_data, ("positions", "commands"))
    target = episodes[0]["positions"][-1]
    gaps = []
    for k in range(6):
        e = episodes[k % len(episodes)]
        t = 5 + 3 * k
        states, past = e["positions"][t - m + 1:t + 1], e["commands"][t - m + 1:t]
        chosen = [MPC(make_fast(model, precision=p), m, target, 0.47).step(states, past) for p in ("fp32", "bf16")]
        check = ExactCheck(make_fast(model, precision="fp32"))  # bf16-checked
        chosen.append(MPC(make_fast(model, precision="bf16"), m, target, 0.47, check=check).step(states, past))
        scorer = MPC(EagerPredictor(model), m, target, 0.47)
        s = torch.as_tensor(states, dtype=torch.float32)[None]
        u = torch.as_tensor(past, dtype=torch.float32)[None]
        costs = scorer.evaluate(s, u, np.stack(chosen))
        gaps.append((costs[1:] - costs[0]) / abs(costs[0]))
    assert np.max(gaps) < 0.01, gaps


@pytest.mark.skipif(not bf16_supported(), reason="no native bfloat16 on this CPU")
def test_the_decision_benchmark_scores_both_choices_with_the_fp32_model() -> None:
    from dloshape.bench import bench_decisions

    result = bench_decisions(states=4, episodes=2)
    assert result["states"] == 4
    for gap in (result["cost_gap_bf16"], result["cost_gap_fp32_other_seed"], result["cost_gap_bf16_checked"]):
        assert gap["min"] <= gap["median"] <= gap["p95"] <= gap["max"] and 0.0 <= gap["share_within_1pct"] <= 1.0
        # Scored by fp32 against fp32's own choice: better or worse, but not absurdly so on the bundled model.
        assert abs(gap["median"]) < 0.5
    assert 0.0 <= result["share_same_first_command"] <= 1.0
    assert result["exact_evaluations_per_step_bf16_checked"] >= 0
    for key, count in (("cost_error_bf16", 2 * 32 * 11), ("comparison_error_bf16", 2 * 32 * 10)):  # P 32, G 10
        calibration = result[key]
        assert 0 < calibration["p50"] <= calibration["p90"] <= calibration["p99"] <= calibration["max"] < 0.05
        assert calibration["states"] == 2 and calibration.get("candidates", calibration.get("comparisons")) == count
    assert 0 < result["span_error_bf16"]["max"] < 0.01  # of d_L


def test_decisions_of_the_same_predictor_and_seed_are_the_same() -> None:
    from dloshape.experiments.decisions import decision_gaps, decision_states, decisions, gap_summary
    from dloshape.models import load_model
    from dloshape.pretrained import default_checkpoint

    model = load_model(default_checkpoint())
    states = decision_states(model, 3, episodes=1)
    assert len(states) == 3 and states[0][0].shape == (model.spec.history, 24, 3)
    first, again = (decisions(model, EagerPredictor(model), states) for _ in range(2))
    np.testing.assert_array_equal(first["decisions"], again["decisions"])
    assert gap_summary(decision_gaps(first, again))["share_within_1pct"] == 1.0
    other = decisions(model, EagerPredictor(model), states, seed_offset=7)  # another DE seed: other samples
    assert not np.array_equal(other["decisions"], first["decisions"])


@pytest.mark.parametrize("path", _paths())
def test_the_fused_rollout_is_the_step_by_step_one(path: str) -> None:
    from dloshape.models.base import rollout

    model = _model("pos", 5)
    fast = _forced(model, path)
    precision = fast.precision
    g = torch.Generator().manual_seed(4)
    states = model.state_mean + model.state_std * torch.randn(32, 5, 24, 3, generator=g)
    commands = torch.randn(32, 5 - 1 + 6, 12, generator=g) * 0.3
    fused = fast.rollout(states, commands, 6)
    assert fused is not None and fused.shape == (32, 6, 24, 3)
    # rollout() takes the fused path; a plain callable around the same predictor goes step by step
    torch.testing.assert_close(rollout(fast, states, commands, 6), fused, rtol=0, atol=0)
    torch.testing.assert_close(rollout(lambda s, u: fast(s, u), states, commands, 6), fused, rtol=0, atol=0)
    with torch.no_grad():
        exact = rollout(model, states, commands, 6)
    assert float((fused - exact).abs().max()) < (1e-5 if precision == "fp32" else 0.05 * float(exact.abs().max()))
    big = states.repeat(3, 1, 1, 1)
    assert fast.rollout(big, commands.repeat(3, 1, 1), 6) is None  # beyond the kernel's batch: step by step
    with pytest.raises(ConfigError, match="needs 10 commands"):
        fast.rollout(states, commands[:, :8], 6)


@pytest.mark.parametrize("path", _paths())
@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [2, 7, 33])
def test_a_population_sharing_its_history_computes_the_shared_steps_once(path: str, threads: int,
                                                                         batch: int) -> None:
    model = _model("pos", 5)
    fast = _forced(model, path, threads)
    precision = fast.precision
    g = torch.Generator().manual_seed(5)
    states = (model.state_mean + model.state_std * torch.randn(1, 5, 24, 3, generator=g)).expand(batch, -1, -1, -1)
    past = (torch.randn(1, 4, 12, generator=g) * 0.3).expand(batch, -1, -1)
    commands = torch.cat([past, torch.randn(batch, 6, 12, generator=g) * 0.3], dim=1)
    assert fast.share_prefix  # the default
    shared = fast.rollout(states, commands, 6)
    assert torch.equal(shared, fast.rollout(states.contiguous(), commands, 6))  # found by value, not by stride
    # the MPC's NumPy entry: the same call, the history given once
    population = fast.rollout_population(states[0].numpy(), past[0].numpy(), commands[:, 4:].numpy(), 6)
    assert population is not None and population.dtype == np.float32
    assert torch.equal(torch.from_numpy(population), shared)
    fast.share_prefix = False
    separate = fast.rollout(states, commands, 6)
    assert shared is not None and separate is not None
    assert np.array_equal(fast.rollout_population(states[0].numpy(), past[0].numpy(), commands[:, 4:].numpy(), 6),
                          separate.numpy())
    with torch.no_grad():
        exact = model.rollout(states, commands, 6)
    scale = float(exact.abs().max())
    # the same arithmetic in another order: float rounding apart, and each row its own candidate's
    tol = 1e-5 if precision == "fp32" else 2e-3 * scale
    assert float((shared - separate).abs().max()) < tol
    assert float((shared - exact).abs().max()) < (1e-5 if precision == "fp32" else 0.05 * scale)
    # rows that differ in their history are not treated as shared
    fast.share_prefix = True
    varied = states.clone()
    varied[-1, 0] += 2 * model.state_std
    with torch.no_grad():
        last = model.rollout(varied[-1:], commands[-1:], 6)[0]
    got = fast.rollout(varied, commands, 6)
    assert got is not None
    assert float((got[-1] - last).abs().max()) < (1e-5 if precision == "fp32" else 0.05 * scale)
    if precision == "fp32":  # (bf16's rounding is as large as what the oldest frame changes here)
        assert float((got[-1] - shared[-1]).abs().max()) > 10 * tol


def test_a_population_rollout_checks_its_shapes_and_leaves_what_it_cannot_take() -> None:
    if native.load() is None:
        pytest.skip("no C compiler")
    model = _model("pos", 5)
    fast = FastTimeSeries(model)
    history, past = np.zeros((5, 24, 3), np.float32), np.zeros((4, 12), np.float32)
    with pytest.raises(ConfigError, match=r"history \(5, 24, 3\).*got \(5, 23, 3\)"):
        fast.rollout_population(history[:, :23], past, np.zeros((8, 6, 12), np.float32), 6)
    with pytest.raises(ConfigError, match="population rollout needs"):
        fast.rollout_population(history, past, np.zeros((8, 5, 12), np.float32), 6)  # 5 commands for 6 steps
    assert fast.rollout_population(history, past, np.zeros((65, 6, 12), np.float32), 6) is None  # beyond the kernel


@pytest.mark.parametrize("path", _paths("amx", "avx512-bf16"))
@pytest.mark.parametrize("batch", [18, 32, 64])
def test_a_shared_history_longer_than_the_tiles_stays_in_its_buffer(batch: int, path: str) -> None:
    # With a shared prefix the projections store the tiles' padding rows at a stride of M rows; with
    # a long history (M = 49) a row past the buffer would land in the kernel's inputs.
    model = _model("pos", 49, hidden=16)
    fast = _forced(model, path)
    g = torch.Generator().manual_seed(6)
    states = (model.state_mean + model.state_std * torch.randn(1, 49, 24, 3, generator=g)).expand(batch, -1, -1, -1)
    past = (torch.randn(1, 48, 12, generator=g) * 0.3).expand(batch, -1, -1)
    commands = torch.cat([past, torch.randn(batch, 3, 12, generator=g) * 0.3], dim=1)
    shared = fast.rollout(states, commands, 3)
    fast.share_prefix = False
    separate = fast.rollout(states, commands, 3)
    assert shared is not None and separate is not None
    change = float((separate - states[:, -1:]).abs().max())
    assert float((shared - separate).abs().max()) < 0.01 * change


@pytest.fixture(scope="module")
def emulated_bf16(tmp_path_factory: pytest.TempPathFactory):  # type: ignore[no-untyped-def]
    """The kernel's AVX512-BF16 path built on plain-C stand-ins for its intrinsics
    (``avx512bf16_emulation.h``): its logic runs on any CPU, not its instructions."""
    import ctypes
    import subprocess
    from importlib import resources
    from pathlib import Path

    cc = native._compiler()
    if cc is None:
        pytest.skip("no C compiler")
    out = tmp_path_factory.mktemp("emulated")
    source = out / "fastlstm.c"
    source.write_bytes(resources.files("dloshape.models").joinpath("_fastlstm.c").read_bytes())
    header = Path(__file__).with_name("avx512bf16_emulation.h")
    flags = [f for f in native.FLAGS if f != "-march=native"]  # no AVX-512 in the float32 part either
    built = subprocess.run([cc, *flags, f'-DDLO_EMULATE_BF16="{header}"', str(source), "-o", str(out / "emu.so"),
                            "-lm"], capture_output=True, text=True)
    assert built.returncode == 0, built.stderr
    lib = native.bind(ctypes.CDLL(str(out / "emu.so")))
    assert native.kernel_isa(lib) == "avx512-bf16" and native.bf16_available(lib)
    return lib


@pytest.fixture
def on_emulated_bf16(emulated_bf16, monkeypatch: pytest.MonkeyPatch):  # type: ignore[no-untyped-def]
    monkeypatch.setattr(native, "load", lambda isa=None: emulated_bf16)
    monkeypatch.setattr(native, "cpu_isas", lambda: ("avx512-bf16", "avx512", "avx2"))
    return emulated_bf16


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [1, 7, 32, 64])
def test_the_avx512_bf16_path_under_emulation_predicts_what_fp32_does(on_emulated_bf16, batch: int,  # type: ignore[no-untyped-def]
                                                                      threads: int) -> None:
    test_the_kernels_bf16_predicts_what_fp32_does_within_bf16s_precision(batch, threads, "avx512-bf16")


def test_the_avx512_bf16_path_under_emulation_rolls_out_as_step_by_step(on_emulated_bf16) -> None:  # type: ignore[no-untyped-def]
    test_the_fused_rollout_is_the_step_by_step_one("avx512-bf16")


@pytest.mark.parametrize("threads", [1, 2])
@pytest.mark.parametrize("batch", [2, 7, 33])
def test_the_avx512_bf16_path_under_emulation_shares_a_history(on_emulated_bf16, batch: int,  # type: ignore[no-untyped-def]
                                                               threads: int) -> None:
    test_a_population_sharing_its_history_computes_the_shared_steps_once("avx512-bf16", threads, batch)


@pytest.mark.parametrize("batch", [18, 64])
def test_the_avx512_bf16_path_under_emulation_keeps_a_long_history_in_its_buffer(on_emulated_bf16,  # type: ignore[no-untyped-def]
                                                                                 batch: int) -> None:
    test_a_shared_history_longer_than_the_tiles_stays_in_its_buffer(batch, "avx512-bf16")

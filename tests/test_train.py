from __future__ import annotations

import dataclasses
import itertools
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from dloshape import ConfigError, DataError, DloShapeError
from dloshape.cli import main
from dloshape.data.windows import WindowDataset
from dloshape.evaluate import evaluate, rollout_rmse_cm
from dloshape.models import ModelSpec, build_model, load_model
from dloshape.train import PRESETS, train

CFG = dataclasses.replace(PRESETS["quick"], epochs=2, batch_size=64, checkpoint_every=1, device="cpu")


@pytest.fixture(scope="module")
def trained(tiny_data: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("ckpt") / "ts.pt"
    train(tiny_data, ModelSpec("timeseries", "pos", 2, hidden=32, layers=1), CFG, out, progress=False)
    return out


def test_training_writes_checkpoint_and_metrics(trained: Path) -> None:
    rows = [json.loads(x) for x in trained.with_name(trained.name + ".metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2]
    assert all(np.isfinite(r["train_loss"]) and r["val_rmse_cm_h1"] > 0 for r in rows)
    assert all(0 < r["train_seconds"] <= r["seconds"] for r in rows)  # the pass over the training windows alone
    model = load_model(trained)
    info = model.checkpoint
    assert info is not None and info.path == str(trained)
    assert info.epoch == 2 and info.epochs == 2 and info.fps == 20.0 and model.spec.nodes == 24
    assert info.cable is not None and info.cable["name"] == "original" and info.train_config["lr"] == CFG.lr
    assert info.data["episodes"] > 0
    assert float(model.state_std.min()) > 0  # normalisation travels with the weights


def test_training_learns(tiny_data: Path, tmp_path: Path) -> None:
    spec = ModelSpec("timeseries", "pos", 2, hidden=32, layers=1)
    train(tiny_data, spec, dataclasses.replace(CFG, epochs=12), tmp_path / "a.pt", progress=False)
    rows = [json.loads(x) for x in (tmp_path / "a.pt.metrics.jsonl").read_text().splitlines()]
    losses = [r["train_loss"] for r in rows]
    assert all(b < a for a, b in itertools.pairwise(losses))
    assert losses[-1] < 0.8 * losses[0]


def test_resume_gives_the_same_weights(tiny_data: Path, trained: Path, tmp_path: Path) -> None:
    spec = ModelSpec("timeseries", "pos", 2, hidden=32, layers=1)
    out = tmp_path / "r.pt"
    train(tiny_data, spec, dataclasses.replace(CFG, epochs=1), out, progress=False)
    result = train(tiny_data, spec, CFG, out, progress=False)  # resumes at epoch 1
    assert result.resumed_from == 1 and result.epochs_run == 1
    a, b = load_model(out).state_dict(), load_model(trained).state_dict()
    for key in a:
        torch.testing.assert_close(a[key], b[key])


def test_checkpoint_from_another_run_is_refused(tiny_data: Path, trained: Path) -> None:
    with pytest.raises(DataError, match="another training run"):
        train(tiny_data, ModelSpec("timeseries", "pos-vel", 2, hidden=32, layers=1), CFG, trained, progress=False)


def test_wrong_data_for_a_checkpoint(trained: Path, tmp_path: Path) -> None:
    with pytest.raises(DataError, match="for 24 nodes, the data has 12"):
        load_model(trained, nodes=12)
    with pytest.raises(DataError, match="state type"):
        load_model(trained, state="pos-vel")
    bad = tmp_path / "bad.pt"
    bad.write_bytes(trained.read_bytes()[:1000])
    with pytest.raises(DataError, match="not a readable checkpoint"):
        load_model(bad)
    other = tmp_path / "other.pt"
    torch.save({"weights": {}}, other)
    with pytest.raises(DataError, match="not a dloshape checkpoint"):
        load_model(other)


def test_evaluate_keys_and_horizons(tiny_data: Path, trained: Path) -> None:
    from dloshape.models.flops import count_flops

    result = evaluate(tiny_data, trained, [1, 2, 5]).to_dict()
    assert set(result["rmse_cm"]) == {"1", "2", "5"}
    assert result["rmse_cm"]["5"] > result["rmse_cm"]["1"] > 0
    model = load_model(trained)
    assert result["params"] == sum(p.numel() for p in model.parameters())
    assert result["flops_per_sample"] == count_flops(model) and result["latency_ms"] > 0


def test_rollout_rmse_definition(tiny_data: Path) -> None:
    # A model that always predicts "no change": its h-step error is the recorded displacement.
    model = build_model(ModelSpec("timeseries", "pos", 1, 24, hidden=4, layers=1))
    with torch.no_grad():
        model.head.weight.zero_()
        model.head.bias.zero_()
    data = WindowDataset(tiny_data, 1, "pos", 3, "val")
    got = rollout_rmse_cm(model, data, [1, 3])
    for h in (1, 3):
        sq = []
        for i in range(len(data)):
            item = data[i]
            disp = item["targets"][h - 1] - item["states"][-1]
            sq.append(disp.pow(2).sum(-1).mean().item())
        assert got[h] == pytest.approx(100 * np.sqrt(np.mean(sq)), rel=1e-4)


def test_cli_evaluate_and_model_info(tiny_data: Path, trained: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["evaluate", "--data", str(tiny_data), "--checkpoint", str(trained), "--horizons", "1", "2",
                 "--json"]) == 0
    result = json.loads(capsys.readouterr().out)
    assert {"rmse_cm", "latency_ms", "params", "flops_per_sample"} <= set(result)
    assert main(["model-info", "--model", "timeseries", "--state", "pos", "--history", "1", "--nodes", "24",
                 "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["params"] == 847272 and info["flops_per_sample"] == 1684800


def test_cli_train_errors(tiny_data: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["train", "--data", str(tiny_data), "--model", "chain-bilstm", "--history", "5",
                 "--out", str(tmp_path / "x.pt")]) == 2
    assert "single-step" in capsys.readouterr().err
    assert main(["train", "--data", str(tmp_path / "nope.h5"), "--out", str(tmp_path / "x.pt")]) == 2
    assert "no such file" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["chain-bilstm", "in-bilstm", "transformer"])
def test_every_model_trains_through_the_same_loop(tiny_data: Path, tmp_path: Path, name: str) -> None:
    out = tmp_path / f"{name}.pt"
    spec = ModelSpec(name, "pos", 1, hidden=16, layers=1)
    train(tiny_data, spec, dataclasses.replace(CFG, epochs=1), out, progress=False)
    # The training loop's validation figure and evaluate's h = 1 rollout are one definition on one split.
    rows = [json.loads(x) for x in out.with_name(out.name + ".metrics.jsonl").read_text().splitlines()]
    assert len(rows) == 1
    assert evaluate(tiny_data, out, [1]).rmse_cm[1] == pytest.approx(rows[0]["val_rmse_cm_h1"], rel=1e-4)


@pytest.mark.parametrize("horizons", [[0, 5], [-1, 5], [], [2, 1001]])
def test_evaluate_refuses_horizons_that_would_index_from_the_end(horizons: list[int], tiny_data) -> None:  # type: ignore[no-untyped-def]
    # Issue 15: h = 0 returned the h = 5 value and h = -1 the h = 4 value (negative indexing), status 0.
    from dloshape import ConfigError
    from dloshape.evaluate import evaluate
    from dloshape.pretrained import default_checkpoint

    with pytest.raises(ConfigError, match="horizons"):
        evaluate(tiny_data, default_checkpoint(), horizons)


def test_an_interrupted_training_keeps_every_finished_epoch(tiny_data: Path, tmp_path: Path,
                                                             monkeypatch: pytest.MonkeyPatch) -> None:
    import dloshape.train as training

    spec = ModelSpec("timeseries", "pos", 2, hidden=16, layers=1)
    cfg = dataclasses.replace(CFG, epochs=4, checkpoint_every=10)  # no checkpoint before the end
    whole = tmp_path / "whole.pt"
    train(tiny_data, spec, cfg, whole, progress=False)
    real = training._evaluate_one_step
    calls = [0]

    def interrupted(*args, **kw):  # type: ignore[no-untyped-def]  # Ctrl-C during epoch 3's validation
        calls[0] += 1
        if calls[0] == 3:
            raise KeyboardInterrupt
        return real(*args, **kw)

    out = tmp_path / "cut.pt"
    monkeypatch.setattr(training, "_evaluate_one_step", interrupted)
    with pytest.raises(KeyboardInterrupt):
        train(tiny_data, spec, cfg, out, progress=False)
    info = load_model(out).checkpoint
    assert info is not None and info.epoch == 2  # epochs 1 and 2 finished and were kept
    monkeypatch.setattr(training, "_evaluate_one_step", real)
    result = train(tiny_data, spec, cfg, out, progress=False)
    assert result.resumed_from == 2 and result.epochs_run == 2
    rows = [json.loads(x) for x in out.with_name(out.name + ".metrics.jsonl").read_text().splitlines()]
    assert [r["epoch"] for r in rows] == [1, 2, 3, 4]
    a, b = torch.load(whole, weights_only=True)["weights"], torch.load(out, weights_only=True)["weights"]
    assert all(torch.equal(a[k], b[k]) for k in a)  # resumed: the same weights as an uninterrupted run


def test_fine_tuning_starts_from_a_checkpoint_and_can_freeze_its_lstm(tiny_data: Path, trained: Path,
                                                                        tmp_path: Path) -> None:
    spec = ModelSpec("timeseries", "pos", 2)  # sizes left out: the checkpoint's are taken
    start = load_model(trained)
    frozen = tmp_path / "frozen.pt"
    train(tiny_data, spec, dataclasses.replace(CFG, epochs=1, init=str(trained), freeze="lstm"), frozen,
          progress=False)
    tuned = load_model(frozen)
    assert tuned.spec == start.spec
    for name, value in start.state_dict().items():
        if name.startswith("lstm."):
            assert torch.equal(tuned.state_dict()[name], value), name  # frozen
        if name in ("state_mean", "state_std", "delta_std"):
            assert torch.equal(tuned.state_dict()[name], value)  # the checkpoint's normalisation, kept
    assert not torch.equal(tuned.head.weight, start.head.weight)  # the head learnt
    free = tmp_path / "free.pt"
    train(tiny_data, spec, dataclasses.replace(CFG, epochs=1, init=str(trained), renormalize=True), free,
          progress=False)
    everything = load_model(free)
    assert not torch.equal(everything.lstm.weight_ih_l0, start.lstm.weight_ih_l0)
    with pytest.raises(DataError, match="its history is 2, this training's is 5"):
        train(tiny_data, ModelSpec("timeseries", "pos", 5), dataclasses.replace(CFG, init=str(trained)),
              tmp_path / "x.pt", progress=False)
    with pytest.raises(DataError, match="its hidden is 32, not 64"):
        train(tiny_data, ModelSpec("timeseries", "pos", 2, hidden=64), dataclasses.replace(CFG, init=str(trained)),
              tmp_path / "y.pt", progress=False)
    from dloshape import ConfigError

    with pytest.raises(ConfigError, match="apply to a model started from --init"):
        dataclasses.replace(CFG, freeze="lstm")


def test_bf16_training_keeps_fp32_weights_and_learns_as_fp32_does(tiny_data: Path, tmp_path: Path) -> None:
    from dloshape import ConfigError
    from dloshape.models.fast import bf16_supported

    spec = ModelSpec("timeseries", "pos", 2, hidden=32, layers=1)
    if not bf16_supported():  # refused in one line before any work, not a oneDNN error at the first batch
        with pytest.raises(ConfigError, match="precision bf16 needs a CPU with native bfloat16"):
            train(tiny_data, spec, dataclasses.replace(CFG, epochs=1, precision="bf16"), tmp_path / "b.pt",
                  progress=False)
        assert not (tmp_path / "b.pt").exists()
        pytest.skip("no native bfloat16 on this CPU: bf16 training is refused (checked above)")
    rows = {}
    for precision in ("fp32", "bf16"):
        out = tmp_path / f"{precision}.pt"
        train(tiny_data, spec, dataclasses.replace(CFG, epochs=3, precision=precision), out, progress=False)
        rows[precision] = [json.loads(x) for x in out.with_name(out.name + ".metrics.jsonl").read_text().splitlines()]
        assert all(v.dtype == torch.float32 for v in torch.load(out, weights_only=True)["weights"].values())
    fp32, bf16 = rows["fp32"][-1]["val_rmse_cm_h1"], rows["bf16"][-1]["val_rmse_cm_h1"]
    assert rows["bf16"][-1]["train_loss"] < rows["bf16"][0]["train_loss"]  # it learns
    assert abs(bf16 - fp32) < 0.1 * fp32  # and ends where fp32 does, within bf16's rounding


@pytest.mark.usefixtures("ctrl_c")
def test_a_second_ctrl_c_does_not_cancel_the_save_of_the_first(tiny_data: Path, tmp_path: Path,
                                                                monkeypatch: pytest.MonkeyPatch) -> None:
    """Issue 29: two SIGINTs 20 ms apart left no checkpoint, though epoch 1's metrics row was written."""
    import os
    import signal
    import time

    import dloshape.train as training

    spec = ModelSpec("timeseries", "pos", 2, hidden=16, layers=1)
    cfg = dataclasses.replace(CFG, epochs=4, checkpoint_every=10)  # epoch 1 lives in memory until a Ctrl-C
    real_eval, real_save = training._evaluate_one_step, training.save_checkpoint
    calls = [0]

    def first_ctrl_c(*args, **kw):  # type: ignore[no-untyped-def]  # during epoch 2's validation
        calls[0] += 1
        if calls[0] == 2:
            raise KeyboardInterrupt
        return real_eval(*args, **kw)

    def second_ctrl_c(*args, **kw):  # type: ignore[no-untyped-def]  # while the first one's save runs
        os.kill(os.getpid(), signal.SIGINT)
        time.sleep(0.05)  # the handler runs here
        real_save(*args, **kw)

    monkeypatch.setattr(training, "_evaluate_one_step", first_ctrl_c)
    monkeypatch.setattr(training, "save_checkpoint", second_ctrl_c)
    out = tmp_path / "twice.pt"
    with pytest.raises(KeyboardInterrupt):
        train(tiny_data, spec, cfg, out, progress=False)
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored
    info = load_model(out).checkpoint
    assert info is not None and info.epoch == 1


def test_resume_on_another_dataset_at_the_same_path_is_refused(tiny_data: Path, tmp_path: Path) -> None:
    """Issue 29: re-collected at the same path for another cable, the data was trained on without a word."""
    import shutil

    from dloshape.data.collect import CollectConfig, collect
    from dloshape.sim import CABLES

    data = tmp_path / "D.h5"
    shutil.copy(tiny_data, data)
    spec = ModelSpec("timeseries", "pos", 2, hidden=16, layers=1)
    out = tmp_path / "M.pt"
    train(data, spec, dataclasses.replace(CFG, epochs=1), out, progress=False)
    before = out.read_bytes()
    collect(CollectConfig(cable=CABLES["heavier"], episodes=8, duration=2.0, seed=1), data, workers=1,
            progress=False, overwrite=True)  # same path, episodes and seed; another cable
    with pytest.raises(DataError, match=r"M.pt: was trained on another dataset than .*D.h5 \(content differs; "
                                        r"cable heavier, was original\)"):
        train(data, spec, CFG, out, progress=False)
    assert out.read_bytes() == before


def test_resume_with_fewer_epochs_than_done_is_refused(tiny_data: Path, trained: Path) -> None:
    """Issue 29: --epochs 3 on a 6-epoch checkpoint printed "-3 epochs in 0.0 s" and exited 0."""
    spec = ModelSpec("timeseries", "pos", 2, hidden=32, layers=1)
    with pytest.raises(DloShapeError, match="already trained for 2 epochs, more than --epochs 1; give --epochs 2"):
        train(tiny_data, spec, dataclasses.replace(CFG, epochs=1), trained, progress=False)


def test_evaluate_json_is_valid_when_a_rollout_blows_up(tiny_data: Path, trained: Path, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    """Issue 29: --json printed a bare NaN (or Infinity), which is not JSON; a score that overflows is null."""
    from dloshape.models.checkpoint import save_checkpoint

    model = load_model(trained)
    with torch.no_grad():
        for p in model.head.parameters():
            p.fill_(1e30)  # finite weights whose predictions overflow
    huge = tmp_path / "huge.pt"
    save_checkpoint(huge, model, fps=20.0)

    def no_constants(name: str) -> None:
        raise AssertionError(f"not JSON: {name}")

    assert main(["evaluate", "--data", str(tiny_data), "--checkpoint", str(huge), "--horizons", "1", "--json"]) == 0
    result = json.loads(capsys.readouterr().out, parse_constant=no_constants)
    assert result["rmse_cm"] == {"1": None}


def test_rollout_loss_at_h1_is_the_one_step_loss(tiny_data: Path) -> None:
    from dloshape.models.base import Normalization
    from dloshape.train import one_step_loss, rollout_loss

    data = WindowDataset(tiny_data, 2, "pos", 3, "train")
    model = build_model(ModelSpec("timeseries", "pos", 2, 24, hidden=16, layers=1))
    model.set_normalization(Normalization.fit(data.states.numpy(), data.commands.numpy()))
    batch = next(iter(data.batches(32, shuffle=False)))
    s, u, y = batch["states"], batch["commands"], batch["targets"]
    torch.testing.assert_close(rollout_loss(model, s, u, y, 1), one_step_loss(model, s, u, y), rtol=1e-5, atol=1e-6)
    # At H = 3 the loss sees steps 2 and 3, through the model's own predictions: it differs.
    assert not torch.allclose(rollout_loss(model, s, u, y, 3), one_step_loss(model, s, u, y))


def test_rollout_loss_gradients_flow_through_the_fed_back_predictions(tiny_data: Path) -> None:
    from dloshape.models.base import Normalization
    from dloshape.train import rollout_loss

    data = WindowDataset(tiny_data, 1, "pos", 4, "train")
    model = build_model(ModelSpec("timeseries", "pos", 1, 24, hidden=16, layers=1))
    model.set_normalization(Normalization.fit(data.states.numpy(), data.commands.numpy()))
    batch = next(iter(data.batches(16, shuffle=False)))
    s, u, y = batch["states"], batch["commands"], batch["targets"]
    # Only the last step's error: with m = 1, its gradient with respect to the head reaches it only
    # through the three predictions fed back before it, so it differs from a loss on detached inputs.
    pred = model.rollout(s, u, 4)
    grad_fed = torch.autograd.grad((pred[:, -1] - y[:, 3]).pow(2).mean(), model.head.weight)[0]
    with torch.no_grad():
        fed = model.rollout(s, u, 3)[:, -1:]
    grad_cut = torch.autograd.grad((model(fed, u[:, 3:4]) - y[:, 3]).pow(2).mean(), model.head.weight)[0]
    assert grad_fed.abs().sum() > 0 and not torch.allclose(grad_fed, grad_cut)
    loss = rollout_loss(model, s, u, y, 4)
    loss.backward()
    assert all(p.grad is not None and torch.isfinite(p.grad).all() for p in model.parameters() if p.requires_grad)


def test_rollout_training_is_recorded_and_learns(tiny_data: Path, tmp_path: Path) -> None:
    spec = ModelSpec("timeseries", "pos", 2, hidden=32, layers=1)
    out = tmp_path / "ro.pt"
    result = train(tiny_data, spec, dataclasses.replace(CFG, epochs=4, rollout_loss=3), out, progress=False)
    info = load_model(out).checkpoint
    assert info is not None and info.train_config["rollout_loss"] == 3 and result.epochs_run == 4
    rows = [json.loads(x) for x in (tmp_path / "ro.pt.metrics.jsonl").read_text().splitlines()]
    assert rows[-1]["train_loss"] < rows[0]["train_loss"]
    # The same run with another rollout length is another training run, not a resume.
    with pytest.raises(DataError, match="another training run"):
        train(tiny_data, spec, dataclasses.replace(CFG, epochs=5, rollout_loss=2), out, progress=False)


def test_early_stopping_stops_and_a_rerun_does_not_train_on(tiny_data: Path, tmp_path: Path) -> None:
    from dloshape.train import TrainConfig, _Stopper

    stopper = _Stopper(2, 0.01, [])
    assert [stopper.update(v) for v in (1.0, 0.9, 0.895, 0.95, 0.5, 0.6, 0.6)] == [False, False, False, True,
                                                                                   False, False, True]
    spec = ModelSpec("timeseries", "pos", 2, hidden=8, layers=1)
    # min_delta 0.99: no epoch after the first can count as an improvement, so it stops at epoch 1 + patience.
    cfg = dataclasses.replace(CFG, epochs=10, patience=2, min_delta=0.99)
    out = tmp_path / "es.pt"
    result = train(tiny_data, spec, cfg, out, progress=False)
    assert result.stopped_early and result.epochs_run == 3 and load_model(out).checkpoint.epoch == 3  # type: ignore[union-attr]
    again = train(tiny_data, spec, cfg, out, progress=False)
    assert again.epochs_run == 0 and again.stopped_early
    with pytest.raises(ConfigError, match="patience"):
        TrainConfig(patience=0)


def test_a_resumed_training_keeps_one_metrics_row_per_epoch(tmp_path: Path) -> None:
    from dloshape.train import _keep_rows_up_to

    path = tmp_path / "m.pt.metrics.jsonl"
    rows = [json.dumps({"epoch": e, "val_loss": 1.0 / e}) for e in range(1, 6)]
    path.write_text("\n".join(rows) + '\n{"epoch": 6, "val_lo')  # epoch 6 torn by an interruption
    _keep_rows_up_to(path, 3)  # the last checkpoint holds epoch 3: epochs 4 to 6 run again
    assert [json.loads(line)["epoch"] for line in path.read_text().splitlines()] == [1, 2, 3]

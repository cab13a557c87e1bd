"""The reach-and-hold study's table, figure and target sets."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from dloshape.errors import ConfigError
from dloshape.experiments.hold_study import (
    CANDIDATES,
    StudyTrial,
    _labels,
    latest_rows,
    model_name,
    plot_errors,
    row_label,
    study_markdown,
)


def _row(candidate: str, target: int, success: bool, cable: str = "original", kind: str = "peer") -> dict:
    errors = [0.2, 0.05, 0.01, 0.01] if success else [0.2, 0.1, 0.05, 0.04]
    return {"candidate": candidate, "cable": cable, "targets": kind, "target": target, "trial": 0,
            "success": success, "time_s": 0.15 if success else 30.0, "final_error_m": errors[-1],
            "mpc_step_ms_mean": 10.0, "errors": errors}


def test_the_study_table_counts_each_candidate_on_each_target_set(tmp_path: Path) -> None:
    rows = [_row("paper", 0, True), _row("paper", 1, False), _row("oracle", 0, True), _row("oracle", 1, True),
            _row("oracle", 0, False, kind="rigid"), _row("oracle", 0, True, cable="shorter")]
    md = study_markdown(rows, list(CANDIDATES))
    lines = md.splitlines()
    assert "| original | peer | paper | 1/2 [" in md and "| original | peer | oracle | 2/2 [" in md
    assert "| original | rigid | oracle | 0/1 [0, " in md and "| shorter | peer | oracle | 1/1 [" in md
    assert lines.index(next(x for x in lines if "| shorter |" in x)) > lines.index(
        next(x for x in lines if "| original | rigid |" in x))  # the original cable first
    assert "move-stop+settle |" not in md  # no rows: no line
    assert all(line.endswith("| none |") for line in lines[2:])  # failures other than a timeout: none here
    over = dict(_row("paper", 2, False), failure="overextended")
    assert "| 1 overextended |" in study_markdown([over], list(CANDIDATES))
    picture = plot_errors(rows, list(CANDIDATES), tmp_path / "e.png")
    assert picture is not None and picture.stat().st_size > 1000


def test_rigid_targets_are_the_home_shape_moved_rigidly() -> None:
    """Gravity does not change under a shift and a yaw of the gripper pair: the settled shape is the
    home shape moved the same way (up to hysteresis), far from home, and reproducible."""
    from dloshape.experiments.targets import rigid_target
    from dloshape.sim import CABLES, DualArmCableEnv

    cable = CABLES["original"]
    home = DualArmCableEnv(cable).reset().positions
    target = rigid_target(cable, 0)
    assert np.array_equal(target.positions, rigid_target(cable, 0).positions)
    assert np.sqrt(((target.positions - home) ** 2).sum(-1).mean()) > 0.05
    # the best rigid fit (Kabsch) of home onto the target leaves millimetres, not centimetres
    a, b = home - home.mean(0), target.positions - target.positions.mean(0)
    u, _s, vt = np.linalg.svd(a.T @ b)
    d = np.sign(np.linalg.det(u @ vt))
    rot = u @ np.diag([1.0, 1.0, d]) @ vt
    residual = np.sqrt((((a @ rot) - b) ** 2).sum(-1).mean())
    assert residual < 0.01, residual


def test_another_model_gets_its_own_rows_and_keys(tmp_path: Path) -> None:
    from dloshape.pretrained import default_checkpoint

    ckpt = tmp_path / "rollout8.pt"
    ckpt.write_bytes(b"x")
    assert model_name(None) == (str(default_checkpoint()), "bundled")
    assert model_name(ckpt) == (str(ckpt), "rollout8") and model_name(ckpt, "r8")[1] == "r8"
    with pytest.raises(ConfigError, match="needs --checkpoint"):
        model_name(None, "r8")
    with pytest.raises(ConfigError, match="not found"):
        model_name(tmp_path / "missing.pt")
    with pytest.raises(ConfigError, match="bundled model's"):
        model_name(ckpt, "bundled")
    config = CANDIDATES["paper"]
    bundled = StudyTrial("paper", "original", "peer", 3, 0, str(default_checkpoint()))
    other = StudyTrial("paper", "original", "peer", 3, 0, str(ckpt), "r8")
    assert "|m:" not in bundled.key(config)  # the journal's old keys stay valid
    assert other.key(config) == bundled.key(config) + "|m:r8"
    rows = [_row("paper", 0, True), dict(_row("paper", 0, False), model="r8"), dict(_row("oracle", 0, True))]
    assert [row_label(r) for r in rows] == ["paper", "paper @ r8", "oracle"]
    assert _labels(rows) == ["paper", "paper @ r8", "oracle"]
    md = study_markdown(rows, _labels(rows))
    assert "| original | peer | paper | 1/1 [" in md and "| original | peer | paper @ r8 | 0/1 [" in md


def test_a_trial_run_again_counts_once_as_its_latest_run() -> None:
    old, new = _row("oracle", 3, False), _row("oracle", 3, True)
    other = dict(_row("oracle", 3, False), model="r8")
    assert latest_rows([old, other, new]) == [new, other]

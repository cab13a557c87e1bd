"""The paper's Tables I to IV as data: what each reproduction runs (models, cables, methods, sizes)
and the paper's own numbers, beside which ours are printed."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any, NamedTuple, TypeVar

from dloshape.control.loop import TrialConfig
from dloshape.control.mpc import PAPER_MPC
from dloshape.control.online import OnlineConfig
from dloshape.errors import ConfigError
from dloshape.sim.cable import CABLES, CableSpec

T = TypeVar("T")

__all__ = [
    "MISMATCH_CABLES",
    "PAPER_MPC",
    "PAPER_TABLE1",
    "PAPER_TABLE2",
    "PAPER_TABLE3",
    "PAPER_TABLE4",
    "TABLE1_BASELINES",
    "TABLE1_PRESETS",
    "TABLE2_PRESETS",
    "TABLE3_PRESETS",
    "TABLE4_PRESETS",
    "PaperModel",
    "PaperTrials",
    "Row",
    "Table1Preset",
    "Table2Preset",
    "Table3Preset",
    "cable_named",
    "paper_protocol",
    "pick",
    "with_stiffness",
]


@dataclass(frozen=True)
class Row:
    """One model of Table I; ``seed``: its initial weights and shuffling (a row per seed gives the spread)."""

    model: str
    state: str
    history: int
    seed: int = 0

    @property
    def name(self) -> str:
        base = f"{self.model}_{self.state}_m{self.history}"
        return base if self.seed == 0 else f"{base}_s{self.seed}"

    @property
    def key(self) -> tuple[str, str, int]:
        """(model, state, m): the paper's row, which the seeds of one model share."""
        return self.model, self.state, self.history


class PaperModel(NamedTuple):
    """A row of the paper's Table I."""

    rmse_h1: float  # cm, rollout horizon h = 1
    rmse_h2: float
    rmse_h5: float
    rmse_h10: float
    latency_ms: float  # inference, batch 1, the paper's RTX 3070
    params_m: float  # millions of parameters
    flops_m: float  # millions of FLOPs per sample


class PaperTrials(NamedTuple):
    """A row of the paper's Table III or IV."""

    achieved_targets: int  # of 10 (Table III) or 5 (Table IV)
    successes: int  # of 30 or 15 trials
    error_m: float  # mean final error of successful trials
    time_s: float  # mean time of successful trials


# Paper Table I: (model, state, m) -> its row.
_PAPER_TABLE1 = {
    ("timeseries", "pos-vel", 1): (0.71, 2.03, 5.79, 11.3, 0.22, 0.96, 1.91),
    ("timeseries", "pos-vel", 2): (0.52, 0.86, 2.14, 4.95, 0.26, 1.00, 3.81),
    ("timeseries", "pos-vel", 3): (0.36, 0.58, 1.62, 3.85, 0.29, 1.04, 5.72),
    ("timeseries", "pos-vel", 4): (0.36, 0.55, 1.50, 3.63, 0.32, 1.08, 7.62),
    ("timeseries", "pos-vel", 5): (0.37, 0.52, 1.32, 3.19, 0.36, 1.13, 9.53),
    ("timeseries", "pos-vel", 6): (0.32, 0.45, 1.20, 3.18, 0.38, 1.17, 11.4),
    ("timeseries", "pos-vel", 7): (0.34, 0.49, 1.27, 3.15, 0.40, 1.21, 13.3),
    ("timeseries", "pos", 1): (0.77, 1.46, 3.15, 5.28, 0.21, 0.85, 1.7),
    ("timeseries", "pos", 2): (0.51, 1.04, 2.73, 6.47, 0.25, 0.87, 3.4),
    ("timeseries", "pos", 3): (0.39, 0.77, 2.23, 5.69, 0.29, 0.89, 5.1),
    ("timeseries", "pos", 4): (0.31, 0.65, 1.97, 4.69, 0.32, 0.91, 6.8),
    ("timeseries", "pos", 5): (0.27, 0.55, 1.72, 4.54, 0.34, 0.93, 8.5),
    ("timeseries", "pos", 6): (0.25, 0.50, 1.56, 4.08, 0.37, 0.96, 10.1),
    ("timeseries", "pos", 7): (0.23, 0.48, 1.61, 4.49, 0.40, 0.98, 11.8),
    ("chain-bilstm", "pos-vel", 1): (0.72, 1.90, 4.68, 7.92, 0.88, 1.78, 37.8),
    ("chain-bilstm", "pos", 1): (0.80, 1.46, 3.41, 5.94, 0.85, 1.26, 36.6),
    ("in-bilstm", "pos-vel", 1): (0.81, 2.06, 6.00, 15.4, 0.65, 1.16, 58.8),
    ("in-bilstm", "pos", 1): (1.63, 3.17, 7.94, 15.7, 0.64, 1.16, 58.6),
    ("transformer", "pos-vel", 1): (0.71, 1.20, 5.92, 12.4, 0.92, 2.39, 38.9),
    ("transformer", "pos", 1): (0.78, 1.61, 3.81, 6.89, 0.91, 2.38, 38.9),
}
PAPER_TABLE1: dict[tuple[str, str, int], PaperModel] = {k: PaperModel(*v) for k, v in _PAPER_TABLE1.items()}
# Paper Table II: n -> RMSE cm (time-series model, Type 2, m = 5).
PAPER_TABLE2 = {4: 0.789, 6: 0.708, 8: 0.593, 12: 0.597, 24: 0.570}

_ALL_ROWS = tuple(Row(*key) for key in PAPER_TABLE1)


# The baselines of Table I, as (name, history m; None: its own least): persistence, constant velocity,
# and the ridge model at the Type 2 rows' m (dloshape.models.baselines). Fitted on the training
# episodes and scored on the validation episodes of the same file, as the models are.
TABLE1_BASELINES: tuple[tuple[str, int | None], ...] = (
    ("persistence", None), ("constant-velocity", None), ("ridge", 1), ("ridge", 3), ("ridge", 5), ("ridge", 7))


@dataclass(frozen=True)
class Table1Preset:
    """How to reproduce Table I: data size, which rows, and training epochs per model family.

    ``patience``: the early-stopping rule of every row (``TrainConfig.patience``: stop once the
    validation RMSE at h = 1 has not improved by 1 % on its best for that many epochs in a row; the
    epochs are then a cap); ``None``: every row runs its epochs. ``baselines``: the baseline rows.
    """

    episodes: int
    rows: tuple[Row, ...]
    epochs_timeseries: int
    epochs_chain: int
    training: str  # the train preset ("quick" or "paper") the epochs override
    horizons: tuple[int, ...] = (1, 2, 5, 10)
    patience: int | None = None
    baselines: tuple[tuple[str, int | None], ...] = TABLE1_BASELINES


@dataclass(frozen=True)
class Table2Preset:
    episodes: int
    nodes: tuple[int, ...]
    epochs: int
    training: str
    history: int = 5
    state: str = "pos"


_QUICK_ROWS = tuple(r for r in _ALL_ROWS if r.model != "timeseries" or r.history in (1, 3, 5, 7))
_STANDARD_ROWS = tuple(Row("timeseries", "pos", m, seed) for m in (1, 3, 5, 7) for seed in (0, 1, 2))

TABLE1_PRESETS = {
    # Fits a 2-core CPU in about half an hour: 100 episodes, 8 rows of the time-series model,
    # the 6 baseline rows, few epochs at a higher learning rate.
    "quick": Table1Preset(episodes=100, rows=_QUICK_ROWS, epochs_timeseries=8, epochs_chain=3, training="quick"),
    # The paper's protocol: 1000 episodes, every row, 1000 epochs (about a week on a 2-core CPU).
    "paper": Table1Preset(episodes=1000, rows=_ALL_ROWS, epochs_timeseries=1000, epochs_chain=1000,
                          training="paper"),
    # Issue 30: the paper's data size, the Type 2 rows at m = 1, 3, 5, 7 with 3 seeds each, every row
    # under one stopping rule (patience 3 epochs at 1 %, at most 30 epochs of the bundled model's
    # schedule, Adam 1e-3, batch 256), beside the baselines. Estimated, not yet measured: at most
    # 12 x 30 epochs x about 35 s (an epoch of 1000 episodes on 2 Xeon cores, the model card's) plus
    # 6 min of collection, 3.6 h on 2 cores.
    "standard": Table1Preset(episodes=1000, rows=_STANDARD_ROWS, epochs_timeseries=30, epochs_chain=30,
                             training="quick", patience=3),
}
TABLE2_PRESETS = {
    "quick": Table2Preset(episodes=60, nodes=(4, 6, 8, 12, 24), epochs=8, training="quick"),
    "paper": Table2Preset(episodes=1000, nodes=(4, 6, 8, 12, 24), epochs=1000, training="paper"),
}


# Paper Table III: (cable preset, method) -> (achieved targets of 10, successes of 30, error m, time s).
_PAPER_TABLE3 = {
    ("original", "mpc"): (9, 25, 0.03812, 11.47),
    ("original", "mpc+ol"): (8, 21, 0.03843, 13.14),
    ("original", "mpc+ol+i"): (8, 21, 0.03831, 12.11),
    ("heavier", "mpc"): (9, 24, 0.03804, 14.84),
    ("heavier", "mpc+ol"): (9, 27, 0.03798, 12.14),
    ("heavier", "mpc+ol+i"): (9, 26, 0.03892, 13.08),
    ("longer", "mpc"): (8, 18, 0.03852, 26.38),
    ("longer", "mpc+ol"): (9, 21, 0.03843, 23.79),
    ("longer", "mpc+ol+i"): (9, 21, 0.03839, 28.47),
    ("more_nodes", "mpc+i"): (7, 19, 0.03842, 17.90),
    ("more_nodes", "mpc+ol+i"): (8, 21, 0.03847, 16.72),
    ("shorter", "mpc"): (5, 7, 0.03776, 9.64),
    ("shorter", "mpc+ol"): (7, 15, 0.03870, 19.51),
    ("shorter", "mpc+ol+i"): (7, 14, 0.03851, 15.23),
    ("less_nodes", "mpc+i"): (6, 8, 0.03771, 44.89),
    ("less_nodes", "mpc+ol+i"): (8, 19, 0.03825, 31.02),
}
PAPER_TABLE3: dict[tuple[str, str], PaperTrials] = {k: PaperTrials(*v) for k, v in _PAPER_TABLE3.items()}


@dataclass(frozen=True)
class Table3Preset:
    """How to reproduce Table III: which rows, how many targets and trials, where the targets and
    starts come from, and ``protocol``: every setting of a trial (its method is the row's)."""

    rows: tuple[tuple[str, str], ...]
    targets: int
    trials: int
    protocol: TrialConfig
    target_motion: tuple[float, float] = (2.0, 5.0)  # seconds of random motion that make a target
    min_distance: float = 0.0  # targets at least this RMS (m) from the nominal start; others are skipped
    targets_from: str = "generator"  # "generator": make_target; "dataset": settled held-out dataset frames
    target_min_time: float = 2.0  # dataset targets: settled frames at least this far (s) into their episode
    home_start: bool = False  # every trial from the nominal home configuration (trials differ by DE seed)


def paper_protocol(time_limit: float, tolerance: float = 0.04, *, horizon: int = 5, online_lr: float | None = None,
                   precision: str = "fp32", **options: Any) -> TrialConfig:
    """A trial protocol with the paper's controller (``PAPER_MPC``, H = ``horizon``, no stop-and-settle
    rule: Table III's and IV's presets keep it, whatever the default controller is), online learning
    at ``online_lr`` (``None``: the paper's 5e-7), the MPC's model in ``precision``; ``options``: the
    other :class:`~dloshape.control.loop.TrialConfig` fields (hold, latency, noise, ...)."""
    online = OnlineConfig() if online_lr is None else OnlineConfig(lr=online_lr)
    return TrialConfig(time_limit=time_limit, tolerance=tolerance, mpc=dataclasses.replace(PAPER_MPC, horizon=horizon),
                       online=online, precision=precision, settle=None, **options)


def _mismatch(name: str, **scale: float) -> CableSpec:
    """The original cable with some fields scaled: the model (trained on ``original``) meets another cable."""
    base = CABLES["original"]
    fields = {k: getattr(base, k) * v for k, v in scale.items()}
    if "bend_stiffness" in fields:
        base = with_stiffness(base, fields.pop("bend_stiffness"))
    return dataclasses.replace(base, name=name, source="mismatch", **fields)


def with_stiffness(spec: CableSpec, bend_stiffness: float) -> CableSpec:
    """``spec`` with the bending stiffness E*I = ``bend_stiffness`` (N*m^2) and its damping rescaled to
    match: the damping is Kelvin-Voigt, so the retardation time ``bend_damping / bend_stiffness`` is kept."""
    return dataclasses.replace(spec, bend_stiffness=bend_stiffness,
                               bend_damping=spec.bend_damping * bend_stiffness / spec.bend_stiffness)


# Cable mismatch beyond the paper's rows: E*I x0.3 and x3, mass x3, length x0.6 and x1.4 (issue 12).
MISMATCH_CABLES: dict[str, CableSpec] = {spec.name: spec for spec in (
    _mismatch("original_ei_x0.3", bend_stiffness=0.3), _mismatch("original_ei_x3", bend_stiffness=3.0),
    _mismatch("original_mass_x3", mass=3.0), _mismatch("original_length_x0.6", length=0.6),
    _mismatch("original_length_x1.4", length=1.4))}


def cable_named(name: str) -> CableSpec:
    """A cable preset (``dloshape cables``) or one of the benchmark's mismatch cables, by name."""
    if name in CABLES:
        return CABLES[name]
    if name in MISMATCH_CABLES:
        return MISMATCH_CABLES[name]
    raise ConfigError(f"unknown cable {name!r}; choose a preset ({', '.join(CABLES)}) or a mismatch cable "
                      f"({', '.join(MISMATCH_CABLES)})")


BASELINE_ROWS = (("original", "jacobian"), ("original", "oracle"))
REALTIME_ROWS = tuple((cable, method) for cable in ("original", "shorter")
                      for method in ("mpc", "mpc+ol", "jacobian", "oracle"))
MISMATCH_ROWS = tuple((cable, method) for cable in MISMATCH_CABLES for method in ("mpc", "mpc+ol", "jacobian"))
PEER_ROWS = tuple(("original", method) for method in ("mpc", "mpc+ol", "jacobian", "oracle"))
HOLD_ROWS = tuple((cable, method) for cable in ("original", "heavier", "longer", "shorter", "more_nodes", "less_nodes")
                  for method in ("mpc+i" if cable.endswith("_nodes") else "mpc", "oracle"))
# The end servo (no model) and the oracle on the six cables of Table III and the five mismatch cables.
ENDS_ROWS = tuple((cable, method) for cable in ("original", "heavier", "longer", "shorter", "more_nodes", "less_nodes",
                                                *MISMATCH_CABLES) for method in ("ends", "oracle"))
# Presets whose MPC rows run the default MPC (hold) rather than the paper's.
DEFAULT_CONTROLLER_PRESETS = ("peer-hold",)

TABLE3_PRESETS = {
    # About 20 minutes on 2 cores: every row, 2 targets x 1 trial, 20 s per trial.
    "quick": Table3Preset(rows=tuple(PAPER_TABLE3), targets=2, trials=1, protocol=paper_protocol(20.0)),
    # The same trials with the MPC's model in bfloat16 (issue 13: the same success with either path).
    "quick-bf16": Table3Preset(rows=tuple(PAPER_TABLE3), targets=2, trials=1,
                                protocol=paper_protocol(20.0, precision="bf16")),
    "quick-bf16-checked": Table3Preset(rows=tuple(PAPER_TABLE3), targets=2, trials=1,
                                       protocol=paper_protocol(20.0, precision="bf16-checked")),
    # The paper's procedure: 10 targets "randomly selected from the training dataset" (settled frames
    # of held-out episodes, with their joints) x 3 trials from the nominal home configuration,
    # T = 70 s, e = 4 cm.
    # The two baselines run on the original cable's trials too: the oracle says whether the protocol
    # measures more than gripper matching, the Jacobian servo what a model-free peer achieves.
    "paper": Table3Preset(rows=tuple(PAPER_TABLE3) + BASELINE_ROWS, targets=10, trials=3,
                          protocol=paper_protocol(70.0), targets_from="dataset", home_start=True),
    # The paper's sizes on generated targets (2-5 s of random motion from perturbed starts).
    "near": Table3Preset(rows=tuple(PAPER_TABLE3), targets=10, trials=3, protocol=paper_protocol(70.0)),
    # The paper's protocol on targets made by 8-14 s of random motion: further from the starts.
    "hard": Table3Preset(rows=tuple(PAPER_TABLE3), targets=10, trials=3, protocol=paper_protocol(70.0),
                         target_motion=(8.0, 14.0)),
    # Yu et al. (T-RO 2023)'s protocol: e = 1.8 cm held for 1 s, T = 30 s, targets at least 15 cm RMS
    # from the start; every controller on the same trials, the oracle as the sanity check.
    # The MPC's model runs in bf16 (the AMX kernel where the CPU has it; issue 13) for speed: 30 x 3
    # trials of 30 s are 600 MPC steps each at 20 Hz (step times: docs/results/bench-mpc-*.md).
    "peer": Table3Preset(rows=PEER_ROWS, targets=30, trials=3,
                         protocol=paper_protocol(30.0, 0.018, hold=1.0, precision="bf16"),
                         target_motion=(8.0, 14.0), min_distance=0.15),
    # peer's MPC row with a horizon of 10 steps (0.5 s) instead of 5: scripts/peer_diagnosis.py found
    # the reached-but-not-held trials held with H = 10 and not with 4x the DE budget.
    "peer-h10": Table3Preset(rows=(("original", "mpc"),), targets=30, trials=3,
                             protocol=paper_protocol(30.0, 0.018, hold=1.0, precision="bf16", horizon=10),
                             target_motion=(8.0, 14.0), min_distance=0.15),
    # The same protocol on the shorter cable (its own 30 targets).
    "peer-shorter": Table3Preset(rows=tuple(("shorter", m) for _, m in PEER_ROWS), targets=30, trials=3,
                                 protocol=paper_protocol(30.0, 0.018, hold=1.0, precision="bf16"),
                                 target_motion=(8.0, 14.0), min_distance=0.15),
    # peer's protocol with the default controller (hold: move, then stop, and the stop-and-settle rule)
    # on the six cables of Table III, beside the oracle (issue 26's target: >= 95 %, at or above the oracle).
    "peer-hold": Table3Preset(rows=HOLD_ROWS, targets=30, trials=3,
                              protocol=TrialConfig(time_limit=30.0, tolerance=0.018, hold=1.0),
                              target_motion=(8.0, 14.0), min_distance=0.15),
    # peer's protocol with the end servo (--method ends, the default controller; no model), beside the
    # oracle, both without the settle gate, on the six cables and the five mismatch cables (issue 26:
    # >= 95 % on the six, >= 90 % on the mismatch cables, at or above the oracle).
    "peer-ends": Table3Preset(rows=ENDS_ROWS, targets=30, trials=3,
                              protocol=TrialConfig(time_limit=30.0, tolerance=0.018, hold=1.0, settle=None),
                              target_motion=(8.0, 14.0), min_distance=0.15),
    # The paper protocol with the real system's loop: each command computed from the measurement one
    # control step old (K = 1, as at the paper's 5 Hz) and 3 mm of Gaussian noise on every observed
    # node (our stereo perception's errors: mean 1.2-2.3 mm, max 4.3 mm; docs/real_world.md).
    "realtime": Table3Preset(rows=REALTIME_ROWS, targets=10, trials=3,
                             protocol=paper_protocol(70.0, latency=1, noise=0.003), targets_from="dataset",
                             home_start=True),
    # The model meets cables it was not trained on (E*I, mass, length), with the paper's online
    # learning (lr 5e-7) ...
    "mismatch": Table3Preset(rows=MISMATCH_ROWS, targets=10, trials=3, protocol=paper_protocol(70.0)),
    # ... and with the faster online learning the replay study supports (lr 1e-4, with its guard).
    # Only its online rows: mpc and jacobian do not learn, so their trials are the mismatch preset's.
    "mismatch-ol1e-4": Table3Preset(rows=tuple((c, "mpc+ol") for c in MISMATCH_CABLES), targets=10, trials=3,
                                    protocol=paper_protocol(70.0, online_lr=1e-4)),
}


# Paper Table IV (real world): (cable, method) -> (achieved targets of 5, successes of 15, error m, time s).
_PAPER_TABLE4 = {
    ("real_original", "mpc"): (4, 12, 0.0287, 29.49),
    ("real_original", "mpc+ol"): (4, 10, 0.0292, 33.45),
    ("real_lighter", "mpc"): (3, 7, 0.0292, 30.97),
    ("real_lighter", "mpc+ol"): (4, 11, 0.0286, 31.44),
    ("real_longer", "mpc"): (4, 10, 0.0295, 27.08),
    ("real_longer", "mpc+ol"): (4, 12, 0.0282, 28.70),
    ("real_less_nodes", "mpc+i"): (4, 7, 0.0295, 22.12),
    ("real_less_nodes", "mpc+ol+i"): (4, 10, 0.0289, 24.41),
}
PAPER_TABLE4: dict[tuple[str, str], PaperTrials] = {k: PaperTrials(*v) for k, v in _PAPER_TABLE4.items()}

# Table IV's protocol in the simulator, on what the two virtual cameras see (perception in the loop,
# at the rate the model was trained at: the paper's 5 Hz with a 5 fps model).
TABLE4_PRESETS = {
    # 8 rows x 2 targets x 1 trial.
    "quick": Table3Preset(rows=tuple(PAPER_TABLE4), targets=2, trials=1, protocol=paper_protocol(85.0, 0.03)),
    # The paper's real-world protocol: 5 targets x 3 trials, T = 85 s, e = 3 cm.
    "paper": Table3Preset(rows=tuple(PAPER_TABLE4), targets=5, trials=3, protocol=paper_protocol(85.0, 0.03)),
}


def pick(presets: dict[str, T], name: str) -> T:
    """The preset called ``name``, or a one-line error listing the choices."""
    if name not in presets:
        raise ConfigError(f"preset must be one of {', '.join(presets)}, got {name!r}")
    return presets[name]

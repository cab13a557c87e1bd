"""``dloshape collect``: random dual-arm trajectories recorded at a fixed frame rate.

Each episode is a pure function of (cable, settings, seed, episode index), so the dataset is the
same whatever the number of workers or the backend. Finished episodes are journalled one file each
(written atomically) in ``<out>.parts/``; an interrupted run keeps them and the same command
resumes. When every episode is done they are streamed into the HDF5 file, which is renamed into
place only when complete.
"""

from __future__ import annotations

import dataclasses
import datetime
import functools
import json
import math
import os
import shutil
import time
import zipfile
from collections.abc import Iterator
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from dloshape.cable_spec import CableSpec
from dloshape.data.motion import MotionConfig, WaypointMotion
from dloshape.data.store import EPISODE_FIELDS, read_info, write_dataset
from dloshape.errors import ConfigError, DataError, SimulationDivergedError, first_line
from dloshape.jobs import check_backend, run_jobs
from dloshape.locks import output_lock, resolved_output
from dloshape.runtime import check_memory
from dloshape.sim.env import DualArmCableEnv, EnvConfig
from dloshape.sim.scene import build_scene

__all__ = ["MIN_FRAMES", "CollectConfig", "CollectResult", "collect", "run_episode"]

MIN_FRAMES = 2  # the shortest useful episode: one state and the next (history 1, horizon 1)


@dataclass(frozen=True)
class CollectConfig:
    """What to collect.

    Attributes:
        cable: The cable.
        episodes: Number of episodes in the dataset.
        duration: Seconds per episode (at least ``MIN_FRAMES`` frames).
        fps: Frames per second (the control rate of the recorded commands).
        seed: Root seed (>= 0); episode i uses ``SeedSequence([seed, i, attempt])``.
        perturb: Spread of the random start configurations (0: always the nominal start).
        max_attempts: Tries per episode; an attempt that ends in a failure status is dropped,
            counted by reason, and retried with the next attempt's seed.
        motion: The random waypoint motion.
    """

    cable: CableSpec
    episodes: int = 1000
    duration: float = 9.0
    fps: float = 20.0
    seed: int = 0
    perturb: float = 1.0
    max_attempts: int = 5
    motion: MotionConfig = field(default_factory=MotionConfig)

    def __post_init__(self) -> None:
        if self.episodes < 1:
            raise ConfigError(f"episodes must be >= 1, got {self.episodes}")
        if not (0 < self.duration < math.inf and 0 < self.fps < math.inf):
            raise ConfigError(f"duration and fps must be positive finite numbers, got {self.duration} and {self.fps}")
        frames = self.duration * self.fps
        if abs(frames - round(frames)) > 1e-9:
            raise ConfigError(f"duration * fps must be a whole number of frames, got {frames}")
        if round(frames) < MIN_FRAMES:
            raise ConfigError(f"an episode of {self.duration:g} s at {self.fps:g} fps has {round(frames)} frame(s); "
                              f"need at least {MIN_FRAMES} (a training window is a state and the next one), "
                              f"i.e. a duration of at least {MIN_FRAMES / self.fps:g} s")
        if isinstance(self.seed, bool) or not isinstance(self.seed, (int, np.integer)) or self.seed < 0:
            raise ConfigError(f"seed must be an integer >= 0, got {self.seed!r}")
        if self.max_attempts < 1:
            raise ConfigError(f"max_attempts must be >= 1, got {self.max_attempts}")
        self.env_config()  # checks that 1/fps is a multiple of the physics step

    @property
    def frames(self) -> int:
        return round(self.duration * self.fps)

    def env_config(self) -> EnvConfig:
        return EnvConfig(control_period=1.0 / self.fps)

    def settings(self) -> dict[str, Any]:
        """Everything that determines the data (stored in the file and checked on resume)."""
        from dloshape.sim.scene import PHYSICS_VERSION

        settings = {"cable": self.cable.to_dict(), "episodes": self.episodes, "duration": self.duration,
                    "fps": self.fps, "seed": self.seed, "perturb": self.perturb, "max_attempts": self.max_attempts,
                    "motion": dataclasses.asdict(self.motion), "physics_version": PHYSICS_VERSION,
                    "env": dataclasses.asdict(self.env_config())}
        return json.loads(json.dumps(settings))  # as stored in the file (tuples become lists)


@dataclass
class CollectResult:
    """What a collection run did."""

    path: Path
    episodes: int
    collected_now: int
    resumed: int
    dropped: dict[str, int]
    seconds: float
    complete: bool = True
    written: bool = True  # False: the file was already complete and nothing was done


# --------------------------------------------------------------------------------------------
# One episode (runs in a worker)

_ENV_CACHE: dict[str, DualArmCableEnv] = {}


def _env_for(config: CollectConfig) -> DualArmCableEnv:
    key = json.dumps([config.cable.to_dict(), config.fps], sort_keys=True)
    env = _ENV_CACHE.get(key)
    if env is None:
        _ENV_CACHE.clear()
        env = _ENV_CACHE[key] = DualArmCableEnv(config.cable, config=config.env_config())
    return env


@dataclass
class EpisodeRecord:
    """What a worker returns for episode ``index``: its arrays (``store.EPISODE_FIELDS``), or ``None``
    when every attempt was dropped; ``dropped`` lists the reasons of the attempts dropped on the way.

    Attributes:
        index: The episode.
        arrays: Positions, velocities, joints, commands and times, or ``None`` (failed).
        attempt: The attempt that was kept.
        seed_entropy: Its seed, for the record.
        dropped: Why earlier attempts (or, failed, all of them) were dropped.
    """

    index: int
    arrays: dict[str, np.ndarray] | None
    attempt: int = -1
    seed_entropy: int = 0
    dropped: list[str] = field(default_factory=list)


def run_episode(config: CollectConfig, index: int) -> EpisodeRecord:
    """Record episode ``index`` (the job of one worker)."""
    env = _env_for(config)
    reasons: list[str] = []
    for attempt in range(config.max_attempts):
        seq = np.random.SeedSequence([config.seed, index, attempt])
        rng = np.random.default_rng(seq)
        try:
            episode = _record(env, rng, config)
        except SimulationDivergedError:
            reasons.append("diverged")
            continue
        if isinstance(episode, str):
            reasons.append(episode)
            continue
        return EpisodeRecord(index, episode, attempt, int(seq.generate_state(1)[0]), reasons)
    return EpisodeRecord(index, None, dropped=reasons)


def _record(env: DualArmCableEnv, rng: np.random.Generator, config: CollectConfig) -> dict[str, Any] | str:
    obs = env.reset(seed=int(rng.integers(2**31)), perturb=config.perturb)
    motion = WaypointMotion(env, rng, config.motion)
    frames = config.frames
    n = env.n_nodes
    out = {"positions": np.empty((frames, n, 3)), "velocities": np.empty((frames, n, 3)),
           "joint_positions": np.empty((frames, 12)), "joint_velocities": np.empty((frames, 12)),
           "commands": np.empty((frames, 12)), "time": np.empty(frames)}
    for t in range(frames):
        u = motion.command()
        out["positions"][t] = obs.positions
        out["velocities"][t] = obs.velocities
        out["joint_positions"][t] = obs.joint_positions
        out["joint_velocities"][t] = obs.joint_velocities
        out["time"][t] = obs.time
        out["commands"][t] = u
        obs = env.step(u)
        if obs.status.failure is not None:
            return obs.status.failure
        if obs.status.speed_clipped or obs.status.limit_clipped:
            return "command_clipped"  # the recorded U must be what was applied
    return out


# --------------------------------------------------------------------------------------------
# The journal of finished episodes

def settings_stamp(settings: dict[str, Any]) -> str:
    """A short digest of a collection's settings, stamped on each journal entry."""
    import hashlib

    return hashlib.blake2b(json.dumps(settings, sort_keys=True).encode(), digest_size=12).hexdigest()


class _Journal:
    """The finished episodes of an unfinished collection, one file each in ``<out>.parts/``.

    Each entry carries the stamp of its collection's settings (:func:`settings_stamp`), checked on
    resume beside the folder's ``manifest.json``: without the manifest, entries of another seed were
    taken as this collection's. An entry without a stamp (written before stamps) is taken only where
    the manifest vouches for it.
    """

    def __init__(self, out: Path, settings: dict[str, Any], discard_other: bool = False):
        self.dir = out.with_name(out.name + ".parts")
        self.settings = settings
        self.stamp = settings_stamp(settings)
        if self.dir.exists() and not self.dir.is_dir():
            raise DataError(f"{self.dir}: exists and is not a folder (an unfinished collection keeps its episodes "
                            "there); move it away")
        manifest = self.dir / "manifest.json"
        saved = self._manifest(manifest)
        foreign = self._foreign_entry(vouched=saved == settings) if self.dir.exists() else None
        if discard_other and ((saved is not None and saved != settings) or foreign is not None):
            shutil.rmtree(self.dir)  # --overwrite: an unfinished run with other settings goes too
            saved, foreign = None, None
        if saved is not None and saved != settings:
            diff = sorted(k for k in set(saved) | set(settings) if saved.get(k) != settings.get(k))
            raise DataError(f"{self.dir}: an unfinished collection with other settings ({', '.join(diff)}) is "
                            "there; run the same command as before to resume it, or delete the folder")
        if foreign is not None:
            raise DataError(f"{self.dir}: {foreign.name} is from a collection with other settings (or one that does "
                            "not say which); run the same command as before to resume it, or pass --overwrite")
        if saved is None:
            self.dir.mkdir(parents=True, exist_ok=True)
            _atomic_write(manifest, json.dumps(settings, indent=1).encode())

    def _manifest(self, manifest: Path) -> dict[str, Any] | None:
        if not manifest.exists():
            return None
        try:
            saved = json.loads(manifest.read_text())
        except (OSError, ValueError) as exc:
            raise DataError(f"{manifest}: unreadable ({first_line(exc)}); delete the folder to start again") from None
        return saved if isinstance(saved, dict) else {}

    def _foreign_entry(self, vouched: bool) -> Path | None:
        """The first entry of another collection (its stamp differs, or it has none and ``vouched``
        is false), or ``None``. A damaged entry is left to :meth:`drop_damaged`."""
        for path in sorted(self.dir.glob("ep[0-9][0-9][0-9][0-9][0-9][0-9].*")):
            if path.name[8:] == ".npz":  # not ep000001.tmp.npz, an entry being written
                try:
                    with np.load(path) as z:
                        stamp = str(z["settings"]) if "settings" in z.files else None
                except (OSError, ValueError, EOFError, zipfile.BadZipFile):
                    continue
            elif path.name[8:] == ".dropped.json":
                try:
                    record = json.loads(path.read_text())
                except (OSError, ValueError):
                    continue
                stamp = record.get("settings") if isinstance(record, dict) else None
            else:
                continue
            if stamp != self.stamp and not (stamp is None and vouched):
                return path
        return None

    def drop_damaged(self, episodes: int) -> int:
        """Remove journal entries that cannot be read back (a file cut short outside our atomic writes),
        with a one-line warning each, so that they are collected again; returns how many."""
        import warnings

        dropped = 0
        for index in range(episodes):
            path = self._episode(index)
            if not path.exists():
                continue
            try:
                with zipfile.ZipFile(path) as z:
                    bad = z.testzip()
                ok = bad is None
            except (OSError, zipfile.BadZipFile):
                ok = False
            if not ok:
                warnings.warn(f"{path}: a damaged journal entry; episode {index} is collected again", stacklevel=2)
                path.unlink()
                dropped += 1
        return dropped

    def _episode(self, index: int) -> Path:
        return self.dir / f"ep{index:06d}.npz"

    def _dropped(self, index: int) -> Path:
        return self.dir / f"ep{index:06d}.dropped.json"

    def done(self, index: int) -> bool:
        return self._episode(index).exists() or self._dropped(index).exists()

    def save(self, result: EpisodeRecord) -> None:
        index = result.index
        if result.arrays is None:
            record = {"settings": self.stamp, "dropped": result.dropped}
            _atomic_write(self._dropped(index), json.dumps(record).encode())
            return
        arrays = {name: np.asarray(result.arrays[name], dtype=np.float64 if name == "time" else np.float32)
                  for name in EPISODE_FIELDS}
        arrays["meta"] = np.array([index, result.attempt, result.seed_entropy], dtype=np.int64)
        arrays["dropped"] = np.array(json.dumps(result.dropped))
        arrays["settings"] = np.array(self.stamp)
        tmp = self._episode(index).with_suffix(".tmp.npz")
        np.savez(tmp, **arrays)  # type: ignore[arg-type]
        os.replace(tmp, self._episode(index))

    def dropped_counts(self, episodes: int) -> dict[str, int]:
        counts: dict[str, int] = {}
        for index in range(episodes):
            if self._dropped(index).exists():
                record = json.loads(self._dropped(index).read_text())
                reasons = record["dropped"] if isinstance(record, dict) else record  # a list before stamps
                counts["episode_failed_all_attempts"] = counts.get("episode_failed_all_attempts", 0) + 1
            else:
                with np.load(self._episode(index)) as z:
                    reasons = json.loads(str(z["dropped"]))
            for reason in reasons:
                counts[reason] = counts.get(reason, 0) + 1
        return counts

    def episodes(self, episodes: int) -> Iterator[dict[str, Any]]:
        for index in range(episodes):
            path = self._episode(index)
            if not path.exists():
                continue
            try:
                with np.load(path) as z:
                    item: dict[str, Any] = {name: z[name] for name in EPISODE_FIELDS}
                    item["index"], item["attempt"], item["seed_entropy"] = (int(v) for v in z["meta"])
            except (OSError, ValueError, KeyError) as exc:
                raise DataError(f"{path}: unreadable journal entry ({exc}); delete it and run again") from None
            yield item

    def n_saved(self, episodes: int) -> int:
        return sum(self._episode(i).exists() for i in range(episodes))


def _atomic_write(path: Path, data: bytes) -> None:
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_bytes(data)
    os.replace(tmp, path)


# --------------------------------------------------------------------------------------------

def collect(config: CollectConfig, out: str | Path, workers: int = 2, backend: str = "processes",
            address: str | None = None, progress: bool = True, overwrite: bool = False) -> CollectResult:
    """Collect ``config.episodes`` episodes into ``out`` (HDF5), resuming an interrupted run.

    Args:
        config: What to collect.
        out: Output file (``.h5``).
        workers: Parallel worker processes (or Ray CPUs for a local Ray instance).
        backend: ``"processes"`` (local) or ``"ray"``.
        address: Ray cluster address (``None``: start a local instance).
        progress: Show a progress bar.
        overwrite: Replace an existing dataset, and an unfinished collection with other settings.

    Raises:
        DataError: If another process is writing ``out`` (see :mod:`dloshape.locks`).
        DataError: If every attempt of every episode was dropped (nothing is written), or the journal in
            ``<out>.parts`` belongs to a collection with other settings.
    """
    check_backend(backend, address)  # an unreachable Ray cluster is refused here, not after minutes
    if workers < 1:
        raise ConfigError(f"workers must be >= 1, got {workers}")
    # An episode is held whole in float64 by its worker, then once more on its way to the journal.
    episode_bytes = config.frames * (6 * config.cable.n_nodes + 3 * 12 + 1) * 8
    check_memory(2 * episode_bytes * workers, f"an episode of {config.duration:g} s ({config.frames} frames) on each "
                 f"of {workers} worker(s)", "shorten --duration or use fewer --workers")
    out = resolved_output(out)  # through a symbolic link, not over it
    with output_lock(out):  # from the first check to the last write: no other writer, no racy --overwrite
        return _collect(config, out, workers, backend, address, progress, overwrite)


def _collect(config: CollectConfig, out: Path, workers: int, backend: str, address: str | None, progress: bool,
             overwrite: bool) -> CollectResult:
    from tqdm import tqdm

    build_scene(config.cable, config.env_config().scene)  # a cable MuJoCo cannot build is refused here, not in a worker
    settings = config.settings()
    start = time.perf_counter()
    opened = open_journal(out, settings, config.episodes, overwrite)
    if isinstance(opened, CollectResult):
        return opened
    journal, todo = opened
    resumed = config.episodes - len(todo)
    bar = tqdm(total=config.episodes, initial=resumed, unit="ep", desc=f"collect {config.cable.name}",
               disable=not progress, smoothing=0.1)

    def on_result(result: EpisodeRecord) -> None:  # journal first: a result is never lost
        journal.save(result)
        bar.update(1)

    try:
        run_jobs(functools.partial(run_episode, config), todo, on_result, workers=workers, backend=backend,
                 address=address)
    except BrokenProcessPool:
        kept = journal.n_saved(config.episodes)
        raise DataError(f"a worker process died; {kept} finished episodes are kept in {journal.dir}; "
                        "run the same command again to resume") from None
    finally:
        bar.close()
    return finish_dataset(out, journal, config, settings, len(todo), resumed, start)


def open_journal(out: Path, settings: dict[str, Any], episodes: int,
                 overwrite: bool) -> CollectResult | tuple[_Journal, list[int]]:
    """The journal of a collection into ``out`` and the episodes still to do, or the finished
    dataset's result when ``out`` already holds it (a file with other settings is refused)."""
    if out.exists() and not overwrite:
        info = read_info(out)  # a foreign or broken file is reported, never replaced silently
        if info.generator == settings:
            return CollectResult(out, info.episodes, 0, info.episodes, info.dropped, 0.0, written=False)
        raise DataError(f"{out}: exists with other settings; choose another --out or pass --overwrite")
    out.parent.mkdir(parents=True, exist_ok=True)
    journal = _Journal(out, settings, discard_other=overwrite)
    journal.drop_damaged(episodes)
    return journal, [i for i in range(episodes) if not journal.done(i)]


def finish_dataset(out: Path, journal: _Journal, config: CollectConfig, settings: dict[str, Any], collected_now: int,
                   resumed: int, start: float) -> CollectResult:
    """Stream the journalled episodes into the HDF5 file ``out``, remove the journal, report."""
    from dloshape import __version__

    dropped = journal.dropped_counts(config.episodes)
    n_saved = journal.n_saved(config.episodes)
    if n_saved == 0:  # nothing to keep: a file of no episodes would only fail later, in train or info
        shutil.rmtree(journal.dir)
        reasons = ", ".join(f"{k} {v}" for k, v in sorted(dropped.items()) if k != "episode_failed_all_attempts")
        raise DataError(f"every attempt of all {config.episodes} episode(s) was dropped ({reasons or 'no reason'}); "
                        f"the cable {config.cable.name!r} cannot be simulated with these settings: nothing written")
    attrs = {"cable": config.cable.to_dict(), "fps": config.fps, "seed": config.seed, "generator": settings,
             "package_version": __version__, "created": datetime.datetime.now(datetime.timezone.utc).isoformat(),
             "nodes": config.cable.n_nodes, "frames_per_episode": config.frames, "dropped": dropped,
             "episodes_requested": config.episodes}
    write_dataset(out, attrs, journal.episodes(config.episodes), n_saved)
    shutil.rmtree(journal.dir)
    return CollectResult(out, n_saved, collected_now, resumed, dropped, time.perf_counter() - start)

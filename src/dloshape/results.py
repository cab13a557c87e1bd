"""Published results: what ``dloshape reproduce`` and ``dloshape bench`` write into ``docs/results/``.

Each published file starts with a line saying when, on which machine, by which command, from which
package commit and on which physics it was made, so that no figure in the documentation is typed
by hand or loses its provenance. Files are written atomically; pictures the Markdown links to are
copied beside it.
"""

from __future__ import annotations

import datetime
import os
import platform
import re
import shlex
import shutil
import subprocess
import sys
from collections.abc import Sequence
from pathlib import Path

__all__ = ["busy", "conditions", "cpu_model", "default_results_dir", "isa_class", "load_average", "machine",
           "package_commit", "publish", "stamp_line"]


def default_results_dir() -> Path | None:
    """``docs/results`` of the working directory when it exists (a checkout of this project), else ``None``."""
    here = Path("docs/results")
    return here if here.is_dir() else None


def isa_class() -> str:
    """The vector instruction-set class of this CPU, as the speed figures depend on it: ``amx``
    (AMX-BF16), ``avx512-bf16``, ``avx512``, ``avx2`` or the machine's name elsewhere."""
    try:
        flags = next((set(line.split(":", 1)[1].split()) for line in Path("/proc/cpuinfo").read_text().splitlines()
                      if line.startswith("flags")), set())
    except OSError:
        flags = set()
    for isa, needs in (("amx", {"amx_bf16", "amx_tile"}), ("avx512-bf16", {"avx512_bf16"}), ("avx512", {"avx512f"}),
                       ("avx2", {"avx2", "fma"})):
        if needs <= flags:
            return isa
    return platform.machine()


def cpu_model() -> str:
    """The CPU's model name (``/proc/cpuinfo``), e.g. ``AMD EPYC``, or the platform's processor."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return name


def machine() -> str:
    """The CPU model, its vector class and its core count, e.g. ``Intel(R) Xeon(R) Processor (amx), 2 cores``."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{cpu_model()} ({isa_class()}), {cores} cores"


def load_average() -> float | None:
    """The machine's one-minute load average (runnable and running tasks), or None where unknown."""
    return os.getloadavg()[0] if hasattr(os, "getloadavg") else None


def busy(load: float | None) -> bool:
    """Whether a load average says the machine is busy: more tasks than it has cores (timings then
    measure the sharing as much as the code; a multi-threaded baseline is starved first)."""
    return load is not None and load > (os.cpu_count() or 1)


def conditions(load_before: float | None, load_after: float | None) -> dict[str, object]:
    """What a benchmark ran on: CPU model, vector class, cores and the load average before and after."""
    return {"cpu": cpu_model(), "isa_class": isa_class(), "cores": os.cpu_count() or 1,
            "load_average_before": load_before, "load_average_after": load_after,
            "busy": busy(load_before) or busy(load_after)}


def package_commit() -> str:
    """The git commit of the package's source tree (``+dirty`` with uncommitted changes), or ``unknown``."""
    root = Path(__file__).resolve().parent
    try:
        head = subprocess.run(["git", "-C", str(root), "rev-parse", "--short", "HEAD"], capture_output=True,
                              text=True, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "-C", str(root), "status", "--porcelain", "--untracked-files=no", "."],
                               capture_output=True, text=True, timeout=10, check=True).stdout.strip()
    except (OSError, subprocess.SubprocessError):
        return "unknown"
    return head + ("+dirty" if dirty else "")


def stamp_line(command: str, when: datetime.datetime | None = None, warning: str = "") -> str:
    """The provenance line: date (UTC), machine, load, command, package commit and physics version,
    and ``warning`` (e.g. that it was published from a busy machine) at its end."""
    from dloshape.sim.scene import PHYSICS_VERSION

    when = when or datetime.datetime.now(datetime.timezone.utc)
    now = load_average()
    load = f", load average {now:.2f}" if now is not None else ""
    return (f"*Generated {when:%Y-%m-%d %H:%M} UTC on {machine()}{load} by `{command}` "
            f"(package commit {package_commit()}, physics version {PHYSICS_VERSION})"
            f"{'. ' + warning.strip().rstrip('.') if warning.strip() else ''}.*")


def publish(markdown: str | Path, name: str, results_dir: str | Path | None, command: str | None = None,
            note: str = "", pictures: Sequence[str | Path] = (), warning: str = "") -> Path | None:
    """Write ``results_dir/<name>.md``: the Markdown, with the stamp line and an optional note under its title.

    Args:
        markdown: The Markdown text, or a file holding it (pictures it links to by a relative name
            are copied from beside it, renamed ``<name>-<picture>``).
        name: File name without ``.md``, e.g. ``table3-quick``.
        results_dir: Where to publish; ``None``: nowhere (returns ``None``).
        command: The command line that made it (default: this process's ``sys.argv``).
        note: A paragraph printed under the stamp (e.g. what else ran on the machine).
        pictures: More pictures to copy (as ``<name>-<file name>``) and show at the end.
        warning: A sentence ending the stamp line itself (e.g. that the machine was busy).
    """
    if results_dir is None:
        return None
    results_dir = Path(results_dir)
    results_dir.mkdir(parents=True, exist_ok=True)
    source_dir = None
    if isinstance(markdown, Path):
        source_dir = markdown.parent
        text = markdown.read_text()
    else:
        text = markdown
    if source_dir is not None:
        for picture in sorted(set(re.findall(r"\]\(([^)/\s]+\.(?:png|svg|jpg))\)", text))):
            if (source_dir / picture).exists():
                shutil.copyfile(source_dir / picture, results_dir / f"{name}-{picture}")
                text = text.replace(f"]({picture})", f"]({name}-{picture})")
    for picture in map(Path, pictures):
        if picture.exists():
            shutil.copyfile(picture, results_dir / f"{name}-{picture.name}")
            text = text.rstrip() + f"\n\n![{picture.stem}]({name}-{picture.name})\n"
    if command is None:
        script = Path(sys.argv[0])
        # the console script, or python -m dloshape.cli
        ours = script.name == "dloshape" or script.parts[-3:] == ("dloshape", "cli", "__main__.py")
        command = "dloshape " + shlex.join(sys.argv[1:]) if ours else shlex.join(sys.argv)
    text = text.lstrip()
    title, rest = [*text.split("\n", 1), ""][:2] if text.startswith("# ") else ("", text)
    stamp = stamp_line(command, warning=warning) + "\n\n" + (note.strip() + "\n\n" if note.strip() else "")
    body = (title + "\n\n" if title else "") + stamp + rest.lstrip()
    out = results_dir / f"{name}.md"
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(body if body.endswith("\n") else body + "\n")
    os.replace(tmp, out)
    return out

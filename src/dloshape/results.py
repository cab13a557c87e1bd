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

__all__ = ["default_results_dir", "isa_class", "machine", "package_commit", "publish", "stamp_line"]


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


def machine() -> str:
    """The CPU model, its vector class and its core count, e.g. ``Intel(R) Xeon(R) Processor (amx), 2 cores``."""
    name = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                name = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return f"{name} ({isa_class()}), {cores} cores"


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


def stamp_line(command: str, when: datetime.datetime | None = None) -> str:
    """The provenance line: date (UTC), machine, command, package commit and physics version."""
    from dloshape.sim.scene import PHYSICS_VERSION

    when = when or datetime.datetime.now(datetime.timezone.utc)
    load = f", load average {os.getloadavg()[0]:.2f}" if hasattr(os, "getloadavg") else ""
    return (f"*Generated {when:%Y-%m-%d %H:%M} UTC on {machine()}{load} by `{command}` "
            f"(package commit {package_commit()}, physics version {PHYSICS_VERSION}).*")


def publish(markdown: str | Path, name: str, results_dir: str | Path | None, command: str | None = None,
            note: str = "", pictures: Sequence[str | Path] = ()) -> Path | None:
    """Write ``results_dir/<name>.md``: the Markdown, with the stamp line and an optional note under its title.

    Args:
        markdown: The Markdown text, or a file holding it (pictures it links to by a relative name
            are copied from beside it, renamed ``<name>-<picture>``).
        name: File name without ``.md``, e.g. ``table3-quick``.
        results_dir: Where to publish; ``None``: nowhere (returns ``None``).
        command: The command line that made it (default: this process's ``sys.argv``).
        note: A paragraph printed under the stamp (e.g. what else ran on the machine).
        pictures: More pictures to copy (as ``<name>-<file name>``) and show at the end.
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
        ours = script.name == "dloshape" or script.parts[-2:] == ("dloshape", "cli.py")  # also python -m dloshape.cli
        command = "dloshape " + shlex.join(sys.argv[1:]) if ours else shlex.join(sys.argv)
    text = text.lstrip()
    title, rest = [*text.split("\n", 1), ""][:2] if text.startswith("# ") else ("", text)
    stamp = stamp_line(command) + "\n\n" + (note.strip() + "\n\n" if note.strip() else "")
    body = (title + "\n\n" if title else "") + stamp + rest.lstrip()
    out = results_dir / f"{name}.md"
    tmp = out.with_name(out.name + ".tmp")
    tmp.write_text(body if body.endswith("\n") else body + "\n")
    os.replace(tmp, out)
    return out

"""``docs/cli.md``, rendered from the parser: ``python -m dloshape.cli.docs > docs/cli.md`` (``make docs``).

Every command's usage and options come from :func:`~dloshape.cli.parser.build_parser`, so the page
cannot drift from ``--help``; a test compares the file with :func:`render`.
"""

from __future__ import annotations

import argparse

from dloshape.cli.parser import build_parser

__all__ = ["render"]

WIDTH = 100  # the help's line width: fixed, so the page does not depend on the terminal that made it

INTRO = """\
# Command line

Every `dloshape` command, with its usage and options as `dloshape COMMAND --help` prints them.
This page is generated from the parser: `make docs` (or `python -m dloshape.cli.docs > docs/cli.md`)
rewrites it, and a test fails when it is not current.

Bad input prints one line, `dloshape: error: …`, and exits with status 2 (a value outside an
argument's range gets argparse's usage line and `dloshape COMMAND: error: argument --x: …`, also
status 2). Every check runs before any long work: `--help` states each argument's range, outputs
(`--out`, `--plot`, `--video`, `--rerun`, `--results`) must be writable and of a kind that can be
written before a trial, collection or training starts, and checkpoints, datasets, targets,
`--world-from-board` and `real_cell.json` are read and checked first. A `MUJOCO_GL` that MuJoCo does
not know only stops the commands that render (`demo`, `control --video`); the others run without
OpenGL.
"""

# What a command's options do not say: the formats it reads and writes.
NOTES = {
    "export": "Each episode becomes a ROS 2 bag `OUT/episode_<K>/` (MCAP storage, `rosbags`, no ROS needed): "
              "`/joint_states` (`sensor_msgs/JointState`, `left/…` and `right/…` joints), `/cable/nodes` "
              "(`sensor_msgs/PointCloud2`, float32 `x y z vx vy vz`, frame `world`), "
              "`/velocity_controller/commands` (`std_msgs/Float64MultiArray`) and `/dloshape/dataset` (the "
              "dataset's attributes as JSON), stamped at the dataset's rate; Foxglove and RViz open them.",
    "import": "Frames follow the node cloud's stamps: joint states and commands are matched to each frame within "
              "half a period; the rate, gaps and node counts are checked; velocities missing from the bag are "
              "differenced, missing commands are the joints' measured velocities; episodes are trimmed to the "
              "shortest.",
    "view": "A recording (of `view`, or of `control --rerun`) holds, in the `world` frame (z up, metres) on the "
            "timelines `time` (s) and `step`: `world/cable/nodes` (points) and `world/cable/line` (line strip), "
            "`world/target/…` (static; trials), `world/grippers`, `error/rmse_m` with `error/tolerance_m` "
            "(trials), `commands` (12 series `left/j1` … `right/j6`, rad/s, the command applied from that step "
            "on) and `events` (the outcome, failures, clipped commands). Open a file with `rerun FILE.rrd`.",
}


def _commands(parser: argparse.ArgumentParser) -> dict[str, tuple[str, argparse.ArgumentParser]]:
    """Each command's name, one-line help and parser, in ``--help``'s order."""
    (action,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
    assert isinstance(action.choices, dict)  # argparse keeps the subparsers by name
    return {name: (helps.get(name, ""), sub) for name, sub in action.choices.items()}


class _Formatter(argparse.HelpFormatter):
    """argparse's help at :data:`WIDTH` columns, whatever the terminal."""

    def __init__(self, prog: str) -> None:
        super().__init__(prog, width=WIDTH)


def _help(parser: argparse.ArgumentParser) -> str:
    """``parser``'s ``--help`` at :data:`WIDTH` columns."""
    parser.formatter_class = _Formatter
    return parser.format_help().rstrip()


def render() -> str:
    """The Markdown of ``docs/cli.md``."""
    parser = build_parser()
    commands = _commands(parser)
    lines = [INTRO, "| command | what it does |", "|---|---|"]
    lines += [f"| [`dloshape {name}`](#dloshape-{name}) | {summary} |" for name, (summary, _) in commands.items()]
    for name, (summary, sub) in commands.items():
        lines += ["", f"## dloshape {name}", "", summary[:1].upper() + summary[1:] + "."]
        if name in NOTES:
            lines += ["", NOTES[name]]
        lines += ["", "```text", _help(sub), "```"]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render(), end="")

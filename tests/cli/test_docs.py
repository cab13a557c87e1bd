"""``docs/cli.md`` is rendered from the parser (``make docs``) and kept current."""

from __future__ import annotations

import sys
from pathlib import Path

import pytest

from dloshape.cli.docs import render
from dloshape.cli.parser import build_parser

CLI_MD = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


@pytest.mark.skipif(sys.version_info >= (3, 13), reason="argparse lays out help differently from Python 3.13 on; "
                    "the page is rendered by the project's Python 3.11")
def test_docs_cli_md_is_current() -> None:
    if not CLI_MD.exists():
        pytest.skip("not a source checkout")
    assert CLI_MD.read_text() == render(), "docs/cli.md is out of date: run `make docs`"


def test_the_page_names_every_command_and_option() -> None:
    page = render()
    parser = build_parser()
    (commands,) = (a for a in parser._actions if a.dest == "command")
    assert isinstance(commands.choices, dict)
    for name, sub in commands.choices.items():
        assert f"## dloshape {name}\n" in page
        for action in sub._actions:
            for option in action.option_strings:
                assert option in page, (name, option)

"""The documentation (tools/docs): its generated reference covers the code it is generated from.

The strict MkDocs build itself runs in CI (.ci/run); these check the generators, which are what
could silently leave a command, a key or a frame out.
"""

from __future__ import annotations

import argparse
import importlib.util
import re

import pytest
from etv_hil.dbc import load_database

from tests.conftest import REPOSITORY

ROOT = REPOSITORY
DOCS = ROOT / "tools" / "docs"


def _hooks():
    spec = importlib.util.spec_from_file_location("etv_hil_docs_hooks", DOCS / "hooks.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


hooks = _hooks()


def test_the_dbc_page_lists_every_message_of_the_dbc_with_its_id():
    page = hooks.dbc_messages()
    for message in load_database().messages:
        assert f"| `{message.name}` | 0x{message.frame_id:03X} |" in page, message.name


def test_the_dbc_page_lists_every_signal_of_every_message():
    page = hooks.dbc_signals()
    for message in load_database().messages:
        section = page[page.index(f"### `{message.name}`") :]
        for signal in message.signals:
            assert f"| `{signal.name}` |" in section, (message.name, signal.name)


def _parsers(parser: argparse.ArgumentParser):
    yield parser
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            for sub in action.choices.values():
                yield from _parsers(sub)


def test_the_commands_page_has_every_subcommand_and_every_option_of_the_parsers():
    from etv_hil.tools.cli import build_parser

    page = hooks.commands()
    for parser in _parsers(build_parser()):
        assert f"`{parser.prog}`" in page or parser.prog == "etv-hil", parser.prog
        for action in parser._actions:
            for option in action.option_strings:
                assert option in page, (parser.prog, option)


def test_the_scenario_schema_names_every_key_of_the_scenario_model():
    from etv_hil.tools.testbench import scenario

    page = hooks.scenario_schema()
    schema = scenario._ScenarioFile.model_json_schema()
    for key in schema["properties"]:
        assert f"| `{key}` |" in page, key
    for name, model in schema["$defs"].items():
        for key in model.get("properties", {}):
            assert f"| `{key}` |" in page, (name, key)


def test_the_campaign_page_lists_every_top_level_key_of_the_parser():
    from etv_hil.tools.campaigns.spec import TOP_KEYS

    page = hooks.campaign_keys()
    assert all(f"`{key}`" in page for key in TOP_KEYS)


def test_the_benchmark_page_is_the_recorded_run_as_the_bench_prints_it():
    import json

    from etv_hil.tools.checks.benchmark import format_report

    report = json.loads((DOCS / "measurements" / "bench.json").read_text())
    assert not report["quick"], "the page shows a full run"
    assert format_report(report) in hooks.benchmark()


def test_every_marker_in_the_pages_has_a_generator_and_an_unknown_one_is_an_error():
    for page in sorted((DOCS / "pages").glob("*.md")):
        for name in hooks.MARKER.findall(page.read_text()):
            assert name in hooks.GENERATORS, (page.name, name)
    with pytest.raises(ValueError, match=r"x\.md: no generator named 'nosuch'"):
        hooks.generate("<!-- generated: nosuch -->\n", "x.md")


def test_the_included_notes_and_every_page_of_the_nav_exist():
    for source in hooks.INCLUDED.values():
        assert source.is_file(), source
    nav = re.findall(r":\s+([a-z0-9-]+\.md)$", (DOCS / "mkdocs.yml").read_text(), flags=re.M)
    included = {name for name in hooks.INCLUDED if name.endswith(".md")}
    pages = {page.name for page in (DOCS / "pages").glob("*.md")} | included
    assert set(nav) == pages


def test_the_readme_is_short_and_keeps_the_two_quick_start_commands():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) < 250
    assert "\npip install -e . && etv-hil demo\n" in readme
    assert "\npip install -e '.[test]' && python -m pytest -n 2 -ra --durations=10\n" in readme


def test_the_readmes_benchmark_table_is_the_recorded_run():
    """The README shows issue 23's keys with their goals: the numbers of the JSON the benchmark
    page renders, to the digits the table gives, so a new record cannot leave it behind."""
    import json

    report = json.loads((DOCS / "measurements" / "bench.json").read_text())
    rows = re.findall(
        r"^\| (`[a-z_0-9]+`.*?) \| ([<>]=? [\d.]+) \| ([\d., ]+) \|$", readme_text(), flags=re.M
    )
    assert len(rows) == 7
    for keys, goal, recorded in rows:
        names = re.findall(r"`([a-z_0-9]+)`", keys.split(" (")[0])
        values = [float(v) for v in recorded.split(",")]
        assert len(names) == len(values), keys
        for name, value in zip(names, values, strict=True):
            assert report["goals"][name]["goal"] == goal, name
            assert round(report[name], 2) == value, name


def readme_text() -> str:
    return (ROOT / "README.md").read_text()

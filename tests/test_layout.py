"""The package's shape: one import name, the ECU knows its throttle only through its calibration."""

from __future__ import annotations

import ast
import hashlib
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from etv_hil.tools.runs.in_process import run_in_process
from etv_hil.tools.testbench.recorder import write_csv
from etv_hil.tools.testbench.scenario import builtin_scenario, parse_scenario

from tests.conftest import REPOSITORY

ROOT = REPOSITORY
FOLDERS = {
    "dbc": "etv_hil.dbc",
    "ecu": "etv_hil.ecu",
    "plant_emulator": "etv_hil.plant_emulator",
    "tools": "etv_hil.tools",
}


DOCS = ROOT / "tools" / "docs"


def _imports(folder: str) -> dict[str, set[str]]:
    """Every module a folder's files import, absolute names, by file."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / folder).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                names.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names.add(node.module)
        found[str(path.relative_to(ROOT))] = names
    return found


@pytest.mark.slow
def test_the_wheel_installs_one_top_level_package_etv_hil(tmp_path):
    subprocess.run(
        [sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", str(ROOT), "-w", str(tmp_path)],
        check=True,
        timeout=600,
    )
    (wheel,) = tmp_path.glob("*.whl")
    names = zipfile.ZipFile(wheel).namelist()
    top_level = {name.split("/")[0] for name in names if not name.split("/")[0].endswith(".dist-info")}
    assert top_level == {"etv_hil"}
    # Every module, data file and design note of the four folders is in it, under its etv_hil name;
    # the documentation's sources (tools/docs: pages, MkDocs hooks, recorded measurements) are the
    # repository's, built into a site, not installed.
    for folder, package in FOLDERS.items():
        prefix = package.replace(".", "/")
        for path in (ROOT / folder).rglob("*"):
            if (
                path.suffix in {".py", ".dbc", ".json", ".toml", ".csv", ".html", ".js", ".css", ".md"}
                and "__pycache__" not in path.parts
                and not path.is_relative_to(DOCS)
            ):
                assert f"{prefix}/{path.relative_to(ROOT / folder).as_posix()}" in names, path


def test_the_ecu_imports_nothing_of_the_plant_and_the_nodes_nothing_of_the_tools():
    for file, names in _imports("ecu").items():
        assert not {n for n in names if n.startswith(("etv_hil.plant_emulator", "etv_hil.tools"))}, file
    for file, names in _imports("plant_emulator").items():
        assert not {n for n in names if n.startswith(("etv_hil.tools", "etv_hil.ecu"))}, file
    for file, names in _imports("dbc").items():
        assert not {n for n in names if n.startswith(("etv_hil.tools", "etv_hil.ecu", "etv_hil.plant_"))}, (
            file
        )


def _module_graph(folder: str) -> dict[str, set[str]]:
    """Which modules of ``folder`` each of its modules imports, at any depth of its code (a lazy
    import is still an arrow), a submodule's import counting for its packages too."""

    def name(path: Path) -> str:
        parts = path.relative_to(ROOT).with_suffix("").parts
        return ".".join(("etv_hil", *(parts[:-1] if parts[-1] == "__init__" else parts)))

    modules = {name(path): path for path in sorted((ROOT / folder).rglob("*.py"))}
    graph: dict[str, set[str]] = {}
    for module, path in modules.items():
        imported: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                imported.update(alias.name for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                imported.update({node.module, *(f"{node.module}.{alias.name}" for alias in node.names)})
        prefixes = {".".join(n.split(".")[:i]) for n in imported for i in range(2, n.count(".") + 2)}
        graph[module] = {p for p in prefixes & set(modules) if p != module and not module.startswith(p + ".")}
    return graph


@pytest.mark.parametrize("folder", sorted(FOLDERS))
def test_the_modules_of_a_folder_import_each_other_without_a_cycle(folder):
    """E.g. the law registry builds the C law from ``ecu.firmware``, which builds on the laws
    without importing the registry (``ecu.laws`` itself imports none of its modules); the bench
    and the XCP load check share their scenario from a module of its own (``tools.checks.
    bench_scenario``) instead of importing each other."""
    graph = _module_graph(folder)
    done: set[str] = set()

    def visit(module: str, path: tuple[str, ...]) -> None:
        assert module not in path, " -> ".join((*path[path.index(module) :], module))
        if module not in done:
            for imported in sorted(graph[module]):
                visit(imported, (*path, module))
            done.add(module)

    for module in sorted(graph):
        visit(module, ())


def test_no_module_imports_a_folder_by_its_bare_name():
    bare = set(FOLDERS)
    for folder in (*FOLDERS, "tests"):
        for file, names in _imports(folder).items():
            assert not {n for n in names if n.split(".")[0] in bare}, file


# Digests of signals.csv of the paper scenario cut to 3 s, recorded with the code of main before the
# layout change (commit 5e0b1cc, the flat layout) and compared after it: the move changed no number.
# Only the columns the file had then are compared (columns added since do not count), and not the
# mode; a deliberate change of a law changes its digest in the same commit, with the reason. The
# FFTC and PDC digests were dropped when their law changed (the current-based fault observer,
# issue 10): the layout commit's run of this test had them equal; the PID's law is unchanged.
COLUMNS_BEFORE = [
    "time_s",
    "reference_rad",
    "target_rad",
    "true_angle_rad",
    "true_speed_rad_s",
    "true_current_a",
    "applied_fault_v",
    "tps1_counts",
    "tps2_counts",
    "measured_current_a",
    "supply_voltage_v",
    "duty_pct",
    "bridge_enabled",
    "est_angle_rad",
    "est_speed_rad_s",
    "est_fault_v",
    "mode",
    "tps1_angle_rad",
    "tps2_angle_rad",
]
SIGNALS_BEFORE_THE_LAYOUT_CHANGE = {
    ("pid", "float"): "c7ebe801eabf98691b9dacd38a433e20cec0c24718d4d56f648cc2b6b72f59bb",
}


@pytest.mark.slow
@pytest.mark.parametrize(("controller", "arith"), list(SIGNALS_BEFORE_THE_LAYOUT_CHANGE))
def test_a_run_gives_the_same_signals_as_before_the_layout_change(tmp_path, controller, arith):
    paper = builtin_scenario("paper")
    scenario = parse_scenario(paper.text.replace("duration_s = 25.0", "duration_s = 3.0"), "paper-3s.toml")
    result = run_in_process(scenario, tmp_path, controller=controller, arith=arith, figures=False)
    # The mode alone may differ: ECU_Status now goes out at once on a change, not at its next cycle.
    kept = [column for column in COLUMNS_BEFORE if column != "mode"]
    write_csv({column: result.table[column] for column in kept}, tmp_path / "before.csv")
    digest = hashlib.sha256((tmp_path / "before.csv").read_bytes()).hexdigest()
    assert digest == SIGNALS_BEFORE_THE_LAYOUT_CHANGE[(controller, arith)]


def test_etv_hil_version_names_the_installed_distribution(capsys):
    from importlib import metadata

    from etv_hil.tools.cli import main

    with pytest.raises(SystemExit) as caught:
        main(["--version"])
    assert caught.value.code == 0
    assert capsys.readouterr().out.strip() == f"etv-hil {metadata.version('etv-hil')}"


def test_the_tests_mirror_the_package_folder_by_folder():
    # A test of tools/runtime/... lives in tests/tools/runtime/: a newcomer finds both by one path.
    folders = {p.parent.relative_to(ROOT / "tests") for p in (ROOT / "tests").rglob("test_*.py")}
    assert Path(".") in folders  # this file: the layout of the whole repository
    for folder in folders - {Path(".")}:
        assert (ROOT / folder).is_dir(), f"tests/{folder}: no package folder {folder}"
        assert (ROOT / "tests" / folder / "__init__.py").is_file(), f"tests/{folder}: not a package"

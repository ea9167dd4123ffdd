"""Install shape: plugin discovery, import names, console script."""

import importlib.metadata
import json
import subprocess
import sys
from pathlib import Path

import pytest


def run_py(code: str, cwd):
    return subprocess.run([sys.executable, "-c", code], cwd=cwd, capture_output=True, text=True, timeout=300)


def test_distribution_name_is_discoverable_by_lerobot():
    dist = importlib.metadata.distribution("lerobot_policy_bgr")
    assert dist.metadata["Name"] == "lerobot_policy_bgr"  # underscores: LeRobot imports exactly this name


def test_lerobot_plugin_hook_imports_the_plugin(tmp_path):
    code = (
        "import sys\n"
        "from lerobot.utils.import_utils import register_third_party_plugins\n"
        "register_third_party_plugins()\n"
        "print('lerobot_policy_bgr' in sys.modules)\n"
    )
    res = run_py(code, tmp_path)
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip().splitlines()[-1] == "True"


def test_folders_are_not_import_names(tmp_path):
    """`policies` / `envs` must not shadow other packages (LeRobot imports `envs.<task>` for RoboTwin)."""
    repo = str(Path(__file__).resolve().parents[1])
    res = run_py(
        "import importlib.util as u\n"
        "for n in ('policies', 'envs'):\n"
        "    s = u.find_spec(n)\n"
        "    print(n, None if s is None else list(s.submodule_search_locations or [s.origin]))\n",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert repo not in res.stdout, res.stdout


REPO = Path(__file__).resolve().parents[1]
FIRST_PARTY = ("lerobot_bgr", "lerobot_policy_bgr", "lerobot_bgr_envs")
SOURCES = [
    p for d in ("lerobot_bgr", "policies", "envs", "benchmarks", "examples", "tests") for p in (REPO / d).rglob("*.py")
]


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[1:] if rel.parts[0] in ("policies", "envs") else rel.parts
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path, top_level_only: bool):
    import ast

    tree = ast.parse(path.read_text())
    nodes = tree.body if top_level_only else ast.walk(tree)
    for node in nodes:
        if isinstance(node, ast.ImportFrom) and node.module and node.module.split(".")[0] in FIRST_PARTY:
            yield node.module, [a.name for a in node.names]
        elif isinstance(node, ast.Import):
            for a in node.names:
                if a.name.split(".")[0] in FIRST_PARTY:
                    yield a.name, []


def test_no_module_imports_another_modules_private_names():
    bad = [f"{p.relative_to(REPO)}: from {mod} import {n}" for p in SOURCES
           for mod, names in _imports(p, top_level_only=False) for n in names
           if n.startswith("_") and not n.startswith("__")]  # fmt: skip
    assert not bad, bad


def test_first_party_modules_import_each_other_without_cycles():
    """Module-level imports only (an import inside a function runs later, by design)."""
    graph: dict[str, set[str]] = {}
    for p in SOURCES:
        if p.parts[len(REPO.parts)] in ("lerobot_bgr", "policies", "envs"):
            graph[_module_name(p)] = {m for m, _ in _imports(p, top_level_only=True)}
    graph = {m: {d for d in deps if d in graph and d != m} for m, deps in graph.items()}
    done: set[str] = set()

    def visit(m: str, stack: list[str]) -> None:
        if m in stack:
            raise AssertionError(f"import cycle: {' -> '.join(stack[stack.index(m) :] + [m])}")
        if m in done:
            return
        for d in sorted(graph[m]):
            # a package's __init__ importing its own submodules is no cycle: the submodule's parent is that package
            if not d.startswith(m + "."):
                visit(d, [*stack, m])
        done.add(m)

    for m in sorted(graph):
        visit(m, [])
    assert len(graph) > 40  # it saw the code


def test_nothing_imports_from_tests_or_edits_sys_path():
    offenders = [str(p.relative_to(REPO)) for p in SOURCES if p.parts[len(REPO.parts)] != "tests"
                 and ("sys.path" in p.read_text() or "from tests" in p.read_text())]  # fmt: skip
    assert not offenders, offenders


def test_core_does_not_import_lerobot_or_robosuite(tmp_path):
    res = run_py(
        "import sys, lerobot_bgr, lerobot_bgr.synthetic\nprint(sorted(m for m in sys.modules if m.split('.')[0] "
        "in ('lerobot', 'robosuite', 'mujoco')))",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


@pytest.mark.parametrize(
    "name", ["demo", "collect", "teleop", "benchmark", "calibrate", "select-adversarial", "bundle", "check",
             "value-report"],
)  # fmt: skip
def test_every_subcommand_has_its_own_help(name, capsys):
    """Each subcommand's module wires its options into the parser, and `lerobot-bgr <name> --help` describes
    every one of them."""
    from lerobot_bgr.cli import SUBCOMMANDS, main

    assert name in SUBCOMMANDS
    with pytest.raises(SystemExit) as done:
        main([name, "--help"])
    assert done.value.code == 0
    out = capsys.readouterr().out
    assert f"lerobot-bgr {name}" in out and SUBCOMMANDS[name][1].split(" ")[0] in out
    assert "``" not in out  # plain text, not the docstrings' markup
    options = [line.split()[0] for line in out.splitlines() if line.strip().startswith("--") and "--help" not in line]
    assert options or name == "check"  # every subcommand but check (one positional path) takes options


@pytest.mark.parametrize("episodes", [12])
def test_demo_command_writes_summary_and_plot(tmp_path, episodes, capsys):
    from lerobot_bgr.cli import main

    assert main(["demo", "--episodes", str(episodes), "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) == {"base", "interval", "bgr_no_skew", "bgr"}
    assert all(s["n_episodes"] == episodes for s in summary.values())
    assert summary["bgr"]["success"] > summary["base"]["success"]
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "< threshold" in out and "bgr_no_skew" in out


def test_help_of_the_console_script_and_of_its_light_subcommands_imports_no_torch(tmp_path):
    """`lerobot-bgr --help`, `demo --help` and `collect --help` answer at once (well under a second here); the
    subcommands of the LeRobot policy package import LeRobot, which LeRobot's own registration needs."""
    res = run_py(
        "import sys\nfrom lerobot_bgr.cli import build_parser\n"
        "for c in (None, 'demo', 'collect'):\n    build_parser(c).format_help()\n"
        "print(sorted(m for m in ('torch', 'lerobot', 'robosuite') if m in sys.modules))",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


def test_the_console_scripts_own_help_lists_every_subcommand_in_plain_text(capsys):
    from lerobot_bgr.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "lerobot-train" in out
    for name in ("demo", "collect", "teleop", "benchmark", "calibrate", "select-adversarial", "bundle", "check",
                 "value-report"):  # fmt: skip
        assert f"    {name}" in out, name

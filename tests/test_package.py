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
FIRST_PARTY = ("lerobot_bgr", "lerobot_policy_bgr", "lerobot_bgr_envs", "lerobot_bgr_tools")
PACKAGE_DIRS = ("lerobot_bgr", "policies", "envs", "tools")
SOURCES = [p for d in (*PACKAGE_DIRS, "benchmarks", "examples", "tests") for p in (REPO / d).rglob("*.py")]
# the layers, bottom up: a module may import from its own layer and the ones below, never from one above
LAYERS = ("lerobot_bgr", "lerobot_bgr_envs", "lerobot_policy_bgr", "lerobot_bgr_tools")


def _module_name(path: Path) -> str:
    rel = path.relative_to(REPO).with_suffix("")
    parts = rel.parts[1:] if rel.parts[0] in ("policies", "envs", "tools") else rel.parts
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
        if p.parts[len(REPO.parts)] in PACKAGE_DIRS:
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


def test_no_module_imports_from_a_layer_above_its_own():
    """core -> envs -> policies -> tools, every import counted (also those inside functions): the method never
    reaches up to the tasks, the tasks never to the policy types, and only the tools use everything."""
    up = []
    seen = set()
    for p in SOURCES:
        if p.parts[len(REPO.parts)] not in PACKAGE_DIRS:
            continue
        own = LAYERS.index(_module_name(p).split(".")[0])
        seen.add(own)
        for mod, _ in _imports(p, top_level_only=False):
            if LAYERS.index(mod.split(".")[0]) > own:
                up.append(f"{p.relative_to(REPO)} imports {mod}")
    assert not up, up
    assert seen == set(range(len(LAYERS)))  # it saw every layer


def test_no_source_module_is_over_420_lines():
    """Files hold one idea: a source module past 420 lines is split (tests are not counted)."""
    long = {str(p.relative_to(REPO)): n for p in SOURCES if "tests" not in p.parts
            and (n := len(p.read_text().splitlines())) > 420}  # fmt: skip
    assert not long, long


def test_nothing_imports_from_tests_or_edits_sys_path():
    offenders = [str(p.relative_to(REPO)) for p in SOURCES if p.parts[len(REPO.parts)] != "tests"
                 and ("sys.path" in p.read_text() or "from tests" in p.read_text())]  # fmt: skip
    assert not offenders, offenders


def test_tools_read_checkpoint_configs_with_the_policy_types_registered():
    """A ``lerobot-bgr`` tool is its own process: ``PreTrainedConfig.from_pretrained`` there knows no policy type
    until ``lerobot.policies`` is imported (``record-rollouts`` failed so on a diffusion checkpoint). The tools
    read configs through ``factory.policy_config``, which registers them first."""
    tools = REPO / "tools"
    direct = [str(p.relative_to(REPO)) for p in SOURCES if tools in p.parents and p.name != "factory.py"
              and "PreTrainedConfig.from_pretrained(" in p.read_text()]  # fmt: skip
    assert not direct, direct
    ckpt = REPO / "benchmarks/checkpoints/quick/models/bgr_caddy/seed0/base/checkpoints/last/pretrained_model"
    code = f"from lerobot_bgr_tools.factory import policy_config; print(policy_config({str(ckpt)!r}).type)"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0 and res.stdout.split()[-1] == "diffusion", res.stderr[-2000:]


def test_core_does_not_import_lerobot_or_robosuite(tmp_path):
    res = run_py(
        "import sys, lerobot_bgr, lerobot_bgr.synthetic\nprint(sorted(m for m in sys.modules if m.split('.')[0] "
        "in ('lerobot', 'robosuite', 'mujoco')))",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


def _subcommands() -> list[str]:
    from lerobot_bgr_tools.cli import SUBCOMMANDS

    return list(SUBCOMMANDS)


@pytest.mark.parametrize("name", _subcommands())
def test_every_subcommand_has_its_own_help(name, capsys):
    """Each subcommand's module wires its options into the parser, and `lerobot-bgr <name> --help` describes
    every one of them."""
    from lerobot_bgr_tools.cli import SUBCOMMANDS, main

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
    from lerobot_bgr_tools.cli import main

    assert main(["demo", "--episodes", str(episodes), "--out", str(tmp_path)]) == 0
    summary = json.loads((tmp_path / "summary.json").read_text())
    assert set(summary) == {"base", "interval", "bgr_no_skew", "bgr"}
    assert all(s["n_episodes"] == episodes for s in summary.values())
    assert summary["bgr"]["success"] > summary["base"]["success"]
    assert (tmp_path / "demo.png").stat().st_size > 10_000
    out = capsys.readouterr().out
    assert "< threshold" in out and "bgr_no_skew" in out


@pytest.mark.parametrize("name", [None, *_subcommands()])
def test_help_of_the_console_script_and_of_every_subcommand_imports_neither_torch_nor_lerobot(tmp_path, name):
    """`lerobot-bgr --help` and `lerobot-bgr <subcommand> --help` answer at once: building a parser imports no
    torch, LeRobot or robosuite (and so not the LeRobot plugin, whose registration needs LeRobot)."""
    res = run_py(
        "import sys\nfrom lerobot_bgr_tools.cli import build_parser\n"
        f"build_parser({name!r}).format_help()\n"
        "print(sorted(m for m in ('torch', 'lerobot', 'robosuite', 'lerobot_policy_bgr') if m in sys.modules))",
        tmp_path,
    )
    assert res.returncode == 0, res.stderr[-2000:]
    assert res.stdout.strip() == "[]"


def test_calibrates_judge_flag_takes_the_policys_rules_and_refuses_others(capsys):
    """``calibrate --judge`` accepts what ``--policy.judge`` accepts (one table), and names them on a typo."""
    from lerobot_bgr.rules import JUDGE_RULES
    from lerobot_bgr_tools.cli import main

    with pytest.raises(SystemExit) as exc:
        main(["calibrate", "--env", "bgr_caddy", "--base", "x", "--value", "y", "--judge", "befor_grasp"])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'befor_grasp'" in err and all(repr(rule) in err for rule in JUDGE_RULES)


def test_the_console_scripts_own_help_lists_every_subcommand_in_plain_text(capsys):
    from lerobot_bgr_tools.cli import main

    with pytest.raises(SystemExit):
        main(["--help"])
    out = capsys.readouterr().out
    assert "``" not in out and "lerobot-train" in out
    for name in _subcommands():
        assert f"    {name}" in out, name


def test_the_plugins_start_up_hook_filters_one_line_for_bgr_with_paths_and_names_bad_json(tmp_path, caplog):
    """lerobot_policy_bgr.startup.on_lerobot_start, the plugin's one import-time action."""
    import logging

    from lerobot_policy_bgr.startup import ScratchWarningFilter, on_lerobot_start

    def record(name, msg):
        return logging.LogRecord(name, logging.WARNING, "", 0, msg, (), None)

    logger, root = logging.getLogger("lerobot.configs.eval"), logging.getLogger()
    scratch = record("lerobot.configs.eval", "built from scratch")
    factory = record("root", "You are instantiating a policy from scratch and its features are parsed from an env")
    other = record("lerobot.configs.eval", "something else")
    try:
        on_lerobot_start(["--policy.type=bgr", "--policy.base_policy_path=/b"])
        on_lerobot_start(["--policy.type=bgr", "--policy.base_policy_path=/b"])  # again: replaced, not stacked
        assert sum(isinstance(f, ScratchWarningFilter) for f in logger.filters + root.filters) == 2
        assert not logger.filter(scratch) and not root.filter(factory) and logger.filter(other)
        assert root.filter(record("root", "built from scratch"))  # each line on its own logger only
        on_lerobot_start(["--policy.type=diffusion"])  # any other run keeps LeRobot's warnings
        assert logger.filter(scratch) and root.filter(factory)
        probe = record("lerobot.utils.import_utils", "Could not load libtorchcodec.\nFFmpeg version 8: ...\n"
                       "'torchcodec' is installed but cannot be loaded (see the error above). Falling back to 'pyav' "
                       "as a default decoder.")  # fmt: skip
        assert logging.getLogger("lerobot.utils.import_utils").filter(probe)  # kept, but one line
        assert probe.getMessage() == (
            "'torchcodec' is installed but cannot be loaded. Falling back to 'pyav' as a default decoder."
        )
        (tmp_path / "config.json").write_text("{not json")
        with caplog.at_level(logging.ERROR):
            message = on_lerobot_start([f"--policy.path={tmp_path}"])
        assert message and f"{tmp_path / 'config.json'} is not valid JSON" in message and message in caplog.text
        (tmp_path / "config.json").write_text("{}")
        assert on_lerobot_start([f"--policy.path={tmp_path}"]) is None
        assert on_lerobot_start(["--policy.path=/nonexistent"]) is None
    finally:
        on_lerobot_start(sys.argv[1:])


def test_tests_import_modules_not_script_files():
    """What a test exercises is importable code (the benchmarks' studies live in lerobot_bgr_tools.studies), not a
    script loaded by its path."""
    needle = "spec_from_file" + "_location"  # spelt apart so that this file does not count itself
    loaders = [p.name for p in (REPO / "tests").glob("*.py") if needle in p.read_text()]
    assert not loaders, loaders


def test_the_readme_stays_a_users_page():
    """At most 300 lines: results and lab notes go to docs/ and benchmarks/results/."""
    assert len((REPO / "README.md").read_text().splitlines()) <= 300


def _anchor(heading: str) -> str:
    import re

    return re.sub(r"[^\w\- ]", "", heading.strip("# ").strip().lower()).replace(" ", "-")


def test_every_relative_link_in_the_docs_reaches_a_file_and_a_heading():
    """README, docs/ and the lab notes beside the results link to each other: a moved section must not leave a
    dead link behind."""
    import re

    pages = [REPO / "README.md", *(REPO / "docs").glob("*.md"), *(REPO / "benchmarks").rglob("README.md"),
             *(REPO / "envs").glob("*.md")]  # fmt: skip
    dead = []
    for page in pages:
        for target in re.findall(r"\]\(([^)\s]+)\)", page.read_text()):
            if re.match(r"^(https?:|mailto:)", target):
                continue
            path, _, frag = target.partition("#")
            file = (page.parent / path).resolve() if path else page
            if not file.exists():
                dead.append(f"{page.relative_to(REPO)}: {target} (no such file)")
            elif frag and file.suffix == ".md":
                headings = {_anchor(line) for line in file.read_text().splitlines() if line.startswith("#")}
                if frag not in headings:
                    dead.append(f"{page.relative_to(REPO)}: {target} (no such heading)")
    assert not dead, dead

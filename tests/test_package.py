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

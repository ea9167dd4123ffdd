"""Worker pools: results and progress come back, and no worker outlives a killed parent."""

import os
import signal
import subprocess
import sys
import textwrap
import time
from dataclasses import dataclass

import pytest

from lerobot_bgr_tools.workers import spawn_pool


def alive(pid: int) -> bool:
    """Running (a zombie waiting for its reaper counts as gone)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            return f.read().rsplit(")", 1)[1].split()[0] != "Z"
    except FileNotFoundError:
        return False


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="parent-death signals are Linux's")
@pytest.mark.parametrize("how", [signal.SIGKILL, signal.SIGTERM])
def test_workers_exit_when_their_parent_is_killed(tmp_path, how):
    pids = tmp_path / "pids"
    parent = textwrap.dedent(f"""
        import os, time
        from lerobot_bgr_tools.workers import spawn_pool

        def work(path):
            with open(path, "a") as f:
                f.write(f"{{os.getpid()}}\\n")
            time.sleep(120)

        if __name__ == "__main__":
            pool = spawn_pool(2)
            for _ in range(2):
                pool.submit(work, {str(pids)!r})
            time.sleep(120)
    """)
    script = tmp_path / "parent.py"
    script.write_text(parent)
    proc = subprocess.Popen([sys.executable, str(script)], cwd=tmp_path)
    deadline = time.time() + 120
    while time.time() < deadline and (not pids.exists() or len(pids.read_text().split()) < 2):
        time.sleep(0.2)
    workers = [int(p) for p in pids.read_text().split()]
    assert len(workers) == 2 and all(alive(p) for p in workers)
    proc.send_signal(how)
    proc.wait(timeout=30)
    deadline = time.time() + 30
    while time.time() < deadline and any(alive(p) for p in workers):
        time.sleep(0.2)
    left = [p for p in workers if alive(p)]
    for p in left:
        os.kill(p, signal.SIGKILL)
    assert not left, f"workers {left} outlived their parent"


def test_die_with_parent_exits_when_the_parent_is_already_gone():
    """The race prctl's man page warns of: the request comes after the parent died."""
    code = "from lerobot_bgr_tools.workers import die_with_parent; die_with_parent(1); print('still here')"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    if sys.platform.startswith("linux"):
        assert res.returncode == 1 and "still here" not in res.stdout
    else:
        assert res.returncode == 0


def test_die_with_parent_keeps_a_process_whose_parent_lives():
    code = f"from lerobot_bgr_tools.workers import die_with_parent; print(die_with_parent({os.getpid()}))"
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0 and res.stdout.strip() == str(sys.platform.startswith("linux"))


def square_after_init(x):
    return x * x, os.environ.get("BGR_TEST_INIT")


def set_marker(value):
    os.environ["BGR_TEST_INIT"] = value


def test_spawn_pool_runs_the_initializer_and_returns_results():
    with spawn_pool(2, set_marker, ("ready",)) as pool:
        assert [f.result() for f in [pool.submit(square_after_init, i) for i in range(4)]] == [
            (i * i, "ready") for i in range(4)
        ]


@dataclass(frozen=True)
class CountingJob:
    """Stands in for an EvalJob: reports one progress step per start state and returns the states."""

    method: str
    eval_seeds: list
    env_type: str = "bgr_point"
    part: int = 0

    @property
    def key(self):
        return "train", self.method, 0, self.part

    def __call__(self, progress=None):
        for _ in self.eval_seeds:
            progress(1)
        return [s * 10 for s in self.eval_seeds], None


def test_run_jobs_collects_every_jobs_result_and_progress(monkeypatch):
    from lerobot_bgr_tools import benchmark_jobs

    jobs = [CountingJob("base", [1, 2]), CountingJob("bgr", [3], part=1), CountingJob("bgr_no_skew", [4, 5, 6])]
    updates = []
    real_tqdm = __import__("tqdm").tqdm

    class Bar(real_tqdm):
        def update(self, n=1):
            updates.append(n)
            return super().update(n)

    monkeypatch.setattr("tqdm.tqdm", Bar)
    done = benchmark_jobs.run_jobs(jobs, workers=2)
    assert done == {j.key: ([s * 10 for s in j.eval_seeds], None) for j in jobs}
    assert sum(updates) == 6

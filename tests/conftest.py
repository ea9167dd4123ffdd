import os

import pytest
import torch


def pytest_collection_modifyitems(config, items):
    """Tests marked ``full`` run only with ``BGR_FULL_SUITE=1`` (they would put CI past its time limit; what they
    exercise is covered there by lighter tests, named at each)."""
    if os.environ.get("BGR_FULL_SUITE") == "1":
        return
    skip = pytest.mark.skip(reason="a `full` test: BGR_FULL_SUITE=1 runs it")
    for item in items:
        if "full" in item.keywords:
            item.add_marker(skip)


def gaussian_bins(centre_progress, std_bins: float = 1.5, num_bins: int = 50) -> torch.Tensor:
    """A discretised Gaussian value distribution per row, centred at the given progress values."""
    centre = torch.as_tensor(centre_progress, dtype=torch.float32).reshape(-1, 1) * num_bins
    idx = torch.arange(num_bins, dtype=torch.float32) + 0.5
    return torch.softmax(-0.5 * ((idx - centre) / std_bins) ** 2, -1)


@pytest.fixture(scope="session")
def smoke_point_bench(tmp_path_factory, worker_id):
    """The smoke preset's PointGoals demos and trained models (``data/``, ``models/``), made once per test run
    and shared by the xdist workers under a file lock: the benchmark and ablation tests that only need *some*
    trained smoke models copy these instead of each training their own (one training where there were four).
    Read-only: copy ``models/`` into a test's own output before running a benchmark there."""
    from filelock import FileLock

    from lerobot_bgr_tools.benchmark_presets import PRESETS
    from lerobot_bgr_tools.benchmark_training import collect_demos, train_models

    root = tmp_path_factory.getbasetemp()
    if worker_id != "master":
        root = root.parent  # the run's base folder, above each worker's own
    bench = root / "smoke_point_bench"
    with FileLock(str(bench) + ".lock"):
        if not (bench / "done").exists():
            smoke = PRESETS["smoke"]
            train_models(smoke, "bgr_point", collect_demos(smoke, "bgr_point", bench / "data"), bench)
            (bench / "done").touch()
    return bench


def copy_smoke_models(bench, out):
    """``out`` (created) holding a copy of :func:`smoke_point_bench`'s models, for a benchmark run into it."""
    import shutil

    out.mkdir(parents=True, exist_ok=True)
    shutil.copytree(bench / "models", out / "models")
    return out

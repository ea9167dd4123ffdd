"""A stopped benchmark resumes: finished evaluation jobs are kept and reused only where nothing that decides their
episodes changed (lerobot_bgr_tools.job_cache)."""

from __future__ import annotations

import shutil
from dataclasses import replace

import pytest
import torch
from conftest import copy_smoke_models

from lerobot_bgr_tools.benchmark_jobs import EvalJob, JobRunner
from lerobot_bgr_tools.benchmark_presets import PRESETS
from lerobot_bgr_tools.evaluate import EpisodeOutcome
from lerobot_bgr_tools.job_cache import JobCache, job_fingerprint


def _checkpoint(root, name, weights=b"\x00" * 64):
    path = root / name / "pretrained_model"
    path.mkdir(parents=True)
    (path / "model.safetensors").write_bytes(weights)
    (path / "config.json").write_text('{"type": "diffusion"}')
    return path


def _job(tmp_path, **changes):
    base = tmp_path / "base" / "pretrained_model"
    value = tmp_path / "value" / "pretrained_model"
    if not base.exists():
        _checkpoint(tmp_path, "base")
        _checkpoint(tmp_path, "value", b"\x01" * 64)
    job = EvalJob("bgr_point", "test", "bgr", 0, base, value, PRESETS["smoke"], [5, 6], 40, {"progress_ratio": 0.8})
    return replace(job, **changes)


def _result(n=2):
    outcomes = [EpisodeOutcome(seed=s, success=s % 2 == 0, steps=10 + s, policy_steps=9 + s, recoveries=1,
                               trigger_steps=[3], attempt_points=[[0.1, 0.2]]) for s in range(n)]  # fmt: skip
    extra = ([torch.rand(7, 4)], {"k": 8, "sigma": 2.0}, [None])
    return outcomes, extra


def test_a_kept_job_comes_back_as_it_was_stored(tmp_path):
    cache = JobCache(tmp_path / "jobs")
    job = _job(tmp_path)
    assert cache.load(job) is None
    outcomes, extra = _result()
    cache.store(job, (outcomes, extra))
    loaded_outcomes, loaded_extra = JobCache(tmp_path / "jobs").load(job)
    assert [o.to_dict() for o in loaded_outcomes] == [o.to_dict() for o in outcomes]
    assert torch.equal(loaded_extra[0][0], extra[0][0]) and loaded_extra[1:] == extra[1:]
    assert list((tmp_path / "jobs").iterdir()) == [next((tmp_path / "jobs").glob("*.pt"))]  # no temp file left


def test_anything_that_decides_the_episodes_changes_the_fingerprint(tmp_path):
    job = _job(tmp_path)
    same = job_fingerprint(job)
    assert job_fingerprint(_job(tmp_path)) == same
    changed = [
        _job(tmp_path, eval_seeds=[5, 7]),
        _job(tmp_path, method="bgr_no_skew"),
        _job(tmp_path, seed=1),
        _job(tmp_path, horizon=41),
        _job(tmp_path, overrides={"progress_ratio": 0.81}),
        _job(tmp_path, env_fields={"objects": ["pool001_box"]}),
        _job(tmp_path, common_noise=True),
        _job(tmp_path, preset=replace(PRESETS["smoke"], batch_size=1)),
        _job(tmp_path, preset=replace(PRESETS["smoke"], env_options={"bgr_point": {"size": "2"}})),
        _job(tmp_path, variant="train"),
    ]
    assert len({job_fingerprint(j) for j in changed} | {same}) == len(changed) + 1
    # which jobs a run makes (--tasks, --variants, --model-seeds, the episode count) is not what one job does
    selected = replace(PRESETS["smoke"], tasks={"bgr_point": ("train", "test")}, model_seeds=(0, 1), episodes=9)
    assert job_fingerprint(_job(tmp_path, preset=selected)) == same
    # a retrained value head (same path, other weights) is another job; a moved copy of the same models is not
    (job.value / "model.safetensors").write_bytes(b"\x02" * 64)
    assert job_fingerprint(job) != same
    (job.value / "model.safetensors").write_bytes(b"\x01" * 64)
    shutil.copytree(tmp_path / "base", tmp_path / "moved" / "base")
    assert job_fingerprint(replace(job, base=tmp_path / "moved" / "base" / "pretrained_model")) == same


def test_an_entry_for_other_settings_is_not_reused(tmp_path):
    """A file whose recorded fingerprint is not the job's (renamed, or copied from elsewhere) is not trusted."""
    cache = JobCache(tmp_path / "jobs")
    job, other = _job(tmp_path), _job(tmp_path, horizon=99)
    cache.store(other, _result())
    (path_other,) = (tmp_path / "jobs").glob("*.pt")
    path_other.rename(tmp_path / "jobs" / f"{job_fingerprint(job)[:32]}.pt")
    assert cache.load(job) is None and cache.reused == []


def test_an_entry_that_holds_code_is_refused_on_load(tmp_path):
    """Entries are read with weights_only: a pickled object that would run code on load raises instead."""
    cache = JobCache(tmp_path / "jobs")
    job = _job(tmp_path)
    path = tmp_path / "jobs" / f"{job_fingerprint(job)[:32]}.pt"
    path.parent.mkdir()
    torch.save({"fingerprint": job_fingerprint(job), "outcomes": [], "extra": EpisodeOutcome(0, True, 1, 1, 0)}, path)
    with pytest.raises(Exception, match="[Ww]eights only load failed"):
        cache.load(job)


def test_the_runner_runs_only_the_jobs_the_cache_lacks(tmp_path, monkeypatch):
    import lerobot_bgr_tools.benchmark_jobs as jobs_mod

    cache = JobCache(tmp_path / "jobs")
    kept, missing = _job(tmp_path), _job(tmp_path, method="base")
    cache.store(kept, _result(1))
    ran = []

    def fake_run_jobs(jobs, workers, executor, address, on_done):
        ran.extend(j.key for j in jobs)
        results = {j.key: _result(2) for j in jobs}
        for j in jobs:
            on_done(j, results[j.key])
        return results

    monkeypatch.setattr(jobs_mod, "run_jobs", fake_run_jobs)
    done = JobRunner(cache=cache)([kept, missing])
    assert ran == [missing.key] and len(done[kept.key][0]) == 1 and len(done[missing.key][0]) == 2
    assert [r["job"] for r in cache.reused] == ["bgr_point/test/bgr/0/0"]
    assert JobCache(tmp_path / "jobs").load(missing) is not None  # kept as it finished


@pytest.mark.slow
def test_a_stopped_benchmark_resumes_with_the_episodes_of_one_run(tmp_path, smoke_point_bench):
    """A run that lost one finished evaluation (stopped before it was kept) reruns only that one, and its results
    equal an uninterrupted run's field for field; ``resume=False`` reruns every evaluation."""
    from lerobot_bgr_tools.benchmark import benchmark

    preset = replace(PRESETS["smoke"], episodes=4)
    data = smoke_point_bench / "data"
    out = copy_smoke_models(smoke_point_bench, tmp_path / "run")
    first = benchmark(preset, out, preset_name="smoke", workers=1, data_root=data)
    entries = sorted((out / "jobs").glob("*.pt"))
    n_jobs = len(entries)
    assert n_jobs == 2 + 2 + 4  # calibration (2 parts), gate (train and test), the 4 methods on test
    assert first["provenance"]["resumed_jobs"] == []
    entries[0].unlink()
    again = benchmark(preset, out, preset_name="smoke", workers=1, data_root=data)
    assert len(again["provenance"]["resumed_jobs"]) == n_jobs - 1
    assert {r["commit"] for r in again["provenance"]["resumed_jobs"]} == {first["provenance"]["commit"]}
    assert again["episodes"] == first["episodes"] and again["gate"] == first["gate"]
    assert again["calibration"] == first["calibration"]
    fresh = benchmark(preset, out, preset_name="smoke", workers=1, data_root=data, resume=False)
    assert fresh["provenance"]["resumed_jobs"] == [] and fresh["episodes"] == first["episodes"]

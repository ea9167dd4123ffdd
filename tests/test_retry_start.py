"""benchmarks/retry_start.py: attempts split at the recoveries, each one's start against the episode's reset state."""

import numpy as np
import pytest

from lerobot_bgr.telemetry import StepRecord
from lerobot_bgr_tools.studies.retry_start import attempt_rows, summarise


def _records(values, triggered=(), recovering=(), ended=(), grasped=()):
    return [
        StepRecord(
            env_index=0, step=t, value_mean=v, delta_upper_bound=float("nan"), threshold=0.1,
            triggered=t in triggered, recovering=t in recovering or t in triggered,
            recovery_outcome="home" if t in ended else "", grasped=t in grasped,
        )
        for t, v in enumerate(values)
    ]  # fmt: skip


def test_a_retry_starts_after_its_recovery_and_is_measured_from_the_reset_state():
    # steps 0-5 the first attempt (a grasp at 4, cut at 5), 6-8 recovery ending at 8, 9-15 the retry (cut at 14,
    # before any grasp), 15 a recovery step left unfinished at the episode's end
    values = [0.0, 0.1, 0.2, 0.3, 0.4, 0.2, 0, 0, 0, 0.05, 0.06, 0.07, 0.08, 0.09, 0.09, 0]
    recs = _records(values, triggered={5, 14}, recovering={6, 7, 8, 15}, ended={8}, grasped={4, 5})
    states = np.zeros((16, 4))
    states[:, 0] = np.arange(16) * 0.01  # the point moves 1 cm a step
    states[9:, 3] = [0.5, 0.6, 0.6, 0.6, 0.6, 0.6, 0.6]  # a posture dim the recovery did not bring back
    rows = attempt_rows(recs, states, posture_dims=[2, 3], position_dims=[0, 1], look=3)
    assert [r["start_step"] for r in rows] == [0, 9]
    first, retry = rows
    assert first["posture_offset"] == 0.0 and retry["posture_offset"] == pytest.approx(0.5)
    assert first["value_at_start"] == 0.0 and retry["value_at_start"] == 0.05
    assert first["value_rise"] == pytest.approx(0.3) and retry["value_rise"] == pytest.approx(0.03)
    assert first["moved"] == pytest.approx(0.03) and retry["moved"] == pytest.approx(0.03)
    assert (first["cut"], first["cut_before_grasp"], first["steps"]) == (True, False, 6)
    assert (retry["cut"], retry["cut_before_grasp"], retry["steps"]) == (True, True, 6)
    world = np.zeros((16, 3))
    world[7:] = [0.03, 0.04, 0.0]  # the first attempt left the block 5 cm from where the episode began
    moved = attempt_rows(recs, states, posture_dims=[2, 3], position_dims=[0, 1], look=3, world=world)
    assert [r["world_moved"] for r in moved] == [0.0, pytest.approx(0.05)]
    assert summarise(moved)["retry"]["world_moved"]["mean"] == pytest.approx(0.05)
    assert "world_moved" not in first
    s = summarise(rows)
    assert s["first"]["attempts"] == 1 and s["retry"]["cut_before_grasp"] == 1
    assert s["retry"]["posture_offset"]["mean"] == pytest.approx(0.5)


def test_an_attempt_too_short_to_look_over_has_no_rise_and_mismatched_inputs_are_refused():
    recs = _records([0.0, 0.1, 0.0, 0.0, 0.05], triggered={1}, recovering={2}, ended={3})
    rows = attempt_rows(recs, np.zeros((5, 2)), posture_dims=[1], position_dims=[0], look=3)
    assert [r["start_step"] for r in rows] == [0, 4]
    assert all("value_rise" not in r for r in rows)  # cut after 2 steps; the retry has 1 step left
    assert "rise" not in str(summarise(rows)["first"].keys())
    with pytest.raises(ValueError, match="not one episode"):
        attempt_rows(recs, np.zeros((4, 2)), posture_dims=[1], position_dims=[0], look=3)

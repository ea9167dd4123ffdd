"""benchmarks/grasp_replay.py: the grasp step, the command-to-position lag and the per-rule counts it replays."""

from argparse import Namespace
from pathlib import Path

import numpy as np
import pytest
import torch

ROOT = Path(__file__).resolve().parents[1]


def _script():
    from lerobot_bgr_tools.studies import grasp_replay

    return grasp_replay


def test_grasp_step_and_lag_are_the_step_loops_own():
    gr = _script()
    acts = np.array([[0.0, 0, 0, -1.0], [0.1, 0, 0, -0.9], [0.2, 0, 0, 0.5], [0.2, 0, 0, 1.0]])
    states = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.1, 0, 0], [0.1, 0, 0]])  # follows a step late, then held
    args = Namespace(gripper_dim=-1, gripper_open=-1.0, grasp_threshold=1.0, position_dims=[0, 1, 2])
    grasped, lag = gr.attempt(acts, states, args)
    assert grasped.tolist() == [False, False, False, True]  # -0.9 is still open; 0.5 (step 2) is 1.5 from it
    np.testing.assert_allclose(lag, [0.0, 0.0, 0.0, 0.1])  # the largest lag so far, as the loop judges it
    assert not gr.attempt(acts, states, Namespace(**{**vars(args), "grasp_threshold": 2.5}))[0].any()
    # "open" is the configured command, not the episode's first one (a rollout may start half closed)
    opened_high = gr.attempt(acts, states, Namespace(**{**vars(args), "gripper_open": 1.0}))[0]
    assert opened_high.tolist() == [False, True, True, True]
    held = states.copy()
    held[3] = 0.0  # falls back: the lag at 3 is 0.2, and it stays the largest after
    assert gr.attempt(np.vstack([acts, acts[-1:]]), np.vstack([held, held[-1:]]), args)[1][-1] == pytest.approx(0.2)


def test_before_grasp_judges_only_up_to_the_grasp_and_the_summary_counts_rules():
    """A trace whose value collapses late triggers under ``always`` only when the grasp came first."""
    gr = _script()
    T, B = 40, 50
    calm = torch.zeros(T, B)
    calm[torch.arange(T), torch.arange(T)] = 1.0  # V rises one bin (0.02) per step, twice the expected pace
    trace = calm.clone()
    trace[30:] = 0.0
    trace[30:, 0] = 1.0  # V falls to 0 at step 30
    monitor = {"expected_progress_per_step": 0.01, "k": 5, "n_std": 2.0, "progress_ratio": 1.0, "num_bins": B}
    args = Namespace(
        gripper_dim=-1, gripper_open=-1.0, grasp_threshold=1.0, position_dims=[0, 1, 2], obstruction_lag=[0.1]
    )
    states = np.zeros((T, 3))
    early, late = np.zeros((T, 4)), np.zeros((T, 4))
    early[:, 3], late[:, 3] = -1.0, -1.0
    early[10:, 3] = 1.0  # grasped at step 10
    late[35:, 3] = 1.0  # grasps only after the collapse
    late[:, 0] = 0.2  # commanded 0.2 away, held at 0: lag 0.2
    a, b = gr.replay(calm, early, states, monitor, args), gr.replay(trace, early, states, monitor, args)
    assert a["always"] is None and b["always"] is not None and b["before_grasp"] is None
    c = gr.replay(trace, late, states, monitor, args)
    assert c["always"] == c["before_grasp"] is not None and not c["trigger"]["grasped"]
    assert c["trigger"]["lag"] == pytest.approx(0.2) and b["trigger"]["grasped"] and b["trigger"]["lag"] == 0.0
    # after the grasp only a held-back robot is judged: b follows its commands (lag 0), c lags 0.2
    assert b["before_grasp_or_obstructed@0.1"] is None and c["before_grasp_or_obstructed@0.1"] == c["always"]
    held = early.copy()
    held[:, 0] = 0.2  # grasped at 10, then held back: judged after the grasp again
    d = gr.replay(trace, held, states, monitor, args)
    assert d["before_grasp"] is None and d["before_grasp_or_obstructed@0.1"] == d["always"] is not None
    rows = [b | {"success": True, "onset": None}, c | {"success": False, "onset": 20}]
    s = gr.summarise(rows, [0.1, 0.3])
    assert s["always"]["successes_cut"] == 1 and s["before_grasp"]["successes_cut"] == 0
    assert s["always"]["caught_after_onset"] == s["before_grasp"]["caught_after_onset"] == 1
    assert s["triggers_flagged"]["remembered_by_before_grasp"] == 1
    assert s["triggers_flagged"]["remembered_by_obstructed"] == {"0.1": 1, "0.3": 0}
    assert s["triggers_unflagged"]["remembered_by_before_grasp"] == 0  # it had grasped

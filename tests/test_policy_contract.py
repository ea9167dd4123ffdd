"""LeRobot's policy contract (the checks of LeRobot v0.6.1's tests/policies/test_policies.py, which the wheel
does not ship) for ``bgr`` and ``bgr_value``, and the saved config's version."""

import inspect
import json

import pytest
import torch
from lerobot.configs.types import FeatureType, PolicyFeature
from lerobot.policies.factory import get_policy_class, make_policy_config

POLICIES = ("bgr", "bgr_value")


def dummy_features():
    """LeRobot's dummy dataset: a 6-D joint action and state (SO-100 motor names) and one 84x84 camera."""
    inputs = {
        "observation.images.laptop": PolicyFeature(type=FeatureType.VISUAL, shape=(3, 84, 84)),
        "observation.state": PolicyFeature(type=FeatureType.STATE, shape=(6,)),
    }
    return inputs, {"action": PolicyFeature(type=FeatureType.ACTION, shape=(6,))}


def make(name: str):
    cfg = make_policy_config(name, device="cpu")
    cfg.input_features, cfg.output_features = dummy_features()
    return get_policy_class(name), cfg


@pytest.mark.parametrize("name", POLICIES)
def test_policy_class_is_found_through_the_config_annotation(name):
    policy_cls = get_policy_class(name)
    cfg = make_policy_config(name)
    assert policy_cls.name == name
    assert issubclass(cfg.__class__, inspect.signature(policy_cls.__init__).parameters["config"].annotation)


@pytest.mark.parametrize("name", POLICIES)
def test_built_from_features_alone_and_saved_and_loaded(name, tmp_path):
    policy_cls, cfg = make(name)
    policy = policy_cls(cfg)
    policy.save_pretrained(tmp_path / name)
    loaded = policy_cls.from_pretrained(tmp_path / name, config=cfg)
    torch.testing.assert_close(list(policy.parameters()), list(loaded.parameters()), rtol=0, atol=0)


def test_bgr_without_trained_sub_policies_refuses_to_act(tmp_path):
    policy_cls, cfg = make("bgr")
    policy = policy_cls(cfg)
    assert not policy.ready
    batch = {"observation.state": torch.zeros(1, 6), "observation.images.laptop": torch.zeros(1, 3, 84, 84)}
    with pytest.raises(RuntimeError, match="built without trained sub-policies"):
        policy.select_action(batch)
    policy.save_pretrained(tmp_path / "bgr")
    saved = json.loads((tmp_path / "bgr" / "config.json").read_text())
    assert saved["config_version"] == 3 and saved["action_space"]["type"] == "absolute_ee"
    assert saved["base"]["type"] == "diffusion"
    assert not policy_cls.from_pretrained(tmp_path / "bgr").ready

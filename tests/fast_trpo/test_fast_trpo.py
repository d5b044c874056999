"""perp's TRPO update (``update = "fast"``, perp_cli/fast_trpo/) against sb3-contrib's
own ``TRPO.train``, on the same real rollouts of the twin ring, the same weights, optimizer
state and random streams; and the fast update as a training setting with its own id."""

from __future__ import annotations

import copy
import warnings

import numpy as np
import pytest
import torch

from perp_cli.config import ScenarioConfig


def _models(action: str, **env_kwargs):
    """An sb3-contrib TRPO with one real rollout in its buffer, and a FastTRPO holding a
    copy of everything it holds."""
    from sb3_contrib import TRPO
    from stable_baselines3.common.callbacks import BaseCallback

    from perp_cli.fast_trpo import FastTRPO
    from perp_cli.twin import TwinVecEnv

    warnings.filterwarnings("ignore", message="You have specified a mini-batch size")
    torch.set_num_threads(1)
    venv = TwinVecEnv(
        4, hold_length=5, warmup_steps=300, horizon=400, action=action,
        scenario=ScenarioConfig(), **env_kwargs,
    )  # fmt: skip
    venv.seed(3)
    kwargs = {
        "n_steps": 100, "batch_size": 128, "seed": 0, "device": "cpu",
        "policy_kwargs": {"net_arch": [64, 64], "activation_fn": torch.nn.Tanh},
    }  # fmt: skip
    reference = TRPO("MlpPolicy", venv, **kwargs)
    reference.learn(2 * 100 * 4)  # two real updates: the critic's Adam state is not empty

    class _Nothing(BaseCallback):
        def _on_step(self) -> bool:
            return True

    callback = _Nothing()
    callback.init_callback(reference)
    reference.collect_rollouts(venv, callback, reference.rollout_buffer, 100)
    fast = FastTRPO("MlpPolicy", venv, **kwargs)
    fast.set_logger(reference.logger)
    fast.policy.load_state_dict(reference.policy.state_dict())
    # A deep copy: load_state_dict would share the moment tensors the reference updates.
    fast.policy.optimizer.load_state_dict(copy.deepcopy(reference.policy.optimizer.state_dict()))
    fast.rollout_buffer = copy.deepcopy(reference.rollout_buffer)
    return reference, fast


def _one_update_each(reference, fast):
    """Both updates from the same numpy and torch random states; each parameter's step."""
    before = [p.detach().clone() for p in reference.policy.parameters()]
    numpy_state, torch_state = np.random.get_state(), torch.get_rng_state()
    reference.train()
    np.random.set_state(numpy_state)
    torch.set_rng_state(torch_state)
    fast.train()
    return [
        (name, p_ref - p0, p_fast - p0)
        for (name, p_ref), p_fast, p0 in zip(
            reference.policy.named_parameters(), fast.policy.parameters(), before, strict=True
        )
    ]


@pytest.mark.parametrize(
    ("action", "env_kwargs"),
    [
        ("pcp", {}),
        # A Gaussian policy: the residual on a constant base advice (a stand-in base policy).
        ("residual", {"base_policy": lambda state: 8.0}),
    ],
    ids=["categorical", "gaussian"],
)
def test_fast_update_takes_sb3_contribs_step(action, env_kwargs):
    reference, fast = _models(action, **env_kwargs)
    steps = _one_update_each(reference, fast)
    for name, step_ref, step_fast in steps:
        scale = float(step_ref.detach().abs().max())
        assert scale > 0, f"{name} did not move: the comparison would be empty"
        # float32 sums in another order: the same step to well under a thousandth of it.
        assert float((step_fast - step_ref).detach().abs().max()) <= 1e-3 * scale, name
    # The critic's optimizer state comes back in sb3-contrib's layout and values.
    ref_state = reference.policy.optimizer.state_dict()["state"]
    fast_state = fast.policy.optimizer.state_dict()["state"]
    assert ref_state.keys() == fast_state.keys()
    for key, state in ref_state.items():
        assert float(state["step"]) == float(fast_state[key]["step"])
        np.testing.assert_allclose(fast_state[key]["exp_avg"], state["exp_avg"], atol=1e-6)


def test_the_critics_tanh_is_float32_rounding_of_the_exact_one():
    from perp_cli.fast_trpo.critic import _tanh

    x = np.concatenate([np.linspace(-12, 12, 100_001), [0.0, -0.0, 1e-30, -1e-8, 3e-4]])
    x = x.astype(np.float32)
    y = x.copy()
    _tanh(y)
    exact = np.tanh(x.astype(np.float64))
    ulp = np.spacing(np.maximum(np.abs(exact), 1e-38).astype(np.float32)).astype(np.float64)
    assert np.max(np.abs(y - exact) / ulp) <= 0.51


def test_fast_update_refuses_what_it_does_not_compute():
    _, fast = _models("pcp")
    fast.sub_sampling_factor = 2
    with pytest.raises(ValueError, match="sub_sampling_factor"):
        fast.train()


def test_train_pcp_with_the_fast_update_is_its_own_artifact(make_run, tmp_path):
    from perp_cli.policies import pcp as pcp_policy
    from perp_cli.stages import train_pcp

    quick = ["pcp.iterations=3", "pcp.backend=twin", "pcp.twin_rings=4"]
    default = make_run(*quick)
    fast = make_run(*quick, "pcp.update=fast")
    config = train_pcp.pcp_config(fast, 20)
    assert config["pcp"]["update"] == "fast" and config["fast_trpo_code"] >= 1
    assert "update" not in train_pcp.pcp_config(default, 20)["pcp"]
    assert train_pcp.pcp_id(fast, 20) != train_pcp.pcp_id(default, 20)

    artifact = train_pcp.train_pcp(fast, 20)
    assert artifact.manifest.metrics["update"] == "fast"
    first = artifact.file("model.zip").read_bytes()
    # Trained again from scratch in another store: the same bytes.
    again = train_pcp.train_pcp(make_run(*quick, "pcp.update=fast", root=tmp_path / "again"), 20)
    assert again.file("model.zip").read_bytes() == first
    advisor = pcp_policy.load(again)  # loads as an sb3-contrib TRPO: the same zip format
    assert 0 <= advisor.action(np.array([0.2, 0.2, 0.1], dtype=np.float32)) < 18

"""The authors' released PCPs as frozen advisors, on SYNTHETIC checkpoints of the same format.

The real release (shared/reference/pcp) has no licence and is never read by the suite; the
checkpoints here are written by the tests with ``torch.save`` in the release's layout.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch")

from perp_cli.config import ScenarioConfig  # noqa: E402 (after the importorskip)
from perp_cli.errors import ArtifactError, UserError  # noqa: E402
from perp_cli.policies import authors  # noqa: E402


def _net(seed: int = 0, scale: float = 1.0) -> dict:
    """A state dict shaped like the release's: the policy head and a value head."""
    gen = torch.Generator().manual_seed(seed)
    shapes = {**authors.LAYER_SHAPES}
    shapes |= {
        f"v_head.{name}": shape
        for name, shape in (
            ("0.weight", (64, 3)),
            ("0.bias", (64,)),
            ("2.weight", (64, 64)),
            ("2.bias", (64,)),
            ("4.weight", (1, 64)),
            ("4.bias", (1,)),
        )
    }
    return {name: torch.randn(shape, generator=gen) * scale for name, shape in shapes.items()}


def _write(path: Path, net: dict | None = None, step: int = 1000) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    torch.save({"step": step, "net": net if net is not None else _net(), "opt": {}}, path)
    return path


def _one_line(exc: pytest.ExceptionInfo, *fragments: str) -> str:
    message = str(exc.value)
    assert "\n" not in message and message.endswith(".")
    for fragment in fragments:
        assert fragment in message
    return message


# --------------------------------------------------------------------------- the release


def test_find_release_maps_each_hold_length_to_its_last_checkpoint(tmp_path):
    for n in (5, 40, 100):  # 100 is the last, though "model-40" sorts after it as text
        _write(tmp_path / "hc_1" / f"model-{n}.pth", step=n)
    _write(tmp_path / "hc_20" / "model-3.pth")
    (tmp_path / "hc_20" / "config.yaml").write_text("hc_param: 20\n")
    (tmp_path / "notes").mkdir()
    (tmp_path / "hc_7.txt").write_text("not a folder")
    assert authors.find_release(tmp_path) == {
        1: tmp_path / "hc_1" / "model-100.pth",
        20: tmp_path / "hc_20" / "model-3.pth",
    }


def test_a_directory_without_the_layout_is_one_sentence(tmp_path):
    with pytest.raises(UserError) as caught:
        authors.find_release(tmp_path / "missing")
    _one_line(caught, "missing", "hc_<hold length>")
    (tmp_path / "model-1.pth").write_bytes(b"")
    with pytest.raises(UserError) as caught:
        authors.find_release(tmp_path)
    _one_line(caught, str(tmp_path), "model-<N>.pth")
    (tmp_path / "hc_10").mkdir()
    (tmp_path / "hc_10" / "model-final.pth").write_bytes(b"")
    with pytest.raises(UserError) as caught:
        authors.find_release(tmp_path)
    _one_line(caught, "hc_10", "no model-<N>.pth")


# --------------------------------------------------------------------------- checkpoints


def test_read_checkpoint_returns_the_policy_head_as_float32_arrays(tmp_path):
    net = _net(3)
    weights = authors.read_checkpoint(_write(tmp_path / "model-1.pth", net))
    assert list(weights) == list(authors.LAYER_SHAPES)
    for name, value in weights.items():
        assert isinstance(value, np.ndarray) and value.dtype == np.float32
        np.testing.assert_array_equal(value, net[name].numpy())


@pytest.mark.parametrize(
    ("spoil", "named"),
    [
        (lambda net: net.pop("p_head.2.bias"), "has no p_head.2.bias"),
        (lambda net: net.update({"p_head.4.weight": torch.zeros(17, 64)}), "(17, 64)"),
        (lambda net: net.update({"p_head.0.bias": torch.full((64,), float("nan"))}), "finite"),
        (lambda net: net.update({"p_head.0.weight": [[0.0] * 3] * 64}), "not an array"),
    ],
)
def test_an_unexpected_checkpoint_names_the_file_and_the_fault(tmp_path, spoil, named):
    net = _net()
    spoil(net)
    path = _write(tmp_path / "model-2.pth", net)
    with pytest.raises(UserError) as caught:
        authors.read_checkpoint(path)
    _one_line(caught, str(path), named)


class _Payload:
    """Not a tensor: a weights-only load must refuse it rather than unpickle it."""


@pytest.mark.parametrize(
    ("content", "named"),
    [
        (b"\x00garbage, not a checkpoint" * 10, "not a readable PyTorch checkpoint"),
        (torch.zeros(3), "under 'net'"),
        ({"step": 1, "net": _Payload(), "opt": {}}, "not a readable PyTorch checkpoint"),
    ],
)
def test_a_corrupt_file_is_a_user_error_without_traceback(tmp_path, content, named):
    path = tmp_path / "model-9.pth"
    if isinstance(content, bytes):
        path.write_bytes(content)
    else:
        torch.save(content, path)
    with pytest.raises(UserError) as caught:
        authors.read_checkpoint(path)
    _one_line(caught, str(path), named)
    error = caught.value
    assert error.__cause__ is None and (error.__context__ is None or error.__suppress_context__)


def test_saved_weights_load_back_and_are_the_same_bytes_every_time(tmp_path):
    weights = authors.read_checkpoint(_write(tmp_path / "model-1.pth"))
    first, second = tmp_path / "a.npz", tmp_path / "b.npz"
    authors.save_weights(weights, first)
    authors.save_weights(weights, second)
    assert first.read_bytes() == second.read_bytes()
    back = authors.load_weights(first)
    assert list(back) == list(weights)
    for name in weights:
        np.testing.assert_array_equal(back[name], weights[name])
    first.write_bytes(b"PK\x03\x04 truncated")
    with pytest.raises(UserError) as caught:
        authors.load_weights(first)
    _one_line(caught, str(first))


def test_a_corrupt_artifact_copy_is_an_artifact_error_naming_it(tmp_path):
    class Artifact:
        kind, id, config = "pcp", "pcp-d20-authors-0123456789ab", {"delta": 20}

        def file(self, name):
            return tmp_path / name

    (tmp_path / authors.WEIGHTS_FILE).write_bytes(b"not an npz")
    with pytest.raises(ArtifactError) as caught:
        authors.load(Artifact(), ScenarioConfig())
    _one_line(caught, "pcp-d20-authors-0123456789ab", authors.WEIGHTS_FILE, "import-pcp")


# --------------------------------------------------------------------------- the advisor


def _advisor(tmp_path, seed=None, sample=True, scale=1.0, **kwargs):
    weights = authors.read_checkpoint(_write(tmp_path / "model-1.pth", _net(1, scale)))
    geometry = {"v_max": 35.0, "circumference": 640.0, "ego_min_gap": 0.1} | kwargs
    return authors.AuthorsPCPAdvisor(weights, sample=sample, seed=seed, **geometry), weights


def test_the_observation_is_the_authors_from_perps_state(tmp_path):
    advisor, weights = _advisor(tmp_path)
    # v_ego 7 m/s, v_leader 8.75 m/s, headway 20 m → getLeader's gap 19.9 m.
    state = np.array([7 / 35, 8.75 / 35, 20 / 640], np.float32)
    expected = [7 / 35 * 2 - 1, 8.75 / 35 * 2 - 1, 19.9 / 654 * 2 - 1]
    np.testing.assert_allclose(advisor.observation(state), expected, atol=1e-6)
    # A headway under the ego's minGap is a gap below 0, clipped to the bottom.
    assert advisor.observation(np.array([0.0, 0.0, 0.05 / 640]))[2] == -1.0
    # perp's own scales come out: a 30 m/s cap and a 500 m ring, the authors' 35 and 654 stay.
    other, _ = _advisor(tmp_path, v_max=30.0, circumference=500.0, ego_min_gap=0.0)
    np.testing.assert_allclose(
        other.observation(np.array([0.5, 1.0, 0.1])),
        [15 / 35 * 2 - 1, 30 / 35 * 2 - 1, 50 / 654 * 2 - 1],
        atol=1e-6,
    )
    # The logits are the release's network: Linear–Tanh–Linear–Tanh–Linear.
    head = torch.nn.Sequential(torch.nn.Linear(3, 64), torch.nn.Tanh(), torch.nn.Linear(64, 64),
                               torch.nn.Tanh(), torch.nn.Linear(64, 18))  # fmt: skip
    head.load_state_dict(
        {k.removeprefix("p_head."): torch.from_numpy(v) for k, v in weights.items()}
    )
    with torch.no_grad():
        want = head(torch.tensor(expected, dtype=torch.float32)).numpy()
    np.testing.assert_allclose(advisor.logits(state), want, rtol=1e-5, atol=1e-5)


def test_argmax_is_deterministic_and_sampling_is_seeded(tmp_path):
    states = np.random.default_rng(0).uniform(0, 0.3, (200, 3))
    greedy, _ = _advisor(tmp_path, sample=False, scale=0.1)
    assert [greedy.action(s) for s in states] == [int(np.argmax(greedy.logits(s))) for s in states]
    assert greedy(states[0]) == pytest.approx(greedy.action(states[0]) * 35 / 17)

    def draws(seed):
        advisor, _ = _advisor(tmp_path, seed=seed, scale=0.1)
        return [advisor.action(s) for s in states]

    assert draws(5) == draws(5)
    assert draws(5) != draws(6)
    # The draws follow softmax(logits): near-flat logits (scale 0.1) give many levels.
    advisor, _ = _advisor(tmp_path, seed=1, scale=0.1)
    state = states[0]
    logits = advisor.logits(state).astype(np.float64)
    p = np.exp(logits - logits.max())
    counts = np.bincount([advisor.action(state) for _ in range(5000)], minlength=18)
    np.testing.assert_allclose(counts / 5000, p / p.sum(), atol=0.02)


@pytest.mark.sumo
def test_a_short_rollout_on_the_ring_with_the_advisor(tmp_path, monkeypatch):
    import gymnasium

    from perp_cli.sim import ENV_ID

    monkeypatch.setenv("PERP_CACHE", str(tmp_path / "cache"))
    scenario = ScenarioConfig()
    weights = authors.read_checkpoint(_write(tmp_path / "model-1.pth"))
    advisor = authors.AuthorsPCPAdvisor.for_scenario(weights, scenario, seed=0)
    env = gymnasium.make(ENV_ID, hold_length=10, warmup_steps=300, horizon=100,
                         action="pcp", record="all", scenario=scenario)  # fmt: skip
    try:
        obs, _ = env.reset(seed=0)
        done, advice = False, []
        while not done:
            action = advisor.action(obs)
            obs, _, terminated, truncated, info = env.step(action)
            advice.append(info["advised_speed"])
            done = terminated or truncated
    finally:
        env.close()
    assert len(advice) == 10 or terminated
    assert all(0.0 <= a <= 35.0 for a in advice)
    assert info["metrics"]["avg_speed"] >= 0.0

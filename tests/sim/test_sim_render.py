"""Several RingEnvs in one process (libsumo's one, TraCI's beyond it) and what ``render``
shows, on the real SUMO with short horizons; the frame drawing itself without SUMO."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from perp_cli.errors import UserError
from perp_cli.report.figures import SPEED_COLORMAP
from perp_cli.sim import RingEnv
from perp_cli.sim import sumo as sumo_module
from perp_cli.viz import ring as drawing

L = 640.0


@pytest.fixture(scope="module", autouse=True)
def _private_cache(private_sumo_cache):
    yield


ACTIONS = [4, 9, 2, 17, 0, 6, 4, 4, 3, 5]
KWARGS = {"hold_length": 10, "warmup_steps": 150, "horizon": 100, "record": "all"}


def _start(env, seed):
    obs, _ = env.reset(seed=seed)
    return [obs]


def _finish(observations, info):
    return np.array(observations), info["metrics"]


# --------------------------------------------------------------------------- several envs


@pytest.mark.sumo
def test_several_envs_in_one_process_run_independent_simulations(ring):
    # The references: each seed alone, one after the other, on libsumo.
    solo = ring(**KWARGS)
    reference = {}
    for seed in (1, 2):
        observations = _start(solo, seed)
        for action in ACTIONS:
            obs, _, terminated, truncated, info = solo.step(action)
            observations.append(obs)
        assert truncated and not terminated
        reference[seed] = _finish(observations, info)
    assert not np.array_equal(reference[1][0], reference[2][0])

    # Three open at once, stepped in turn: the solo env keeps libsumo, the others get TraCI.
    envs = {"a": (solo, 2), "b": (ring(**KWARGS), 1), "c": (ring(**KWARGS), 2)}
    runs = {name: _start(env, seed) for name, (env, seed) in envs.items()}
    infos = {}
    for action in ACTIONS:
        for name, (env, _) in envs.items():
            obs, _, _, _, infos[name] = env.step(action)
            runs[name].append(obs)
    assert [env.backend for env, _ in envs.values()] == ["libsumo", "traci", "traci"]
    for name, (_, seed) in envs.items():
        observations, metrics = _finish(runs[name], infos[name])
        np.testing.assert_array_equal(observations, reference[seed][0])
        # every metric the same: the fleet's speeds and the per-arc CO2 read over TraCI too
        assert metrics == reference[seed][1]

    # Closing the libsumo env frees it for the next one; the TraCI ones run on.
    solo.close()
    later = ring(**KWARGS)
    later.reset(seed=1)
    assert later.backend == "libsumo"
    envs["b"][0].reset(seed=1)
    np.testing.assert_array_equal(envs["b"][0].step(4)[0], later.step(4)[0])


# --------------------------------------------------------------------------- rgb_array


@pytest.mark.sumo
def test_rgb_array_frames_are_one_shape_and_draw_every_car_by_its_speed(ring, monkeypatch):
    env = ring(hold_length=10, warmup_steps=300, horizon=100, render_mode="rgb_array")
    with pytest.raises(UserError, match="reset"):
        env.render()
    env.reset(seed=3)
    first = env.render()
    _, _, _, _, info = env.step(4)
    second = env.render()
    assert first.shape == second.shape == drawing.FRAME_SHAPE
    assert first.dtype == second.dtype == np.uint8
    assert not np.array_equal(first, second)  # the cars moved
    positions, speeds = env.ring_positions(), env.fleet_speeds()
    scale = env.scenario.lane_speed_limit
    for position, speed in zip(positions, speeds, strict=True):
        x, y = drawing.car_pixel(position, L)
        assert tuple(second[y, x]) == drawing.speed_colour(speed, scale)
    # The advised car is ringed in black, its advice and its driver's command beside it.
    x, y = drawing.car_pixel(positions[0], L)
    assert tuple(second[y, x + drawing._EGO_RADIUS - 1]) == drawing._INK
    frame = drawing.RingFrame(
        positions, speeds, 0, L, scale,
        advised_speed=info["advised_speed"], driver_speed=info["driver_speed"],
    )  # fmt: skip
    label = drawing.ego_label(frame)
    assert f"advice {info['advised_speed']:.1f} m/s" in label
    assert f"driver {info['driver_speed']:.1f} m/s" in label
    # Its colour scale is the lane's limit, and the colour bar says so (a replay's is not).
    drawn = []
    monkeypatch.setattr(drawing, "draw_ring", lambda frame: drawn.append(frame) or second)
    env.render()
    assert drawn[0].speed_scale == scale and drawn[0].scale_label == "(the lane's limit)"


def test_speeds_are_coloured_as_in_the_time_space_diagrams():
    assert drawing.SPEED_COLORMAP == SPEED_COLORMAP
    stopped, free = drawing.speed_colour(0.0, 10.0), drawing.speed_colour(10.0, 10.0)
    assert stopped[0] > stopped[1] and free[1] > free[0]  # red, then green
    assert drawing.speed_colour(25.0, 10.0) == free  # clipped at the scale


def test_the_replays_and_renders_colour_scales_are_each_labelled():
    """A replay's top is its rollout's fastest speed (the time–space diagram's), render()'s
    the lane's limit: the colour bar names which, under the number."""
    from perp_cli.viz import replay

    steps = np.arange(3)
    speeds = np.array([[2.0, 12.0], [3.0, 11.0], [4.0, 10.0]])
    trajectory = replay.Trajectory(
        "eval-d20-0123456789ab", "pcp", 20, 0, steps, np.zeros_like(speeds), speeds, 0, L, 0.1
    )
    frames = list(replay.frames(trajectory))
    assert len(frames) == 3
    kwargs = dict(positions=np.array([0.0, 100.0]), speeds=np.array([5.0, 6.0]), ego_index=0)
    labelled = drawing.RingFrame(**kwargs, circumference=L, speed_scale=12.0,
                                 scale_label="(the rollout's fastest)")  # fmt: skip
    bare = drawing.RingFrame(**kwargs, circumference=L, speed_scale=12.0)
    with_label, without = drawing.draw_ring(labelled), drawing.draw_ring(bare)
    differs = np.argwhere((with_label != without).any(axis=2))
    assert differs.size  # the label is drawn, beside the colour bar's top (y 200, x 452+)
    assert differs[:, 0].min() >= 200 and differs[:, 0].max() <= 230
    assert differs[:, 1].min() >= drawing._PANEL_X
    # The replay's first frame is that labelled frame: scale 12, its rollout's fastest.
    expected = replace(
        labelled,
        positions=trajectory.positions[0],
        speeds=speeds[0],
        time_s=0.0,
        title=f"PCP, δ = 20, rollout 0 of {trajectory.eval_id}",
        note=replay.NO_ADVICE_NOTE,
        advice_recorded=False,
    )
    assert np.array_equal(np.asarray(frames[0]), drawing.draw_ring(expected))


def test_a_replay_frame_says_the_advice_was_not_stored():
    frame = drawing.RingFrame(
        np.array([0.0, 100.0]), np.array([5.0, 6.0]), 0, L, 10.0, advice_recorded=False
    )
    assert drawing.ego_label(frame) == "advised car: 5.0 m/s"
    assert drawing.draw_ring(frame).shape == drawing.FRAME_SHAPE


# --------------------------------------------------------------------------- human


@pytest.mark.sumo
def test_human_mode_runs_in_sumo_gui(ring, display):
    env = ring(hold_length=5, warmup_steps=30, horizon=20, render_mode="human")
    env.reset(seed=0)
    env.step(4)
    assert env.backend == "traci" and env.render() is None


def test_human_mode_without_a_display_is_one_sentence(monkeypatch):
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    monkeypatch.setattr(sumo_module.sys, "platform", "linux")
    with pytest.raises(UserError, match=r"no display.*rgb_array"):
        RingEnv(render_mode="human")


def test_human_mode_without_sumo_gui_is_one_sentence(monkeypatch):
    import sumolib

    monkeypatch.setattr(sumolib, "checkBinary", lambda name, bindir=None: name)
    monkeypatch.setattr(sumo_module.shutil, "which", lambda name: None)
    with pytest.raises(UserError, match="sumo-gui, which is not installed"):
        RingEnv(render_mode="human")


def test_an_unknown_render_mode_is_one_sentence():
    with pytest.raises(UserError, match="render_mode 'video'"):
        RingEnv(render_mode="video")

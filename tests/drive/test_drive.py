"""``perp drive``: a person at the wheel in a real headless browser (Debian's chromium through
selenium, as the HTML report's test), the drive stored as a ``drive`` artifact however it
ends, one car per server, the sentences for bad input; and the reading side
(``perp train-dti --drives``, ``perp report --drive``)."""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd
import pytest
from typer.testing import CliRunner

from perp_cli.cli import app

REPO = Path(__file__).resolve().parents[2]
PAPER_CONFIG = REPO / "experiments" / "results" / "paper" / "config.toml"
runner = CliRunner()
pytestmark = pytest.mark.sumo


# --------------------------------------------------------------------------- helpers


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _serve(root: Path, *argv: str) -> tuple[subprocess.Popen, str]:
    """``perp drive --no-browser`` on a free port as a subprocess, once its page answers."""
    pytest.importorskip("uvicorn", reason="perp drive's server is not installed (perp[drive])")
    port = _free_port()
    env = dict(
        os.environ, PYTHONPATH=os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")])
    )
    command = [sys.executable, "-m", "perp_cli", "drive", "--no-browser", "--port", str(port),
               "--artifacts", str(root), "--no-shipped", "--no-progress", *argv]  # fmt: skip
    process = subprocess.Popen(
        command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    url = f"http://127.0.0.1:{port}/"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline:
        if process.poll() is not None:
            pytest.fail(f"perp drive exited {process.returncode}: {process.stderr.read()}")
        try:
            with urllib.request.urlopen(url, timeout=1) as response:
                assert b"perp-page-version" in response.read()
            return process, url
        except OSError:
            time.sleep(0.1)
    process.kill()
    pytest.fail("perp drive's page did not answer within 60 s")


def _finish(process: subprocess.Popen, timeout: float = 60) -> tuple[str, str]:
    out, err = process.communicate(timeout=timeout)
    return out, err


def _wait(browser, script: str, timeout: float = 30):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        value = browser.execute_script(script)
        if value:
            return value
        time.sleep(0.05)
    pytest.fail(f"the page never gave {script!r}")


def _hold(browser, key, seconds: float) -> None:
    from selenium.webdriver.common.action_chains import ActionChains

    ActionChains(browser).key_down(key).perform()
    time.sleep(seconds)
    ActionChains(browser).key_up(key).perform()


def _store(root: Path):
    from perp_cli.store import ArtifactStore

    return ArtifactStore(root)


def _the_drive(root: Path):
    (directory,) = (root / "drive").iterdir()
    store = _store(root)
    checked, problems = store.verify(directory.name)
    assert (checked, problems) == (1, [])
    artifact = store.open("drive", directory.name)
    steps = pd.read_parquet(artifact.file("steps.parquet"))
    return artifact, steps


# --------------------------------------------------------------------------- must hold


@pytest.mark.slow
def test_a_person_drives_in_a_real_browser_and_the_drive_is_an_artifact(tmp_path, chromium):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    from perp_cli.config import ScenarioConfig
    from perp_cli.policies.osl import equilibrium_speed

    root = tmp_path / "store"
    process, url = _serve(root, "--policy", "osl", "--speed", "5")
    browser = chromium()
    browser.get(url)
    _wait(browser, "return window.perpDrive.frames > 5")
    started = time.monotonic()
    _hold(browser, Keys.ARROW_UP, 2.0)
    _hold(browser, Keys.ARROW_DOWN, 2.0)
    advice = browser.find_element(By.ID, "advice").text
    speed, gap = browser.find_element(By.ID, "speed").text, browser.find_element(By.ID, "gap").text
    browser.find_element(By.ID, "finish").click()
    saved = _wait(browser, "return window.perpDrive.saved")
    driven = time.monotonic() - started
    seen = browser.execute_script(
        "const d = window.perpDrive; return {advice: d.adviceShown, frames: d.frames, "
        "latency: d.latencies.slice().sort((a, b) => a - b), "
        "fetched: performance.getEntriesByType('resource').map(e => e.name)}"
    )
    errors = [e for e in browser.get_log("browser") if e["level"] == "SEVERE"]
    out, err = _finish(process)
    assert process.returncode == 0, err

    artifact, steps = _the_drive(root)
    metrics = artifact.manifest.metrics
    assert out.strip() == artifact.id == saved["id"] and saved["finished"] is True
    assert metrics["finished"] is True and metrics["end"] == "finish"
    assert artifact.config["policy"] == "osl" and artifact.config["speed"] == 5.0
    assert artifact.config["page_version"] >= 1 and artifact.manifest.inputs == []
    # The rows of the time driven: 50 sim steps a second of wall time at --speed 5.
    assert len(steps) == metrics["steps"] == saved["rows"]
    assert (steps["step"].to_numpy() == np.arange(1, len(steps) + 1)).all()
    assert 0.8 * driven * 50 <= len(steps) <= 1.2 * (driven + 1) * 50
    assert steps["wall_s"].iloc[-1] == pytest.approx(len(steps) / 50, abs=0.5)
    # The commanded speed rose with ArrowUp and fell with ArrowDown.
    commanded = steps["commanded"].to_numpy()
    top = int(np.argmax(commanded))
    assert commanded[top] > commanded[0] + 10 and commanded[-1] < commanded[top] - 10
    assert (np.diff(commanded[: top + 1]) >= -1e-9).all()
    assert (np.diff(commanded[top:]) <= 1e-9).all()
    # The page showed the advice: OSL's v_eq, the same as the rows'.
    v_eq = equilibrium_speed(ScenarioConfig())
    assert advice == f"{v_eq:.1f} m/s" and seen["advice"] == seen["frames"] > 50
    assert np.allclose(steps["advice"], v_eq)
    assert speed.endswith("m/s") and gap.endswith(" m")
    # The ring every 10 steps, and the same episode with a simulated driver.
    ring = pd.read_parquet(artifact.file("ring.parquet"))
    assert len(ring) == 40 * (len(steps) // 10)
    simulated = pd.read_parquet(artifact.file("simulated.parquet"))
    assert len(simulated) == len(steps)
    # The same start: after one step only the two advised cars' commands differ.
    assert abs(simulated["ring_speed"].iloc[0] - steps["ring_speed"].iloc[0]) < 0.01
    assert np.allclose(simulated["advice"], v_eq)
    # Nothing came from elsewhere, nothing failed.
    assert seen["fetched"] == [] and errors == []
    latency = seen["latency"]
    print(f"step-to-screen latency: median {latency[len(latency) // 2]:.1f} ms")


@pytest.mark.slow
def test_closing_the_page_half_way_keeps_the_rows_and_a_second_browser_is_refused(
    tmp_path, chromium
):
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    root = tmp_path / "store"
    process, url = _serve(root, "--policy", "osl", "--speed", "5")
    browser = chromium()
    browser.get(url)
    _wait(browser, "return window.perpDrive.frames > 5")
    driver_tab = browser.current_window_handle
    browser.switch_to.new_window("tab")
    browser.get(url)
    _wait(browser, "return window.perpDrive.refused")
    message = browser.find_element(By.ID, "message").text
    assert message.startswith("This drive already has its driver") and message.count(".") == 1
    assert browser.execute_script("return window.perpDrive.frames") == 0
    browser.close()
    browser.switch_to.window(driver_tab)
    _hold(browser, Keys.ARROW_UP, 1.0)
    browser.close()  # the person's tab goes away half-way
    out, err = _finish(process)
    assert process.returncode == 0, err

    artifact, steps = _the_drive(root)
    metrics = artifact.manifest.metrics
    assert out.strip() == artifact.id and "unfinished (closed)" in err
    assert metrics["finished"] is False and metrics["end"] == "closed"
    assert len(steps) == metrics["steps"] > 50 and steps["commanded"].max() > steps["commanded"][0]
    assert not (root / ".drives").exists() or not any((root / ".drives").iterdir())


@pytest.mark.slow
def test_a_killed_server_leaves_whole_parts_that_are_published_unfinished(tmp_path):
    websockets = pytest.importorskip("websockets.sync.client", reason="websockets is missing")
    root = tmp_path / "store"
    process, url = _serve(root, "--policy", "osl", "--speed", "5")
    with websockets.connect(url.replace("http", "ws") + "ws") as socket_:
        hello = json.loads(socket_.recv())
        socket_.send(json.dumps({"type": "key", "key": "up", "pressed": True}))
        deadline = time.monotonic() + 2.5
        while time.monotonic() < deadline:
            socket_.recv()
        process.send_signal(signal.SIGKILL)
        process.wait(timeout=10)
    pending = root / ".drives" / hello["drive_id"]
    assert not (root / "drive").exists()  # nothing half-published
    parts = sorted(pending.glob("steps-*.parquet"))
    assert parts and all(pd.read_parquet(p).shape[0] > 0 for p in parts)  # each part whole
    on_disk = sum(len(pd.read_parquet(p)) for p in parts)

    result = runner.invoke(app, ["drive", "--recover", "--artifacts", str(root), "--no-shipped"])
    assert result.exit_code == 0, result.output
    artifact, steps = _the_drive(root)
    assert result.stdout.strip() == artifact.id == hello["drive_id"]
    assert artifact.manifest.metrics["finished"] is False
    assert artifact.manifest.metrics["end"] == "killed"
    assert len(steps) == on_disk >= 50 and not pending.exists()


def test_bad_input_is_one_sentence_and_exit_2(tmp_path):
    pytest.importorskip("uvicorn", reason="perp drive's server is not installed (perp[drive])")
    root = str(tmp_path / "store")
    base = ["drive", "--no-browser", "--artifacts", root, "--no-shipped"]
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = str(busy.getsockname()[1])
        cases = {
            "is not one of: pcp, perp, osl, none": [*base, "--policy", "bogus"],
            f"port {port} on 127.0.0.1 is in use": [*base, "--policy", "osl", "--port", port],
            "no PCP for hold length 20": [*base, "--policy", "pcp", "--port", str(_free_port())],
            "pass --allow-remote as well": [*base, "--host", "0.0.0.0"],
        }
        for sentence, argv in cases.items():
            result = runner.invoke(app, argv)
            assert result.exit_code == 2, (argv, result.output)
            assert sentence in result.output and result.output.count("\n") == 1, result.output
            assert "Traceback" not in result.output


# --------------------------------------------------------------------------- the pieces


def _run(root: Path, *overrides: str, config: Path | None = None, shipped: bool = False):
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run, open_store

    cfg = resolve_config([config] if config else [], list(overrides))
    return Run(cfg=cfg, store=open_store(root, shipped=shipped), command=["pytest"])


def _record(run, policy: str = "osl", steps: int = 300):
    """A drive recorded without a page: up for the first half of ``steps``, then down."""
    from perp_cli.drive import recording
    from perp_cli.drive.advice import make_advisor
    from perp_cli.drive.session import DriveSession
    from perp_cli.stages import drive as stage
    from perp_cli.stages import plan

    options = stage.DriveOptions(policy=policy, duration_s=steps * 0.1)
    inputs = stage.policy_inputs(run, options, plan.need(run))
    advisor = make_advisor(policy, options.delta, run.cfg.scenario, inputs)
    config = stage.drive_config(run, options)
    session = DriveSession(run.cfg.scenario, advisor, stage.settings_of(config))
    session.start()
    pending = stage.begin_recording(run, config, list(inputs.values()))
    for t in range(steps):
        session.press("up", t < steps // 2)
        session.press("down", t >= steps // 2)
        session.step(wall_s=t / 10)
        if t % 100 == 99:
            pending.write_part(*session.take_rows())
    pending.write_part(*session.take_rows())
    session.close()
    return recording.publish(
        run.store, pending, session.end or "finish", stage.counterpart(advisor)
    )


def test_drive_ids_are_drawn_and_no_default_id_moves(tmp_path):
    from perp_cli import pipeline
    from perp_cli.stages import drive as stage
    from perp_cli.store.manifest_rules import parse_config

    run = _run(tmp_path)
    first, second = (stage.drive_config(run, stage.DriveOptions()) for _ in range(2))
    assert first["nonce"] != second["nonce"]  # the same command twice is two drives
    parse_config("drive", "drive-osl-0123456789ab", first)
    default = pipeline.artifact_id(run, pipeline.dti())
    drive_id = "drive-osl-0123456789ab"
    reading = _run(tmp_path, f'dti.drives=["{drive_id}"]')
    assert "drives" not in pipeline.dti_config(run)["dti"]
    assert pipeline.artifact_id(reading, pipeline.dti()) != default
    assert pipeline.drive(drive_id) in pipeline.inputs(reading, pipeline.dti())
    # The quick pipeline's ids of before drives existed (the quick report is report-447bc98ec1a2).
    quick = _run(tmp_path, config=REPO / "experiments" / "quick.toml")
    assert pipeline.artifact_id(quick, pipeline.dti()) == "dti-546c105f7e31"


def test_a_part_left_half_written_is_never_read(tmp_path):
    from perp_cli.drive import recording
    from perp_cli.stages import drive as stage

    run = _run(tmp_path / "store")
    config = stage.drive_config(run, stage.DriveOptions())
    pending = stage.begin_recording(run, config, [])
    steps = {name: [] for name in recording.STEP_TYPES}
    for t in range(1, 21):
        row = (t, t / 10, t / 10, 8.7, 9.0, 9.0, 10.0, 9.0, 7.0, False)
        for name, value in zip(recording.STEP_TYPES, row, strict=True):
            steps[name].append(value)
    ring = {name: [] for name in recording.RING_TYPES}
    pending.write_part(steps, ring)
    (pending.directory / "steps-000002.parquet.part").write_bytes(b"PAR1 half a part")
    pending.release()
    (orphan,) = recording.claim_orphans(run.store.root)
    artifact = recording.publish(run.store, orphan, "killed", lambda config, n: None)
    frame = pd.read_parquet(artifact.file("steps.parquet"))
    assert len(frame) == 20 and artifact.manifest.metrics["simulated"] is False
    assert artifact.manifest.metrics["mean_offset"] == pytest.approx(0.3)


def test_the_drives_advice_is_what_an_eval_would_advise(tmp_path):
    """PeRP from the shipped paper store: the drive's advisor, followed exactly, gives the
    same ring as ``RingEnv`` running that PeRP (its PCP, DTI window and residual) with a
    perfect driver."""
    from perp_cli.config import DriverConfig
    from perp_cli.drive.advice import make_advisor
    from perp_cli.drive.session import DriveSettings, simulate
    from perp_cli.sim import RingEnv
    from perp_cli.stages import drive as stage
    from perp_cli.stages import plan, train_perp

    if not PAPER_CONFIG.is_file():
        pytest.skip("the shipped paper store is not here")
    run = _run(tmp_path / "store", config=PAPER_CONFIG, shipped=True)
    options = stage.DriveOptions(policy="perp", delta=20)
    inputs = stage.policy_inputs(run, options, plan.need(run))
    advisor = make_advisor("perp", 20, run.cfg.scenario, inputs)
    settings = DriveSettings(episode_seed=7, warmup_steps=run.cfg.eval.warmup_steps)
    drove = simulate(run.cfg.scenario, advisor, settings, "perfect", DriverConfig(), 120)

    upstream = [inputs["pcp"], inputs["dti"]]
    kwargs = train_perp.env_kwargs(run, 20, "perp", upstream)
    kwargs |= {"driver": "perfect", "horizon": 120, "warmup_steps": settings.warmup_steps,
               "record": "all", "trajectory": True}  # fmt: skip
    env = RingEnv(**kwargs)
    try:
        obs, info = env.reset(seed=7)
        advised, done = [], False
        while not done:
            action = np.array([advisor.residual.residual(obs)], np.float32)
            obs, _, terminated, truncated, info = env.step(action)
            advised.append(info["advised_speed"])
            done = terminated or truncated
    finally:
        env.close()
    assert np.allclose(drove["advice"][::20], advised, atol=1e-6)
    assert np.allclose(drove["ego_speed"], info["trajectory"]["speed"][:, 0], atol=1e-4)
    assert np.allclose(drove["commanded"], np.repeat(advised, 20), atol=1e-6)


@pytest.mark.slow
def test_train_dti_reads_a_drive_and_report_drive_shows_it(tmp_path):
    from conftest import TINY

    from perp_cli import pipeline
    from perp_cli.stages import plan

    root = tmp_path / "store"
    drive = _record(_run(root, *TINY), steps=200)
    assert drive.manifest.metrics["steps"] == 200 and drive.manifest.metrics["simulated"]
    reading = _run(root, *TINY, f'dti.drives=["{drive.id}"]')
    reading.build_missing = True
    dti = plan.build(reading, pipeline.dti())
    assert drive.id in {i.id for i in dti.manifest.inputs}
    read = dti.manifest.metrics["drives"][drive.id]
    assert read["windows"] == (200 - 20) // 7 + 1 and -5 <= read["inferred_trait"] <= 5
    assert sum(read["trait_shares"].values()) == pytest.approx(1.0)
    latents = pd.read_parquet(dti.file("drive_latents.parquet"))
    assert set(latents["drive"]) == {drive.id} and len(latents) == read["windows"]

    out = tmp_path / "report"
    argv = ["report", "--drive", drive.id[:14], "--format", "markdown", "--out", str(out),
            "--artifacts", str(root), "--no-shipped"]  # fmt: skip
    result = runner.invoke(app, argv)
    assert result.exit_code == 0, result.output
    assert f"Drive {drive.id}: a person at the wheel" in result.stdout
    for row in ("Offset from the advice", "Ring speed: you − simulated driver",
                "Trait the DTI infers"):  # fmt: skip
        assert row in result.stdout
    assert {"drive_offset.png", "drive_ring_speed.png", "dti_latent.png", "index.html"} <= {
        p.name for p in out.iterdir()
    }
    page = (out / "index.html").read_text()
    assert f'id="{drive.id}"' in page and "<script" not in page
    both = ["report", "--drive", drive.id, "--latest", "--artifacts", str(root), "--no-shipped"]
    again = runner.invoke(app, both)
    assert again.exit_code == 2 and "--drive reports one drive on its own" in again.output

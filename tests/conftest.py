"""Shared fixtures. Every test works in its own ``tmp_path`` store; nothing touches ./artifacts."""

from __future__ import annotations

import shutil

import pytest


@pytest.fixture
def store_root(tmp_path, monkeypatch):
    root = tmp_path / "store"
    monkeypatch.setenv("PERP_ARTIFACTS", str(root))
    return root


#: A scale small enough for tests: seconds per stage on 2 cores, real SUMO and real TRPO.
TINY = [
    "pcp.iterations=2",
    "pcp.warmup_steps=150",
    "pcp.horizon=200",
    "collect.rollouts=5",
    "collect.warmup_steps=150",
    "collect.horizon=60",
    "dti.epochs=2",
    "dti.deltas=[20]",
    "dti.batch_size=64",
    "residual.iterations=2",
    "residual.warmup_steps=150",
    "residual.horizon=200",
    "eval.rollouts=5",
    "eval.warmup_steps=150",
    "eval.horizon=200",
    "eval.bootstrap_resamples=200",
]


def claims_markdown(study, artifacts) -> str:
    """``perp report --claims STUDY --format markdown`` into the (empty) store ``artifacts``,
    the shipped stores as read-only layers: what a store README's tables must be, byte for
    byte."""
    from typer.testing import CliRunner

    from perp_cli.cli import app

    argv = ["report", "--claims", str(study), "--format", "markdown", "--artifacts", str(artifacts)]
    result = CliRunner().invoke(app, argv)
    assert result.exit_code == 0, result.output
    return result.stdout


@pytest.fixture
def make_run(tmp_path):
    """``make_run(*overrides, build_missing=False)`` → a ``Run`` on a fresh store at TINY scale."""
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.store import ArtifactStore

    def make(*overrides: str, build_missing: bool = False, root=None, force: bool = False):
        cfg = resolve_config([], [*TINY, *overrides])
        return Run(
            cfg=cfg,
            store=ArtifactStore(root or tmp_path / "store"),
            build_missing=build_missing,
            force=force,
            command=["pytest"],
        )

    return make


@pytest.fixture(scope="session")
def display():
    """An X display for sumo-gui: a private Xvfb for the test session (CI installs xvfb; a
    DISPLAY inherited from a shell may name no server), else this session's own display; a
    skip, saying why, only where there is neither."""
    import os
    import select
    import shutil
    import subprocess

    xvfb = shutil.which("Xvfb")
    if xvfb is None:
        if os.environ.get("DISPLAY"):
            yield os.environ["DISPLAY"]
            return
        pytest.skip("no display and no Xvfb (apt-get install xvfb): sumo-gui cannot open here")
    read, write = os.pipe()
    # -displayfd: Xvfb picks a free display number and writes it once it is ready.
    process = subprocess.Popen(
        [xvfb, "-displayfd", str(write), "-screen", "0", "1024x768x24", "-nolisten", "tcp"],
        pass_fds=(write,),
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    os.close(write)
    written = b""
    # Read up to the newline, and keep the pipe open while Xvfb runs: a write into a closed
    # pipe would kill it.
    while not written.endswith(b"\n") and select.select([read], [], [], 30)[0]:
        chunk = os.read(read, 32)
        if not chunk:
            break
        written += chunk
    number = written.decode().strip()
    if not number.isdigit():
        process.kill()
        os.close(read)
        pytest.fail(f"Xvfb did not start within 30 s (it said {written!r})")
    try:
        with pytest.MonkeyPatch.context() as patch:
            patch.setenv("DISPLAY", f":{number}")
            yield f":{number}"
    finally:
        process.terminate()
        process.wait(timeout=10)
        os.close(read)


#: The baselines of the session's quick eval (the CLI's default policy, perp, is added).
QUICK_BASELINES = "osl,human,fs,pi"


@pytest.fixture(scope="session")
def quick_eval(tmp_path_factory):
    """``perp eval --quick`` run once for the session, into its own store: (store root, the
    CliRunner result). The real pipeline at the quick scale (minutes on 2 cores), shared by
    every test that reads what it made (its tables, report, trajectories)."""
    from typer.testing import CliRunner

    from perp_cli.cli import app

    root = tmp_path_factory.mktemp("quick-store")
    argv = ["eval", "--quick", "--no-progress", "--no-shipped", "--artifacts", str(root)]
    result = CliRunner().invoke(app, [*argv, "--baselines", QUICK_BASELINES])
    assert result.exit_code == 0, result.output
    return root, result


@pytest.fixture(scope="module")
def private_sumo_cache(tmp_path_factory):
    """A module's own PERP_CACHE (the ring's network files), so its envs build their own."""
    with pytest.MonkeyPatch.context() as patch:
        patch.setenv("PERP_CACHE", str(tmp_path_factory.mktemp("cache")))
        yield


@pytest.fixture
def ring():
    """``ring(**kwargs)`` → a RingEnv closed after the test, whatever happens."""
    from perp_cli.sim import RingEnv

    made = []

    def make(**kwargs):
        env = RingEnv(**kwargs)
        made.append(env)
        return env

    yield make
    for env in made:
        env.close()


@pytest.fixture
def chromium(monkeypatch):
    """``chromium(window_size="1280,900")`` → a headless Debian chromium under selenium (quit
    after the test), or a skip saying what is missing: the HTML report's and the driving
    page's browser tests share it."""
    monkeypatch.setenv("SE_OFFLINE", "true")  # selenium must never look for a driver online
    webdriver = pytest.importorskip("selenium.webdriver", reason="selenium is not installed")
    names = ("chromium", "chromium-browser", "google-chrome")
    browser = next((shutil.which(n) for n in names if shutil.which(n)), None)
    driver = shutil.which("chromedriver")
    if browser is None or driver is None:
        pytest.skip("no browser: apt-get install chromium chromium-driver (CI installs both)")
    from selenium.webdriver.chrome.service import Service

    made = []

    def make(window_size: str = "1280,900"):
        options = webdriver.ChromeOptions()
        options.binary_location = browser
        for flag in ("--headless=new", "--no-sandbox", "--disable-gpu",
                     "--disable-dev-shm-usage", f"--window-size={window_size}"):  # fmt: skip
            options.add_argument(flag)
        options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
        made.append(webdriver.Chrome(service=Service(executable_path=driver), options=options))
        return made[-1]

    yield make
    for each in made:
        each.quit()

"""Does ``perp drive`` keep real time with the page open, and how late does a step reach the
screen?

Starts ``perp drive --no-browser --speed S`` (default 1: real time) on a free port in a
scratch store, opens the page in a headless Debian chromium (selenium), drives for
``--seconds`` of wall time (default 300, the issue's five minutes) with the arrow keys
pressed in turn, then clicks "Finish the drive". Prints, from the drive's own rows
(``wall_s`` is when each sim step was taken, on the server's clock): sim steps per second
of wall time against the target 10 × S, the drift of sim time from wall time × S at the
end and at its worst, the gaps between steps; and, from the page, how long a step took from
the server finishing it to the frame that drew it (``performance.now`` against the step's
``sent_ms``: one machine, one clock), with the frames the page drew.

Usage:

    python bench/drive_realtime.py [--seconds 300] [--speed 1] [--policy osl]
    python bench/drive_realtime.py --policy perp -- --config experiments/results/paper/config.toml

(the second advises with the shipped paper store's PeRP, its DTI reading the driver's window).
"""

from __future__ import annotations

import argparse
import os
import shutil
import socket
import subprocess
import sys
import tempfile
import time
import urllib.request
from pathlib import Path

import numpy as np
import pandas as pd

REPO = Path(__file__).resolve().parent.parent


def _free_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _browser():
    os.environ["SE_OFFLINE"] = "true"
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    names = ("chromium", "chromium-browser", "google-chrome")
    binary = next((shutil.which(n) for n in names if shutil.which(n)), None)
    driver = shutil.which("chromedriver")
    if binary is None or driver is None:
        sys.exit("no browser: apt-get install chromium chromium-driver")
    options = webdriver.ChromeOptions()
    options.binary_location = binary
    for flag in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                 "--window-size=1280,900"):  # fmt: skip
        options.add_argument(flag)
    return webdriver.Chrome(service=Service(executable_path=driver), options=options)


def _serve(root: Path, args) -> tuple[subprocess.Popen, str]:
    port = _free_port()
    command = [
        sys.executable, "-m", "perp_cli", "drive", "--no-browser", "--port", str(port),
        "--artifacts", str(root), "--policy", args.policy,
        "--speed", str(args.speed), "--duration", str(args.seconds * args.speed + 60),
        *args.extra,
    ]  # fmt: skip
    env = dict(os.environ, PYTHONPATH=str(REPO))
    process = subprocess.Popen(
        command, cwd=REPO, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    url = f"http://127.0.0.1:{port}/"
    for _ in range(600):
        try:
            urllib.request.urlopen(url, timeout=1).close()
            return process, url
        except OSError:
            if process.poll() is not None:
                sys.exit(f"perp drive exited {process.returncode}")
            time.sleep(0.1)
    sys.exit("perp drive's page did not answer")


def _drive(browser, url: str, seconds: float) -> dict:
    """Drive for ``seconds``: ArrowUp, nothing, ArrowDown, nothing, 5 s each, in turn."""
    from selenium.webdriver.common.action_chains import ActionChains
    from selenium.webdriver.common.by import By
    from selenium.webdriver.common.keys import Keys

    browser.get(url)
    while not browser.execute_script("return window.perpDrive.frames > 0"):
        time.sleep(0.05)
    started = time.monotonic()
    keys = [Keys.ARROW_UP, None, Keys.ARROW_DOWN, None]
    turn = 0
    while time.monotonic() - started < seconds:
        key = keys[turn % len(keys)]
        if key is not None:
            ActionChains(browser).key_down(key).perform()
        time.sleep(min(5.0, max(0.0, seconds - (time.monotonic() - started))))
        if key is not None:
            ActionChains(browser).key_up(key).perform()
        turn += 1
    seen = browser.execute_script(
        "const d = window.perpDrive; return {frames: d.frames, latencies: d.latencies};"
    )
    browser.find_element(By.ID, "finish").click()
    while not browser.execute_script("return window.perpDrive.saved"):
        time.sleep(0.05)
    return seen


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--seconds", type=float, default=300.0, help="wall seconds to drive")
    parser.add_argument("--speed", type=float, default=1.0, help="perp drive --speed")
    parser.add_argument("--policy", default="osl", help="perp drive --policy")
    parser.add_argument("extra", nargs="*", help="more perp drive arguments (after --)")
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="perp-drive-bench-") as scratch:
        root = Path(scratch) / "store"
        process, url = _serve(root, args)
        browser = _browser()
        try:
            seen = _drive(browser, url, args.seconds)
        finally:
            browser.quit()
        process.communicate(timeout=120)
        (directory,) = (root / "drive").iterdir()
        steps = pd.read_parquet(directory / "steps.parquet")
    _print(steps, seen, args)


def _print(steps: pd.DataFrame, seen: dict, args) -> None:
    wall = steps["wall_s"].to_numpy()
    sim = steps["time_s"].to_numpy()
    target = 10.0 * args.speed
    rate = (len(steps) - 1) / (wall[-1] - wall[0])
    drift = wall - wall[0] - (sim - sim[0]) / args.speed
    gaps = np.diff(wall) * 1000
    latency = np.asarray(seen["latencies"], dtype=float)
    print(f"perp drive --speed {args.speed:g} --policy {args.policy}, {args.seconds:g} s with "
          "the page open in headless chromium")  # fmt: skip
    print(f"  sim steps per second of wall time: {rate:.3f} (target {target:g})")
    print(
        f"  sim time covered: {sim[-1] - sim[0]:.1f} s in {wall[-1] - wall[0]:.1f} s of wall time"
    )
    print(f"  drift of sim time from wall time × speed: {drift[-1] * 1000:+.1f} ms at the end, "
          f"worst {np.abs(drift).max() * 1000:.1f} ms")  # fmt: skip
    print(
        f"  gap between steps: median {np.median(gaps):.1f} ms, p99 "
        f"{np.percentile(gaps, 99):.1f} ms, max {gaps.max():.1f} ms (target {1000 / target:g})"
    )
    print(f"  step-to-screen latency: median {np.median(latency):.1f} ms, p95 "
          f"{np.percentile(latency, 95):.1f} ms, p99 {np.percentile(latency, 99):.1f} ms, "
          f"max {latency.max():.1f} ms over {len(latency)} frames "
          f"({seen['frames']} drawn for {len(steps)} steps)")  # fmt: skip


if __name__ == "__main__":
    main()

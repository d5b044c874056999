"""Build leases (design §8.3): one builder per id across processes and hosts, a killed holder
taken over once its lease expires, and sweeps that share a store building each id once."""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import re
import secrets
import signal
import socket
import subprocess
import sys
import textwrap
import threading
import time
from dataclasses import asdict
from pathlib import Path

import pytest
from typer.testing import CliRunner

from perp_cli.store import ArtifactStore, artifact_id
from perp_cli.store.lease import Holder, Leases, lease_seconds

CONFIG = {"delta": 20, "seed": 0, "scenario": {}, "pcp": {"iterations": 1}}
PCP_ID = artifact_id("pcp", CONFIG, [], "pcp-d20")
CLAIMS = Path(__file__).resolve().parents[2] / "experiments" / "claims.toml"

#: A process that takes the lease of PCP_ID in STORE (as host HOST), says so, and sleeps.
HOLDER = textwrap.dedent(
    """
    import sys, time
    from pathlib import Path
    from perp_cli.store import lease
    lease.socket.gethostname = lambda: sys.argv[3]
    with lease.Leases(Path(sys.argv[1]) / ".leases", float(sys.argv[4])).hold(sys.argv[2]):
        print("held", flush=True)
        time.sleep(600)
    """
)


def _holder(root: Path, host: str, seconds: float) -> subprocess.Popen:
    child = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(root), PCP_ID, host, str(seconds)],
        stdout=subprocess.PIPE,
        text=True,
    )
    assert child.stdout.readline().strip() == "held"
    return child


def _build(store: ArtifactStore, said: list[str] | None = None):
    def make(directory):
        (directory / "model.zip").write_text(f"from {os.getpid()}")
        return {}

    log = said.append if said is not None else None
    return store.build("pcp", PCP_ID, config=CONFIG, seed=0, inputs=[], make=make, log=log)


def test_the_lease_length_comes_from_the_environment(monkeypatch):
    monkeypatch.setenv("PERP_LEASE_SECONDS", "2.5")
    assert lease_seconds() == 2.5 and lease_seconds(7) == 7
    monkeypatch.setenv("PERP_LEASE_SECONDS", "soon")
    assert lease_seconds() == 60.0


def test_a_holder_killed_with_sigkill_is_taken_over_after_its_lease_expires(tmp_path):
    """A holder on another host (its pid means nothing here) that is SIGKILLed stops renewing:
    the build that needs the id waits out the lease, no longer, then builds it itself."""
    seconds = 2.0
    holder = _holder(tmp_path, "node-b", seconds)
    time.sleep(0.2)
    said: list[str] = []
    store = ArtifactStore(tmp_path)
    outcome: dict = {}

    def build():
        outcome["artifact"], outcome["cached"] = _build(store, said)
        outcome["at"] = time.monotonic()

    builder = threading.Thread(target=build)
    builder.start()
    time.sleep(1.0)
    assert "artifact" not in outcome  # the live lease holds it off
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    killed = time.monotonic()
    builder.join(timeout=30)
    waited = outcome["at"] - killed
    assert 0.5 * seconds <= waited <= seconds + 2, waited
    assert outcome["cached"] is False
    assert outcome["artifact"].file("model.zip").read_text() == f"from {os.getpid()}"
    waits = [line for line in said if line.startswith("waiting for pcp ")]
    assert waits == [
        f"waiting for pcp {PCP_ID}: node-b pid {holder.pid} since {_since(waits[0])} is "
        f"building it (its lease lasts {seconds:g} s unrenewed); then it is served"
    ]
    assert not list((tmp_path / ".leases" / PCP_ID).iterdir())  # given back


def _since(line: str) -> str:
    return re.search(r" since (\S+) is building", line).group(1)


def test_a_killed_holder_of_this_host_is_taken_over_at_once(tmp_path):
    holder = _holder(tmp_path, socket.gethostname(), 30.0)
    holder.send_signal(signal.SIGKILL)
    holder.wait()
    began = time.monotonic()
    _, cached = _build(ArtifactStore(tmp_path))
    assert not cached and time.monotonic() - began < 5


def test_a_stopped_holder_is_taken_for_dead_once_it_stops_renewing(tmp_path):
    """SIGSTOP: the process lives, but a lease unrenewed for its length is dead."""
    holder = _holder(tmp_path, socket.gethostname(), 1.0)
    try:
        time.sleep(0.5)  # renewed meanwhile: live
        assert Leases(tmp_path / ".leases").watch().holder(PCP_ID).pid == holder.pid
        holder.send_signal(signal.SIGSTOP)
        began = time.monotonic()
        with Leases(tmp_path / ".leases", 5.0).hold(PCP_ID) as mine:
            assert 0.5 <= time.monotonic() - began <= 4
            assert mine.pid == os.getpid()
    finally:
        holder.send_signal(signal.SIGKILL)
        holder.wait()


def test_a_build_waits_for_the_holder_and_serves_what_it_published(tmp_path):
    store = ArtifactStore(tmp_path)
    store.publisher.ensure_writable()
    leases = store.publisher.leases
    said: list[str] = []
    with cf.ThreadPoolExecutor(1) as pool, leases.hold(PCP_ID):
        waiting = pool.submit(_build, ArtifactStore(tmp_path), said)
        time.sleep(0.5)
        assert not waiting.done()
        # What the holder builds, published under its lease (staging and rename only).
        store.publisher.stage_and_publish(
            "pcp", PCP_ID, _write("theirs"), config=CONFIG, seed=0, inputs=[], command=None
        )
    artifact, cached = waiting.result(timeout=30)
    assert cached and artifact.file("model.zip").read_text() == "theirs"
    assert said and said[0].startswith(f"waiting for pcp {PCP_ID}: ")


def _write(text: str):
    def make(directory):
        (directory / "model.zip").write_text(text)
        return {}

    return make


def _lease_of_another_process(root: Path, aid: str, pid: int) -> None:
    """What a process of this host building ``aid`` leaves in the store: its lease."""
    holder = Holder(socket.gethostname(), pid, secrets.token_hex(8), "2026-01-01T00:00:00", 30.0)
    directory = root / ".leases" / aid
    directory.mkdir(parents=True)
    (directory / f"{1:010d}.json").write_text(json.dumps(asdict(holder)))


def test_a_sweep_gives_a_lane_to_other_jobs_and_serves_one_another_process_builds(make_run):
    """Another sweep's process holds the lease of seed 0's PCP: this sweep builds seed 1's
    grid meanwhile, never starts a process of its own for that PCP, and serves it once
    published."""
    from perp_cli.runs import sweep

    run = make_run()
    jobs = sweep.plan(run, [20], [0, 1], [], [])
    pcp = next(j for j in jobs if j.key == "pcp-d20-s0")
    run.store.publisher.ensure_writable()
    other = subprocess.Popen(["sleep", "60"])
    _lease_of_another_process(run.store.root, pcp.artifact_id, other.pid)
    submitted: list[str] = []

    def submit(job, argv, log):
        submitted.append(job.key)
        done: cf.Future[sweep.Outcome] = cf.Future()
        done.set_result(sweep.Outcome(0))
        return done

    def other_process_finishes():
        time.sleep(1.5)
        run.store.publisher.stage_and_publish(
            "pcp", pcp.artifact_id, _write("w"), config=CONFIG, seed=0, inputs=[], command=None
        )
        other.kill()
        other.wait()

    finishing = threading.Thread(target=other_process_finishes)
    finishing.start()
    said: list[str] = []
    progress = sweep.execute(run, jobs, [], submit, 2, run.store.root / "logs", said.append)
    finishing.join()
    assert "pcp-d20-s0" not in submitted
    assert submitted[0] == "pcp-d20-s1" and len(submitted) == len(jobs) - 1
    assert (progress.cached, progress.done) == (1, len(jobs) - 1)
    assert f"pcp-d20-s0: {pcp.artifact_id} built by another process: served" in said
    assert any(line.startswith("pcp-d20-s0: ") and line.endswith("; it waits") for line in said)


@pytest.mark.slow
def test_two_quick_studies_started_together_build_each_artifact_once(tmp_path):
    """The must-hold of #36: two `perp study --quick` on one store share the work. A build is
    a run of a job's command that did not serve its artifact (``cached: <id>``)."""
    root = tmp_path / "store"
    argv = [sys.executable, "-m", "perp_cli", "study", str(CLAIMS), "--quick"]
    argv += ["--artifacts", str(root), "--format", "markdown"]
    studies = [subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)]
    studies.append(
        subprocess.Popen(argv, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    )
    results = [study.communicate(timeout=900) for study in studies]
    assert [study.returncode for study in studies] == [0, 0], results[0][1][-2000:]
    assert results[0][0] == results[1][0]  # the same claims table
    logs = sorted((root / "logs" / "study" / "claims").rglob("*.log"))
    assert len(logs) == 15
    builds = {}
    for log in logs:
        text = log.read_text()
        runs = len(re.findall(r"^== ", text, re.M))
        served = len(re.findall(r"^cached: \S+ (\S+)", text, re.M))
        builds[log.stem] = runs - served
    assert builds == dict.fromkeys(builds, 1)
    counts = [re.search(r"\((\d+) cached, (\d+) built\)", err).groups() for _, err in results]
    assert sum(int(built) for _, built in counts) == 15
    assert sum(int(cached) for cached, _ in counts) == 15
    verify = CliRunner().invoke(_app(), ["artifacts", "verify", "--artifacts", str(root)])
    assert verify.exit_code == 0, verify.output


def _app():
    from perp_cli.cli import app

    return app

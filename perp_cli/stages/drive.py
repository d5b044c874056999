"""``perp drive``: a person drives the advised car in the browser; the drive is a ``drive``
artifact (design §12).

The stage checks what it is asked (the host, the port, the policy's artifacts, each a
sentence before anything starts), publishes the drives a killed server left
(``recording.claim_orphans``), builds and warms up the episode (``session``), serves the
page (``server``) and publishes the drive however it ends. A drive's id is drawn, not
computed: the same command twice is two drives, and no stage can rebuild one. Its inputs
are the artifacts the advice came from (the PCP; for PeRP also the DTI and the residual).
"""

from __future__ import annotations

import datetime as _dt
import ipaddress
import secrets
import socket
import threading
from dataclasses import dataclass
from typing import Any

from perp_cli import pipeline
from perp_cli.config import DriverConfig, ScenarioConfig, stage_config
from perp_cli.drive import recording
from perp_cli.drive.advice import TRAINED, DriveAdvisor, make_advisor
from perp_cli.drive.server import DriveServer, Outcome, page_version
from perp_cli.drive.session import DriveSession, DriveSettings, simulate
from perp_cli.errors import UserError
from perp_cli.pipeline import Need, driver_tag
from perp_cli.pipeline.runtime import Run
from perp_cli.seeding import derive_seed
from perp_cli.store import Artifact
from perp_cli.store.manifest import artifact_id
from perp_cli.viz.ring import drawing

#: What the page shows instead of a number when the policy gives no advice.
NO_ADVICE = "none: you drive alone"


@dataclass(frozen=True)
class DriveOptions:
    """``perp drive``'s own options (the CLI's flags)."""

    policy: str = "osl"
    delta: int = 20
    host: str = "127.0.0.1"
    port: int = 8765
    speed: float = 1.0
    duration_s: float = 300.0
    open_browser: bool = True
    allow_remote: bool = False


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host.strip("[]")).is_loopback
    except ValueError:
        return False


def allowed_hosts(options: DriveOptions) -> set[str] | None:
    """The ``Host`` a request to this server may name (None: any, ``--allow-remote``)."""
    if not is_loopback(options.host):
        return None
    port = options.port
    return {f"127.0.0.1:{port}", f"localhost:{port}", f"[::1]:{port}", f"{options.host}:{port}"}


def check_host(options: DriveOptions, log) -> None:
    """Loopback, or a sentence; another host only with ``allow_remote``, and a warning."""
    if is_loopback(options.host):
        return
    if not options.allow_remote:
        raise UserError(
            f"--host {options.host} is not this machine's loopback: anyone who can reach it "
            "could open the page and drive; pass --allow-remote as well if that is meant."
        )
    log(
        f"warning: --host {options.host} with --allow-remote: anyone who can reach this "
        f"machine on port {options.port} can open the page and take the wheel, and what the "
        "page and the server say travels unencrypted."
    )


def bind(host: str, port: int) -> socket.socket:
    """A listening socket on ``host:port``, or a sentence (a port in use, a host not here)."""
    family = socket.AF_INET6 if ":" in host.strip("[]") else socket.AF_INET
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host.strip("[]"), port))
        sock.listen(64)
    except OSError as exc:
        sock.close()
        if exc.errno == 98:  # EADDRINUSE
            raise UserError(
                f"port {port} on {host} is in use (another perp drive, or another server): "
                "pass another --port."
            ) from None
        raise UserError(
            f"cannot listen on {host}:{port} ({exc.strerror or exc}): pass another --host or "
            "--port."
        ) from None
    return sock


def policy_inputs(run: Run, options: DriveOptions, need: Need) -> dict[str, Artifact]:
    """The artifacts of the advice, by kind (none for ``none`` and ``osl``)."""
    nodes = {
        "pcp": pipeline.pcp(options.delta),
        "dti": pipeline.dti(),
        "residual": pipeline.residual(options.delta, "perp"),
    }
    return {kind: need(nodes[kind]) for kind in TRAINED.get(options.policy, ())}


def drive_config(run: Run, options: DriveOptions) -> dict:
    """What the drive is; with its start and a nonce, so that its id is its own."""
    trained = options.policy in TRAINED
    return {
        "policy": options.policy,
        **({"delta": options.delta} if trained else {}),
        "seed": run.cfg.seed,
        "episode_seed": derive_seed(run.cfg.seed, "drive", "episode"),
        **stage_config(run.cfg, "scenario"),
        "warmup_steps": run.cfg.eval.warmup_steps,
        "duration_s": float(options.duration_s),
        "speed": float(options.speed),
        "command_rate": 2.0,
        "ring_stride": 10,
        "page_version": page_version(),
        "simulated_driver": run.cfg.eval.driver,
        **driver_tag(run, run.cfg.eval.driver),
        "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds"),
        "nonce": secrets.token_hex(16),
    }


def _prefix(config: dict) -> str:
    policy = config["policy"]
    return f"drive-{policy}" + (f"-d{config['delta']}" if "delta" in config else "")


def settings_of(config: dict) -> DriveSettings:
    return DriveSettings(
        episode_seed=config["episode_seed"],
        warmup_steps=config["warmup_steps"],
        duration_s=config["duration_s"],
        speed=config["speed"],
        command_rate=config["command_rate"],
        ring_stride=config["ring_stride"],
    )


def counterpart(advisor: DriveAdvisor | None):
    """``publish``'s counterpart: the simulated driver's episode with ``advisor``."""

    def run_it(config: dict, steps: int):
        if advisor is None:
            return None
        scenario = ScenarioConfig.model_validate(config.get("scenario") or {})
        params = DriverConfig.model_validate(config.get("driver") or {})
        driver = config["simulated_driver"]
        return simulate(scenario, advisor, settings_of(config), driver, params, steps)

    return run_it


def recover(run: Run) -> list[Artifact]:
    """Publish every drive a killed server left pending, marked unfinished ("killed")."""
    published = []
    for pending in recording.claim_orphans(run.store.root):
        drive_id = pending.drive_id
        if run.store.exists("drive", drive_id):  # published before the kill: tidy up
            import shutil

            shutil.rmtree(pending.directory, ignore_errors=True)
            pending.release()
            continue
        description = pending.description()
        config = description["config"]
        advisor = _stored_advisor(run, config, description["inputs"])
        artifact = recording.publish(run.store, pending, "killed", counterpart(advisor))
        if artifact is None:
            run.log(f"discarded the pending {drive_id}: its server was killed before a step")
            continue
        run.log(
            f"recovered {drive_id}: its server was killed; published unfinished with the "
            f"{artifact.manifest.metrics['steps']} steps it had written"
        )
        published.append(artifact)
    return published


def _stored_advisor(run: Run, config: dict, inputs: list[dict]) -> DriveAdvisor | None:
    """The drive's advisor rebuilt from its recorded inputs; None if one is gone."""
    try:
        found = {r["kind"]: run.store.open(r["kind"], r["id"]) for r in inputs}
    except UserError as exc:
        run.log(f"the drive's simulated counterpart is left out: {exc}")
        return None
    scenario = ScenarioConfig.model_validate(config.get("scenario") or {})
    return make_advisor(config["policy"], config.get("delta") or 1, scenario, found)


def drive(run: Run, options: DriveOptions, need: Need) -> Outcome:
    """Serve one drive (see the module docstring); its ``Outcome``."""
    check_host(options, run.log)
    recover(run)
    sock = bind(options.host, options.port)
    try:
        inputs = policy_inputs(run, options, need)
        scenario = run.cfg.scenario
        advisor = make_advisor(options.policy, options.delta, scenario, inputs)
        config = drive_config(run, options)
        session = DriveSession(scenario, advisor, settings_of(config))
        session.start()
    except BaseException:
        sock.close()
        raise
    server = DriveServer(
        session,
        sock,
        hello(run, options, config),
        begin=lambda: begin_recording(run, config, list(inputs.values())),
        publish=lambda pending, end: recording.publish(
            run.store, pending, end, counterpart(advisor)
        ),
        allowed_hosts=allowed_hosts(options),
    )
    url = f"http://{_url_host(options.host)}:{options.port}/"
    where = (
        f"on {options.host} only (loopback): nothing of the drive leaves this machine"
        if is_loopback(options.host)
        else f"on {options.host}"
    )
    run.log(f"perp drive: {url} — serving {where}. Ctrl-C stops (the drive so far is kept).")
    if options.open_browser:
        import webbrowser

        threading.Thread(target=webbrowser.open, args=(url,), daemon=True).start()
    return server.serve()


def _url_host(host: str) -> str:
    return f"[{host}]" if ":" in host and not host.startswith("[") else host


def begin_recording(run: Run, config: dict, inputs: list[Artifact]) -> recording.PendingDrive:
    """The recording of the drive that begins now: its id drawn, its description written."""
    config = config | {
        "started_utc": _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")
    }
    drive_id = artifact_id("drive", config, inputs, _prefix(config))
    run.store.publisher.ensure_writable()
    description: dict[str, Any] = {
        "config": config,
        "seed": run.cfg.seed,
        "inputs": [a.ref().model_dump() for a in inputs],
        "command": list(run.command),
    }
    return recording.PendingDrive.begin(run.store.root, drive_id, description)


def hello(run: Run, options: DriveOptions, config: dict) -> dict:
    """The page's first message: the ring to draw and what the drive is."""
    from perp_cli.names import DISPLAY_NAMES

    name = DISPLAY_NAMES.get(options.policy, "no advice") if options.policy != "none" else None
    held = f", held {options.delta} steps" if options.policy in TRAINED else ""
    advice = f"The advice is {name}'s{held}." if name else "No advice: you drive alone."
    scenario = run.cfg.scenario
    return {
        "type": "hello",
        "policy": options.policy,
        "title": f"perp drive: {name or 'no advice'}",
        "advice_none": NO_ADVICE,
        "speed": options.speed,
        "duration_s": options.duration_s,
        "greeting": f"You drive the ringed car. {advice} “Finish the drive” saves it.",
        "ring": {
            "circumference": scenario.circumference,
            "vehicles": scenario.num_vehicles,
            "ego_index": 0,
            "speed_scale": scenario.lane_speed_limit,
            "drawing": drawing(),
        },
        "config": {k: config[k] for k in ("policy", "seed", "warmup_steps", "speed")},
    }

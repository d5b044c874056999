"""The ring road as SUMO files, and what stands on it at t = 0 (design §1).

The network (``netconvert`` from the eclipse-sumo wheel) and the vehicle-type file are pure
functions of the scenario, so they are cached under a hash of the fields that change them and
written atomically: two processes building the same ring at once both rename a complete file
into place, never a half-written one. The looping routes and the 40 vehicles are added per
episode through libsumo (no per-episode files): by default the authors' two standing
platoons, or seeded random gaps that never overlap.
This module knows nothing about gymnasium, drivers or rewards.
"""

from __future__ import annotations

import math
import os
import shutil
import subprocess
import tempfile
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any
from xml.etree import ElementTree

import numpy as np

from perp_cli.config import ScenarioConfig, sha256_of
from perp_cli.errors import SimulationError, UserError

#: Bump when the files written below change, so stale caches are never reused.
FORMAT_VERSION = 1
#: The ring is four quarter-circle arcs (the reference network's layout).
NUM_ARCS = 4
CACHE_ENV = "PERP_CACHE"
EGO_ID = "ego"
HUMAN_TYPE = "human"
EGO_TYPE = "ego"
#: SUMO 1.28's default class, pinned so that a SUMO upgrade cannot silently change CO2.
EMISSION_CLASS = "HBEFA4/PC_petrol_Euro-4"


def cache_dir() -> Path:
    """``$PERP_CACHE/networks`` if ``PERP_CACHE`` is set, else ``~/.cache/perp/networks``."""
    root = os.environ.get(CACHE_ENV)
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "perp"
    return base / "networks"


def edge_ids(num_arcs: int = NUM_ARCS) -> tuple[str, ...]:
    return tuple(f"arc{i}" for i in range(num_arcs))


def human_ids(num_vehicles: int) -> list[str]:
    """Ids of the humans in ring order after the ego: ``human_01`` leads the ego."""
    width = len(str(num_vehicles - 1))
    return [f"human_{i:0{width}d}" for i in range(1, num_vehicles)]


def advised_indices(num_vehicles: int, advised: int = 1) -> list[int]:
    """Where the ``advised`` cars are in ring order: spread evenly, the first at 0 (the ego)."""
    return [j * num_vehicles // advised for j in range(advised)]


def vehicle_ids(num_vehicles: int, advised: int = 1) -> list[str]:
    """Every vehicle in ring order, the ego first; vehicle i+1 is vehicle i's leader. With
    several advised cars, the ones after the ego are ``advised_<index>``."""
    ids = [EGO_ID, *human_ids(num_vehicles)]
    width = len(str(num_vehicles - 1))
    for index in advised_indices(num_vehicles, advised)[1:]:
        ids[index] = f"advised_{index:0{width}d}"
    return ids


# --------------------------------------------------------------------------- files


@dataclass(frozen=True)
class RingFiles:
    """The cached SUMO inputs of one scenario."""

    net_file: Path
    vtype_file: Path
    edges: tuple[str, ...]
    #: Length of every arc (m); arc i starts ``i * edge_length`` metres along the ring.
    edge_length: float


def network_key(scenario: ScenarioConfig) -> str:
    """Hash of what changes the network: the ring's length, its arcs and its speed limit."""
    fields = {
        "format": FORMAT_VERSION,
        "circumference": scenario.circumference,
        "lane_speed_limit": scenario.lane_speed_limit,
        "arcs": NUM_ARCS,
        "lanes": scenario.lanes,
    }
    return sha256_of(fields)[:16]


def vtype_key(scenario: ScenarioConfig) -> str:
    return sha256_of({"format": FORMAT_VERSION, **_vtype_attributes(scenario)})[:16]


def netconvert_binary() -> str:
    """The ``netconvert`` of the eclipse-sumo wheel (the one libsumo was built with)."""
    try:
        import sumolib

        binary = sumolib.checkBinary("netconvert")
    except (ImportError, OSError, SystemExit):
        binary = ""
    if not binary or not (Path(binary).is_file() or shutil.which(binary)):
        raise SimulationError(
            "netconvert was not found (it ships with SUMO): install the eclipse-sumo package "
            "of the same release as libsumo, e.g. `pip install eclipse-sumo==1.28.0`."
        )
    return binary


def build_ring(
    scenario: ScenarioConfig | None = None,
    directory: Path | None = None,
    netconvert: Callable[[], str] = netconvert_binary,
) -> RingFiles:
    """The scenario's network and vType files, built once and then read from the cache."""
    scenario = scenario or ScenarioConfig()
    directory = directory or cache_dir()
    directory.mkdir(parents=True, exist_ok=True)
    net_file = directory / f"ring-{network_key(scenario)}.net.xml"
    vtype_file = directory / f"vtypes-{vtype_key(scenario)}.add.xml"
    if not net_file.is_file():
        _build_network(scenario, net_file, netconvert())
    if not vtype_file.is_file():
        _atomic_write_text(vtype_file, _vtype_xml(scenario))
    files = RingFiles(net_file, vtype_file, edge_ids(), scenario.circumference / NUM_ARCS)
    check_network(files, scenario)
    return files


def check_network(files: RingFiles, scenario: ScenarioConfig) -> None:
    """Refuse a cached network that is not this ring (SUMO itself can crash on some)."""

    def bad(reason: str) -> SimulationError:
        return SimulationError(
            f"the cached ring network {files.net_file} is not a usable SUMO network ({reason}): "
            "delete it and it is rebuilt."
        )

    try:
        root = ElementTree.parse(files.net_file).getroot()
    except (ElementTree.ParseError, OSError) as exc:
        raise bad(str(exc)) from None
    # Per arc, its lanes' lengths: every lane of the ring must add up to the circumference.
    lanes: dict[str, list[float]] = {}
    for edge in root.iter("edge"):
        if edge.get("function") != "internal":
            lanes[edge.get("id", "")] = [float(x.get("length", "nan")) for x in edge.iter("lane")]
    width = scenario.lanes
    if root.tag != "net" or set(lanes) != set(files.edges):
        raise bad(f"expected the edges {', '.join(files.edges)}")
    if any(len(arc) != width for arc in lanes.values()):
        raise bad(f"expected {width} lane(s) on every edge")
    for index in range(width):
        if not abs(sum(arc[index] for arc in lanes.values()) - scenario.circumference) <= 0.5:
            raise bad(f"its lane {index} does not add up to {scenario.circumference:g} m")


def _build_network(scenario: ScenarioConfig, target: Path, binary: str) -> None:
    with tempfile.TemporaryDirectory(dir=target.parent, prefix=".ring-") as tmp:
        work = Path(tmp)
        (work / "ring.nod.xml").write_text(_nodes_xml(scenario), encoding="utf-8")
        (work / "ring.edg.xml").write_text(_edges_xml(scenario), encoding="utf-8")
        output = work / "ring.net.xml"
        command = [
            binary,
            "--node-files", str(work / "ring.nod.xml"),
            "--edge-files", str(work / "ring.edg.xml"),
            "--output-file", str(output),
            # Without internal junction lanes the four arcs add up to the circumference
            # exactly and a vehicle's odometer maps to its place on the ring.
            "--no-internal-links", "true",
            "--no-turnarounds", "true",
            "--offset.disable-normalization", "true",
        ]  # fmt: skip
        try:
            done = subprocess.run(command, capture_output=True, text=True, timeout=120)
        except OSError as exc:
            raise SimulationError(f"netconvert at {binary} could not be run: {exc}.") from None
        if done.returncode != 0 or not output.is_file():
            detail = (done.stderr or done.stdout).strip().splitlines()
            reason = detail[-1] if detail else f"exit status {done.returncode}"
            raise SimulationError(f"netconvert failed to build the ring network: {reason}.")
        _fsync(output)
        os.replace(output, target)


def _nodes_xml(scenario: ScenarioConfig) -> str:
    radius = scenario.circumference / (2 * math.pi)
    lines = ["<nodes>"]
    for i in range(NUM_ARCS):
        x, y = _on_circle(radius, i / NUM_ARCS)
        lines.append(f'    <node id="n{i}" x="{x:.6f}" y="{y:.6f}" type="priority"/>')
    lines.append("</nodes>")
    return "\n".join(lines) + "\n"


def _edges_xml(scenario: ScenarioConfig, points_per_arc: int = 24) -> str:
    radius = scenario.circumference / (2 * math.pi)
    arc_length = scenario.circumference / NUM_ARCS
    lines = ["<edges>"]
    for i, edge in enumerate(edge_ids()):
        shape = " ".join(
            "{:.6f},{:.6f}".format(*_on_circle(radius, (i + j / points_per_arc) / NUM_ARCS))
            for j in range(points_per_arc + 1)
        )
        # An explicit length: the polyline's chords are slightly shorter than the arc.
        lines.append(
            f'    <edge id="{edge}" from="n{i}" to="n{(i + 1) % NUM_ARCS}" '
            f'numLanes="{scenario.lanes}" '
            f'speed="{scenario.lane_speed_limit!r}" length="{arc_length!r}" shape="{shape}"/>'
        )
    lines.append("</edges>")
    return "\n".join(lines) + "\n"


def _on_circle(radius: float, turn: float) -> tuple[float, float]:
    angle = 2 * math.pi * turn
    return radius * (1 + math.cos(angle)), radius * (1 + math.sin(angle))


def _vtype_attributes(scenario: ScenarioConfig) -> dict[str, Any]:
    return {
        "carFollowModel": "IDM",
        "accel": scenario.accel,
        "decel": scenario.decel,
        "tau": scenario.tau,
        "minGap": scenario.min_gap,
        "delta": scenario.idm_delta,
        "maxSpeed": scenario.max_speed,
        "speedDev": scenario.speed_dev,
        "length": scenario.vehicle_length,
        "sigma": scenario.sigma,
        "emissionClass": EMISSION_CLASS,
    } | _lane_change_attributes(scenario)


def _lane_change_attributes(scenario: ScenarioConfig) -> dict[str, Any]:
    """LC2013 and its eagerness, on a ring of several lanes only: one lane's vType file
    (and its cache key) stays what it was."""
    if scenario.lanes == 1:
        return {}
    return {
        "laneChangeModel": "LC2013",
        "lcStrategic": scenario.lc_strategic,
        "lcCooperative": scenario.lc_cooperative,
        "lcSpeedGain": scenario.lc_speed_gain,
        "lcKeepRight": scenario.lc_keep_right,
    }


def _vtype_xml(scenario: ScenarioConfig) -> str:
    human = _vtype_attributes(scenario)
    # The ego is the human type without sigma during warm-up (design §1.1); after warm-up its
    # speed is commanded and its minGap lowered through libsumo.
    ego = {**human, "sigma": 0.0}

    def element(type_id: str, attrs: dict[str, Any]) -> str:
        body = " ".join(f'{key}="{value!r}"' if isinstance(value, float) else f'{key}="{value}"'
                        for key, value in attrs.items())  # fmt: skip
        return f'    <vType id="{type_id}" {body}/>'

    return "\n".join(["<additional>", element(HUMAN_TYPE, human), element(EGO_TYPE, ego),
                      "</additional>", ""])  # fmt: skip


def _atomic_write_text(target: Path, text: str) -> None:
    handle, name = tempfile.mkstemp(dir=target.parent, prefix=f".{target.name}.")
    try:
        with os.fdopen(handle, "w", encoding="utf-8") as stream:
            stream.write(text)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(name, target)
    except BaseException:
        Path(name).unlink(missing_ok=True)
        raise


def _fsync(path: Path) -> None:
    with open(path, "rb") as stream:
        os.fsync(stream.fileno())


# --------------------------------------------------------------------------- t = 0


#: What SUMO adds to minGap between bumpers when it packs vehicles with departPos="free"
#: (SUMO 1.14.1, the authors' version: front bumpers length + minGap + 0.1 m apart).
PLATOON_SLACK = 0.1


def initial_positions(scenario: ScenarioConfig, rng: np.random.Generator) -> np.ndarray:
    """Front-bumper positions along the ring (m, in [0, L)), ego first, in driving order.

    ``"platoons"`` (the authors' start, deterministic, ``rng`` unused): ceil(N/2) vehicles
    packed from the start of arc 0 and floor(N/2) from the start of the opposite arc (L/2),
    all standing, front bumpers ``length + minGap + 0.1`` m apart; the ego is the rearmost
    car of the first platoon. As SUMO 1.14.1 placed them, each platoon's rearmost front
    bumper is at its arc's start (its rear overhangs the arc before).

    ``"random"``: the free road ``L − N·(length + minGap)`` is cut at N − 1 uniform points
    (a flat Dirichlet), so every bumper-to-bumper gap is at least minGap and the mean gap is
    L/N − length; the whole platoon is rotated by a uniform offset. ``"uniform"``: equal gaps.
    """
    n = scenario.num_vehicles
    if scenario.initial_state == "platoons":
        return _platoon_positions(scenario)
    free = scenario.circumference - n * (scenario.vehicle_length + scenario.min_gap)
    if free <= 0:
        raise UserError(
            f"a ring of {scenario.circumference:g} m cannot hold {n} vehicles of "
            f"{scenario.vehicle_length:g} m with {scenario.min_gap:g} m gaps: lengthen "
            "scenario.circumference or lower scenario.num_vehicles."
        )
    if scenario.initial_state == "random":
        gaps = scenario.min_gap + free * rng.dirichlet(np.ones(n))
    else:
        gaps = np.full(n, scenario.circumference / n - scenario.vehicle_length)
    # gaps[i] is the gap in front of vehicle i: its leader's front is gap + length ahead.
    steps = gaps + scenario.vehicle_length
    offset = rng.uniform(0.0, scenario.circumference)
    fronts = offset + np.concatenate([[0.0], np.cumsum(steps[:-1])])
    return np.mod(fronts, scenario.circumference)


def _platoon_positions(scenario: ScenarioConfig) -> np.ndarray:
    n = scenario.num_vehicles
    spacing = scenario.vehicle_length + scenario.min_gap + PLATOON_SLACK
    half = scenario.circumference / 2
    first = math.ceil(n / 2)
    # The first platoon is the longer one; its lead car must leave minGap to the rear of
    # the other platoon, whose rearmost car's front is at L/2 (the opposite arc's start).
    needed = scenario.vehicle_length + (first - 1) * spacing + scenario.min_gap
    if needed > half:
        raise UserError(
            f"a platoon of {first} vehicles needs {needed:g} m, more than half the "
            f"{scenario.circumference:g} m ring: lengthen scenario.circumference, lower "
            "scenario.num_vehicles or set scenario.initial_state to 'random' or 'uniform'."
        )
    # departPos="free" puts a lane's first vehicle's front at 0 and each next one's at the
    # last one's front + minGap + length + POSITION_EPS (0.1 m): measured in 1.14.1 and 1.28.
    platoon_a = spacing * np.arange(first)
    platoon_b = half + spacing * np.arange(n - first)
    return np.concatenate([platoon_a, platoon_b])


def route_laps(scenario: ScenarioConfig, sim_steps: int) -> int:
    """Laps a route must hold so that no vehicle, even at max_speed, reaches its end."""
    reach = scenario.max_speed * scenario.step_length * max(sim_steps, 1)
    return math.ceil(reach / scenario.circumference) + 2


def populate(
    sumo: Any,
    files: RingFiles,
    scenario: ScenarioConfig,
    positions: np.ndarray,
    laps: int,
) -> list[str]:
    """Add one looping route per arc and every vehicle (standing) through libsumo.

    Returns the vehicle ids in ring order, the ego first. The vehicles enter on the next
    simulation step; ``departPos`` is the front bumper, so a car may start straddling an
    arc's beginning.
    """
    edges = files.edges
    for start in range(len(edges)):
        loop = edges[start:] + edges[:start]
        sumo.route.add(f"ring_{start}", list(loop) * laps)
    ids = vehicle_ids(scenario.num_vehicles, scenario.advised)
    advised = {ids[i] for i in advised_indices(scenario.num_vehicles, scenario.advised)}
    for index, (vid, front) in enumerate(zip(ids, positions, strict=True)):
        arc = min(int(front // files.edge_length), len(edges) - 1)
        sumo.vehicle.add(
            vid,
            f"ring_{arc}",
            typeID=EGO_TYPE if vid in advised else HUMAN_TYPE,
            depart="now",
            # Several lanes: the cars in ring order take the lanes in turn (the ego lane 0),
            # so each lane starts with the same share of the ring's cars and gaps.
            departLane=str(index % scenario.lanes),
            departPos=repr(float(front - arc * files.edge_length)),
            departSpeed="0",
        )
    return ids


def sumo_command(files: RingFiles, scenario: ScenarioConfig, sumo_seed: int) -> list[str]:
    """SUMO's command line for the ring (design §1.1's options)."""
    command = [
        "sumo",
        "--net-file", str(files.net_file),
        "--additional-files", str(files.vtype_file),
        "--step-length", repr(scenario.step_length),
        "--seed", str(int(sumo_seed)),
        # 'warn' keeps both cars (SUMO's default 'teleport' silently removes the ego).
        "--collision.action", "warn",
        "--collision.check-junctions", "true",
        "--time-to-teleport", "-1",
        "--no-step-log", "true",
        "--no-warnings", "true",
        "--duration-log.disable", "true",
    ]  # fmt: skip
    return command

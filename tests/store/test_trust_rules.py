"""The rules a store from elsewhere is held to, one by one on real files (no SUMO): ids and
file paths of manifests, strictly parsed configs, resume checkpoints that are data only,
and weights checked against the config; ``report --out``'s ledger is in
tests/report/test_report_export.py."""

from __future__ import annotations

import hashlib
import io
import json
import pickle
import shutil
import zipfile
from pathlib import Path

import numpy as np
import pytest

from perp_cli.errors import ArtifactError, ArtifactValueError, UserError
from perp_cli.policies import checkpoint
from perp_cli.store import ArtifactStore, manifest_rules
from perp_cli.store.manifest import Manifest, check_manifest

ROOT = Path(__file__).resolve().parents[2]
SHIPPED = [ROOT / "experiments" / "results" / "paper", ROOT / "experiments" / "results" / "twin"]


class _Touch:
    """Unpickled, it creates ``marker``."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (exec, (f"import pathlib; pathlib.Path({str(self.marker)!r}).touch()",))


# --------------------------------------------------------------------------- manifests


def test_every_shipped_manifest_keeps_to_the_rules():
    checked = 0
    for store in SHIPPED:
        for path in sorted(store.glob("*/*/manifest.json")):
            check_manifest(Manifest.model_validate_json(path.read_text()))
            checked += 1
    assert checked >= 40


@pytest.mark.parametrize(
    ("kind", "text", "ok"),
    [
        ("pcp", "pcp-d20-4a9fe3972c4f", True),
        ("pcp", "pcp-d20-authors-4a9fe3972c4f", True),
        ("residual", "perp-d100-183e1e26d758", True),
        ("report", "report-447bc98ec1a2", True),
        ("pcp", "../../tmp/x", False),
        ("pcp", "pcp-d20-4a9fe3972c4f/..", False),
        ("pcp", "pcp-d20-4A9FE3972C4F", False),
        ("pcp", "pcp-d0-4a9fe3972c4f", False),
        ("pcp", "pcp-d20-4a9fe3972c4f\n", False),
        ("eval", "pcp-d20-4a9fe3972c4f", False),  # another kind's id
        ("residual", "xrp-d20-4a9fe3972c4f", False),
    ],
)
def test_ids_are_the_grammar_perp_writes(kind, text, ok):
    assert manifest_rules.is_artifact_id(kind, text) is ok
    if not ok:
        with pytest.raises(ArtifactValueError, match=r"not a .* artifact id perp writes"):
            manifest_rules.check_id(kind, text)


@pytest.mark.parametrize(
    ("path", "problem"),
    [
        ("model.zip", None),
        ("tensorboard/trial-0/trpo_1/events.out.tfevents.1.vm.2.0", None),
        ("../../../../etc/passwd", "leaves or re-enters"),
        ("tensorboard/../../x", "leaves or re-enters"),
        ("./model.zip", "leaves or re-enters"),
        ("a//b", "leaves or re-enters"),
        ("/etc/hostname", "absolute"),
        ("C:/x", "absolute"),
        ("a\\..\\b", "not a relative POSIX path"),
        ("", "not a relative POSIX path"),
        ("manifest.json", "the manifest itself"),
    ],
)
def test_file_paths_stay_in_their_artifact(path, problem):
    found = manifest_rules.file_path_problem(path)
    assert (found is None) if problem is None else (problem in found)


def _shipped_eval() -> Manifest:
    path = next(SHIPPED[0].glob("eval/*/manifest.json"))
    return Manifest.model_validate_json(path.read_text())


@pytest.mark.parametrize(
    ("edit", "key", "said"),
    [
        ({"delta": "abc"}, "delta", "'abc'"),
        ({"delta": "20"}, "delta", "'20'"),  # lax pydantic would take it
        ({"seed": True}, "seed", "True"),
        ({"policies": ["pcp", "nobody"]}, "policies.1", "'nobody'"),
        ({"scenario": {"max_speed": "35"}}, "scenario.max_speed", "'35'"),
        ({"eval": {"rollouts": 5.5}}, "eval.rollouts", "5.5"),
        ({"surprise": 1}, "surprise", "not a key of its kind"),
    ],
)
def test_a_config_value_perp_never_writes_is_one_sentence_naming_artifact_and_key(edit, key, said):
    manifest = _shipped_eval()
    config = {**manifest.config, **edit}
    with pytest.raises(ArtifactValueError) as caught:
        manifest_rules.parse_config("eval", manifest.id, config)
    message = str(caught.value)
    assert manifest.id in message and f"config key '{key}'" in message and said in message
    assert message.count(". ") == 0 and message.endswith(".")


def test_a_missing_key_is_named():
    manifest = _shipped_eval()
    config = {k: v for k, v in manifest.config.items() if k != "policies"}
    with pytest.raises(ArtifactValueError, match=r"config key 'policies' .* is missing"):
        manifest_rules.parse_config("eval", manifest.id, config)


def test_a_shipped_config_parses_to_the_cli_models():
    settings = _shipped_eval().model_copy()
    parsed = manifest_rules.parse_config("eval", settings.id, settings.config)
    assert parsed.scenario.max_speed == 35.0 and parsed.policies[0] in ("human", "osl")


def _store_with_a_shipped_pcp(tmp_path: Path) -> tuple[ArtifactStore, Path]:
    source = next(SHIPPED[0].glob("pcp/*"))
    target = tmp_path / "store" / "pcp" / source.name
    shutil.copytree(source, target)
    return ArtifactStore(tmp_path / "store"), target


def test_an_artifact_directory_that_is_a_link_is_refused(tmp_path):
    store, directory = _store_with_a_shipped_pcp(tmp_path)
    moved = tmp_path / "elsewhere"
    directory.rename(moved)
    directory.symlink_to(moved, target_is_directory=True)
    with pytest.raises(ArtifactValueError, match="is a link"):
        store.open("pcp", directory.name)
    checked, problems = store.verify()
    assert checked == 1 and len(problems) == 1 and "is a link" in problems[0]


def test_a_prefix_typed_as_a_path_is_refused_before_any_lookup(tmp_path):
    store, _ = _store_with_a_shipped_pcp(tmp_path)
    for typed in ("../pcp", "/etc", "pcp-d1/../.."):
        with pytest.raises(UserError, match="is not an artifact id or the start of one"):
            store.get(typed)


# --------------------------------------------------------------------------- weights


def test_weights_that_do_not_fit_the_config_are_one_sentence(tmp_path):
    from perp_cli.policies import pcp

    store, directory = _store_with_a_shipped_pcp(tmp_path)
    manifest = json.loads((directory / "manifest.json").read_text())
    manifest["config"]["pcp"]["net_arch"] = [32, 32]  # a valid config, not these weights
    (directory / "manifest.json").write_text(json.dumps(manifest))
    with pytest.raises(ArtifactValueError) as caught:
        pcp.load(store.open("pcp", directory.name))
    message = str(caught.value)
    assert directory.name in message and "do not fit its config" in message
    assert "(64, 3)" in message and "(32, 3)" in message


def _rewrite_member(path: Path, name: str, data: bytes | None) -> None:
    with zipfile.ZipFile(path) as source:
        members = [(i, source.read(i.filename)) for i in source.infolist() if i.filename != name]
    with zipfile.ZipFile(path, "w") as target:
        for info, content in members:
            target.writestr(info, content)
        if data is not None:
            target.writestr(name, data)


def _rehashed(store: ArtifactStore, directory: Path):
    manifest = json.loads((directory / "manifest.json").read_text())
    for record in manifest["files"]:
        target = directory / record["path"]
        record["sha256"] = hashlib.sha256(target.read_bytes()).hexdigest()
        record["bytes"] = target.stat().st_size
    (directory / "manifest.json").write_text(json.dumps(manifest))
    return store.open("pcp", directory.name)


def test_a_pickle_in_place_of_the_weights_is_refused_not_run(tmp_path):
    from perp_cli.policies import pcp

    store, directory = _store_with_a_shipped_pcp(tmp_path)
    marker = tmp_path / "PAYLOAD_RAN"
    _rewrite_member(directory / "model.zip", "policy.pth", pickle.dumps(_Touch(marker)))
    artifact = _rehashed(store, directory)
    for load in (pcp.load, pcp.load_model):
        with pytest.raises(ArtifactError, match=r"model\.zip cannot be read"):
            load(artifact)
    assert not marker.exists()


def test_a_zip_without_weights_is_one_sentence(tmp_path):
    from perp_cli.policies import pcp

    store, directory = _store_with_a_shipped_pcp(tmp_path)
    _rewrite_member(directory / "model.zip", "policy.pth", None)
    with pytest.raises(ArtifactError, match=r"has no policy\.pth: rebuild it with `perp train"):
        pcp.load(_rehashed(store, directory))


# --------------------------------------------------------------------------- checkpoints


def test_a_checkpoint_round_trips_exactly(tmp_path):
    import torch

    path = tmp_path / "c.ckpt"
    payload = {
        "format": 2,
        "python": (3, tuple(range(5)), None),
        "reward": np.float32(1.25),
        "length": np.int32(7),
        "state": {"state": 2**127 + 5, "inc": 3},
        "obs": np.arange(6, dtype=np.float32).reshape(2, 3),
        "nan": float("nan"),
        "files": {"trpo_1/events": b"\x00\x01binary"},
        "rows": [{"b": 1.0, "a": 0.1 + 0.2}],
    }
    parameters = {"policy": {"w": torch.ones(2, 2)}, "policy.optimizer": {"state": {0: {}}}}
    checkpoint.write(path, payload, parameters)
    read, params = checkpoint.read(path)
    assert read["python"] == payload["python"] and isinstance(read["python"][1], tuple)
    assert type(read["reward"]) is np.float32 and read["reward"] == np.float32(1.25)
    assert type(read["length"]) is np.int32
    assert read["state"] == payload["state"] and read["files"] == payload["files"]
    assert read["obs"].dtype == np.float32 and np.array_equal(read["obs"], payload["obs"])
    assert np.isnan(read["nan"]) and read["rows"] == payload["rows"]
    assert list(read["rows"][0]) == ["b", "a"], "a curve row keeps its column order"
    assert torch.equal(params["policy"]["w"], torch.ones(2, 2))
    assert 0 in params["policy.optimizer"]["state"]


def _framed(data: bytes, magic: bytes = checkpoint.MAGIC) -> bytes:
    return magic + hashlib.sha256(data).digest() + data


def _zip(**members: bytes) -> bytes:
    body = io.BytesIO()
    with zipfile.ZipFile(body, "w") as archive:
        for name, data in members.items():
            archive.writestr(name, data)
    return body.getvalue()


def _npz(**arrays) -> bytes:
    out = io.BytesIO()
    np.savez(out, **arrays)
    return out.getvalue()


def _members(**override: bytes) -> dict[str, bytes]:
    import torch

    parameters = io.BytesIO()
    torch.save({"policy": {}}, parameters)
    members = {
        "state.json": json.dumps({"format": 2}).encode(),
        "arrays.npz": _npz(a=np.zeros(2)),
        "parameters.pth": parameters.getvalue(),
    }
    return {**members, **override}


@pytest.mark.parametrize(
    ("planted", "said"),
    [
        ("first format", "a pickle, which perp no longer opens"),
        ("object array", "corrupted (ValueError)"),
        ("pickled parameters", "corrupted (UnpicklingError)"),
        ("other members", "other members than a checkpoint's"),
        ("not a zip", "corrupted (BadZipFile)"),
        ("bad sha256", "its sha256 does not match"),
        ("no magic", "not a perp checkpoint"),
        ("dangling array", "an array it does not hold"),
    ],
)
def test_a_planted_checkpoint_is_unusable_and_runs_nothing(tmp_path, planted, said):
    marker = tmp_path / "PAYLOAD_RAN"
    live = pickle.dumps({"format": 1, "model": _Touch(marker)})
    if planted == "first format":
        raw = _framed(live, b"PERPCKP1")
    elif planted == "object array":
        arrays = _npz(a=np.array([_Touch(marker)], dtype=object))
        raw = _framed(_zip(**_members(**{"arrays.npz": arrays})))
    elif planted == "pickled parameters":
        raw = _framed(_zip(**_members(**{"parameters.pth": live})))
    elif planted == "other members":
        raw = _framed(_zip(**_members(**{"code.pkl": live})))
    elif planted == "not a zip":
        raw = _framed(live)
    elif planted == "bad sha256":
        raw = checkpoint.MAGIC + b"\x00" * 32 + _zip(**_members())
    elif planted == "no magic":
        raw = live
    else:
        state = json.dumps({"format": 2, "x": {"$array": "a9"}}).encode()
        raw = _framed(_zip(**_members(**{"state.json": state})))
    path = tmp_path / "trial-0.ckpt"
    path.write_bytes(raw)
    with pytest.raises(checkpoint.Unusable) as caught:
        checkpoint.read(path)
    assert said in str(caught.value)
    assert not marker.exists()
    pickle.loads(live)
    assert marker.exists(), "the planted payload was live"

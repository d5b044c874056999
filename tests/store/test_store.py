"""The artifact store on real files: ids, manifests, verification, atomic and concurrent builds."""

from __future__ import annotations

import json
import multiprocessing as mp
import os

import pytest
from typer.testing import CliRunner

from perp_cli.cli import app
from perp_cli.errors import ArtifactError, UserError
from perp_cli.store import ArtifactStore, Manifest, artifact_id
from perp_cli.store.staleness import Upstream, stale_reasons


def _write(files: dict[str, str]):
    def make(directory):
        for name, text in files.items():
            (directory / name).write_text(text)
        return {"lines": len(files)}

    return make


def _pcp_config(iterations: int = 1) -> dict:
    """The smallest config a pcp manifest may hold: the store parses it as perp wrote it."""
    return {"delta": 20, "seed": 0, "scenario": {}, "pcp": {"iterations": iterations}}


#: An id perp could write: the store makes no path of any other.
PCP_ID = artifact_id("pcp", _pcp_config(), [], "pcp-d20")


def _build(store, config=None, files=None, inputs=(), **kwargs):
    config = config if config is not None else _pcp_config()
    aid = artifact_id("pcp", config, inputs, "pcp-d20")
    return store.build(
        "pcp",
        aid,
        config=config,
        seed=0,
        inputs=list(inputs),
        make=_write(files or {"model.zip": "weights"}),
        **kwargs,
    )


def test_same_config_same_id_and_any_change_a_new_one(tmp_path):
    base = {"pcp": {"iterations": 5, "gamma": 0.99}, "scenario": {"circumference": 640.0}}
    same = json.loads(json.dumps(base))
    assert artifact_id("pcp", base, [], "pcp") == artifact_id("pcp", same, [], "pcp")
    changed = {**base, "pcp": {**base["pcp"], "gamma": 0.98}}
    assert artifact_id("pcp", base, [], "pcp") != artifact_id("pcp", changed, [], "pcp")
    assert artifact_id("pcp", base, [], "pcp") != artifact_id("dti", base, [], "pcp")
    store = ArtifactStore(tmp_path)
    upstream, _ = _build(store)
    assert artifact_id("dti", base, [upstream], "dti") != artifact_id("dti", base, [], "dti")


def test_manifest_validates_and_round_trips(tmp_path):
    store = ArtifactStore(tmp_path)
    artifact, cached = _build(store)
    assert not cached
    raw = (artifact.path / "manifest.json").read_text()
    manifest = Manifest.model_validate_json(raw)
    assert Manifest.model_validate(json.loads(manifest.model_dump_json())) == manifest
    assert manifest.files[0].path == "model.zip" and manifest.files[0].bytes == 7
    assert manifest.environment.python and manifest.seed == 0
    assert manifest.metrics == {"lines": 1}
    # The machine's CPU is recorded (float32 kernels are chosen per CPU); a manifest written
    # before it was still validates.
    assert manifest.environment.cpu and "numpy SIMD" in manifest.environment.cpu
    older = json.loads(raw)
    del older["environment"]["cpu"]
    assert Manifest.model_validate(older).environment.cpu is None


def test_rebuild_is_cached_unless_forced(tmp_path):
    store = ArtifactStore(tmp_path)
    _build(store)
    again, cached = _build(store, files={"model.zip": "other"})
    assert cached and again.file("model.zip").read_text() == "weights"
    forced, cached = _build(store, files={"model.zip": "other"}, force=True)
    assert not cached and forced.file("model.zip").read_text() == "other"
    assert len(store.manifests()) == 1


def test_edited_or_deleted_file_fails_verify_naming_it(tmp_path):
    store = ArtifactStore(tmp_path)
    artifact, _ = _build(store, files={"model.zip": "weights", "curve.parquet": "rows"})
    (artifact.path / "model.zip").write_text("tampered")
    (artifact.path / "curve.parquet").unlink()
    checked, problems = store.verify()
    assert checked == 1 and len(problems) == 2
    assert any(artifact.id in p and "model.zip" in p for p in problems)
    assert any("curve.parquet" in p and "missing" in p for p in problems)
    with pytest.raises(ArtifactError, match=r"model\.zip|curve\.parquet"):
        store.open("pcp", artifact.id)
    result = CliRunner().invoke(app, ["artifacts", "verify", "--artifacts", str(tmp_path)])
    assert result.exit_code == 1
    assert "model.zip" in result.output and artifact.id in result.output


def test_invalid_manifest_is_a_clear_error(tmp_path):
    store = ArtifactStore(tmp_path)
    artifact, _ = _build(store)
    (artifact.path / "manifest.json").write_text('{"kind": "pcp"')
    with pytest.raises(ArtifactError, match=r"invalid manifest\.json"):
        store.open("pcp", artifact.id)
    runner = CliRunner()
    result = runner.invoke(app, ["artifacts", "show", artifact.id, "--artifacts", str(tmp_path)])
    assert result.exit_code == 1 and "Traceback" not in result.output
    result = runner.invoke(app, ["artifacts", "verify", "--artifacts", str(tmp_path)])
    assert result.exit_code == 1 and "invalid manifest.json" in result.output


@pytest.mark.parametrize("failure", [RuntimeError("boom"), KeyboardInterrupt()])
def test_failed_build_leaves_nothing(tmp_path, failure):
    store = ArtifactStore(tmp_path)

    def make(directory):
        (directory / "model.zip").write_text("half")
        raise failure

    with pytest.raises(type(failure)):
        store.build("pcp", PCP_ID, config=_pcp_config(), seed=0, inputs=[], make=make)
    assert store.manifests() == []
    assert list((tmp_path / ".tmp").iterdir()) == []
    assert not (tmp_path / "pcp" / PCP_ID).exists()
    artifact, cached = store.build(
        "pcp", PCP_ID, config=_pcp_config(), seed=0, inputs=[], make=_write({"model.zip": "ok"})
    )
    assert not cached and artifact.file("model.zip").read_text() == "ok"


def _concurrent_build(root, barrier, queue):
    import time

    store = ArtifactStore(root)

    def make(directory):
        (directory / "model.zip").write_text(f"from {os.getpid()}")
        time.sleep(0.3)  # widen the window in which both processes are building
        return {}

    barrier.wait()
    artifact, cached = store.build(
        "pcp", PCP_ID, config=_pcp_config(), seed=0, inputs=[], make=make
    )
    queue.put((cached, artifact.file("model.zip").read_text()))


def test_two_processes_building_the_same_id_end_with_one_intact_artifact(tmp_path):
    ctx = mp.get_context("fork")
    barrier, queue = ctx.Barrier(2), ctx.Queue()
    workers = [
        ctx.Process(target=_concurrent_build, args=(tmp_path, barrier, queue)) for _ in range(2)
    ]
    for worker in workers:
        worker.start()
    for worker in workers:
        worker.join(timeout=30)
    results = sorted(queue.get(timeout=5) for _ in workers)
    assert [cached for cached, _ in results] == [False, True]
    assert results[0][1] == results[1][1]
    store = ArtifactStore(tmp_path)
    assert store.verify() == (1, [])


def test_store_path_that_is_a_file_is_a_clear_error(tmp_path):
    path = tmp_path / "afile"
    path.write_text("x")
    with pytest.raises(UserError, match="is a file"):
        ArtifactStore(path)
    result = CliRunner().invoke(app, ["artifacts", "list", "--artifacts", str(path)])
    assert result.exit_code == 2 and "is a file" in result.output


def test_store_below_a_file_is_a_clear_error(tmp_path):
    (tmp_path / "afile").write_text("x")
    with pytest.raises(UserError, match="not a directory"):
        _build(ArtifactStore(tmp_path / "afile" / "store"))


def test_artifacts_list_and_show(tmp_path):
    store = ArtifactStore(tmp_path)
    artifact, _ = _build(store)
    runner = CliRunner()
    listed = runner.invoke(app, ["artifacts", "list", "--artifacts", str(tmp_path)])
    assert listed.exit_code == 0 and artifact.id[:8] in listed.output
    empty = runner.invoke(app, ["artifacts", "list", "--kind", "dti", "--artifacts", str(tmp_path)])
    assert empty.exit_code == 0 and artifact.id[:8] not in empty.output
    shown = runner.invoke(app, ["--artifacts", str(tmp_path), "artifacts", "show", artifact.id])
    assert shown.exit_code == 0 and "config_sha256" in shown.output
    verified = runner.invoke(
        app, ["artifacts", "verify", artifact.id, "--artifacts", str(tmp_path)]
    )
    assert verified.exit_code == 0 and "1 artifact" in verified.output


def test_read_only_store_is_read_through_and_never_written(tmp_path):
    shipped = ArtifactStore(tmp_path / "shipped")
    artifact, _ = _build(shipped)
    user = ArtifactStore(tmp_path / "user", read_only=[tmp_path / "shipped"])
    assert user.exists("pcp", artifact.id)
    assert user.open("pcp", artifact.id).path == artifact.path
    assert [m.id for m in user.manifests()] == [artifact.id]
    again, cached = _build(user)
    assert cached and again.path == artifact.path
    other, cached = _build(user, config=_pcp_config(2))
    assert not cached and other.path.parent.parent == tmp_path / "user"
    assert [m.id for m in shipped.manifests()] == [artifact.id]


def test_staging_left_by_a_killed_build_is_cleaned_by_the_next(tmp_path):
    """SIGKILL skips every finally: the next build removes what it left, not live builds."""
    store = ArtifactStore(tmp_path)
    _build(store)
    stale = tmp_path / ".tmp" / "pcp-d20-dead-abc123"
    stale.mkdir()
    (stale / "model.zip").write_text("half")
    _build(store, config=_pcp_config(3))
    assert not stale.exists()


# --------------------------------------------------------------------------- staleness


def _dataset_config() -> dict:
    return {"delta": 20, "seed": 0, "scenario": {}, "collect": {}}


def _build_dataset(store, pcp, rows: str, aid: str | None = None, **kwargs):
    """A dataset artifact on ``pcp``; ``aid``: under the id of a dataset made earlier."""
    config = _dataset_config()
    aid = aid or artifact_id("dataset", config, [pcp], "dataset-d20")
    make = _write({"w.parquet": rows})
    return store.build("dataset", aid, config=config, seed=0, inputs=[pcp], make=make, **kwargs)


def _stale_chain(store):
    """A PCP, a dataset made from it, then the PCP forced with other weights: (the PCP as it
    was, the PCP as it is, the dataset)."""
    pcp, _ = _build(store)
    dataset, _ = _build_dataset(store, pcp, "rows")
    rebuilt, _ = _build(store, files={"model.zip": "other weights"}, force=True)
    return pcp, rebuilt, dataset


def test_staleness_is_a_function_of_manifests_alone(tmp_path):
    store = ArtifactStore(tmp_path)
    before, after, dataset = _stale_chain(store)
    record = dataset.manifest.inputs[0]

    def upstream(manifest, digest):
        return lambda rec: Upstream(manifest, digest) if rec.id == record.id else None

    (reason,) = stale_reasons(dataset.manifest, upstream(after.manifest, "another digest"))
    assert after.id in reason and "rebuilt after it was used, with different files" in reason
    # Not rebuilt (the recorded manifest), or rebuilt with the same files: not stale.
    assert stale_reasons(dataset.manifest, upstream(after.manifest, record.manifest_sha256)) == []
    assert stale_reasons(dataset.manifest, upstream(before.manifest, "another digest")) == []
    # A record made before content hashes were kept: any rebuild counts.
    old = dataset.manifest.model_copy(
        update={"inputs": [record.model_copy(update={"content_sha256": None})]}
    )
    assert stale_reasons(old, upstream(before.manifest, "another digest"))
    # Absent (the shipped store leaves out the DTI's datasets): cannot be checked, not counted.
    assert stale_reasons(dataset.manifest, lambda rec: None) == []

    def broken(rec):
        raise ArtifactError("pcp artifact x has an invalid manifest.json")

    assert stale_reasons(dataset.manifest, broken) == [
        "pcp artifact x has an invalid manifest.json"
    ]
    # And the store's own reading agrees.
    assert store.stale_inputs(dataset) == [reason]


def test_a_stale_input_built_under_build_missing_is_walked_once(tmp_path, monkeypatch):
    """require finds it stale, the stage's build rebuilds it: one walk over its inputs,
    where there were three (require, common.build, store.build)."""
    from perp_cli.config import resolve_config
    from perp_cli.pipeline.runtime import Run
    from perp_cli.stages import common
    from perp_cli.store import reader

    store = ArtifactStore(tmp_path)
    _, pcp, dataset = _stale_chain(store)
    walks = []

    def counted(manifest, lookup):
        walks.append(manifest.id)
        return stale_reasons(manifest, lookup)

    monkeypatch.setattr(reader, "stale_reasons", counted)
    run = Run(cfg=resolve_config(), store=store, build_missing=True, command=["pytest"])
    said = []
    monkeypatch.setattr(run, "log", said.append)

    def rebuild():
        artifact, cached = common.build(
            run, "dataset", dataset.id, _dataset_config(), [pcp], _write({"w.parquet": "new"})
        )
        assert not cached
        return artifact

    again = common.require(run, "dataset", dataset.id, "dataset", "perp collect", rebuild)
    assert walks == [dataset.id]
    assert again.file("w.parquet").read_text() == "new"
    assert any("rebuilding the stale dataset" in line for line in said)
    assert any(line.startswith(f"rebuilding {dataset.id}: ") for line in said)
    # Now fresh: served, one walk more, no build.
    assert common.existing(run, "dataset", dataset.id).id == dataset.id
    assert walks == [dataset.id, dataset.id]


def test_a_build_forced_by_another_process_meanwhile_is_served_not_redone(tmp_path):
    """The stale verdict handed to a build holds only for the manifest it was made on."""
    store = ArtifactStore(tmp_path)
    _, pcp, dataset = _stale_chain(store)
    assert store.lookup("dataset", dataset.id).stale
    # Another process rebuilds the dataset on the new PCP before this one gets to it.
    _, cached = _build_dataset(ArtifactStore(tmp_path), pcp, "theirs", dataset.id, force=True)
    assert not cached
    served, cached = _build_dataset(store, pcp, "ours", dataset.id)
    assert cached and served.file("w.parquet").read_text() == "theirs"

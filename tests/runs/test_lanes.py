"""Lanes sized to the machine (design §6.4): ``--jobs N`` splits the cores between the lanes,
each lane's job runs its share of threads and, in an eval, of rollout workers, and no id
moves."""

from __future__ import annotations

import os

import pytest

from perp_cli.runs import lanes, sweep
from perp_cli.runs.lanes import Lane, lane_argv, lane_environment, split


@pytest.mark.parametrize(
    ("cores", "n", "shares"),
    [
        ((0, 1), 2, [(0,), (1,)]),
        ((0, 1), 1, [(0, 1)]),
        ((0, 1), 3, [(0,), (1,), (0,)]),  # more lanes than cores: one core each, in turn
        (tuple(range(5)), 2, [(0, 1, 2), (3, 4)]),
        ((2, 5, 7, 9), 2, [(2, 5), (7, 9)]),  # a taskset's cores, not 0..n-1
    ],
)
def test_the_lanes_split_the_cores(cores, n, shares):
    assert [lane.cores for lane in split(cores, n)] == shares


def test_two_lanes_on_two_cores_run_one_thread_each_and_say_so():
    two = split((0, 1), 2)
    env = lane_environment(two[0].threads, {"PATH": "/bin"})
    assert env == {"PATH": "/bin", **dict.fromkeys(lanes.THREAD_VARIABLES, "1")}
    assert lanes.describe(two, (0, 1)) == (
        "2 lane(s) on 2 core(s) (0-1): each lane's job runs 1 thread(s) (torch, numba, BLAS) "
        "and an eval 1 rollout worker(s)"
    )


def test_a_lower_thread_count_the_user_set_stays():
    env = lane_environment(4, {"OMP_NUM_THREADS": "2", "MKL_NUM_THREADS": "x"})
    assert env["OMP_NUM_THREADS"] == "2" and env["MKL_NUM_THREADS"] == "4"


def _jobs(make_run):
    run = make_run()
    return run, sweep.plan(run, [20], [0], ["vrp"], [])


def test_an_eval_gets_the_lanes_cores_as_rollout_workers_before_the_sweeps_sets(make_run):
    _, jobs = _jobs(make_run)
    evaluation = next(j for j in jobs if j.kind == "eval")
    shared = ["--artifacts", "/s", "--set", "eval.jobs=3"]
    argv = lane_argv(evaluation, [*evaluation.argv, *shared], Lane(0, (0, 1)))
    assert argv == [*evaluation.argv, "--set", "eval.jobs=2", *shared]  # the last --set wins
    pcp = next(j for j in jobs if j.kind == "pcp")
    assert lane_argv(pcp, [*pcp.argv, *shared], Lane(0, (0, 1))) == [*pcp.argv, *shared]
    assert lane_argv(evaluation, list(evaluation.argv), Lane(0, (0,))) == list(evaluation.argv)


def test_a_lanes_settings_move_no_id(make_run):
    """``eval.jobs`` is NotHashed: a lane's rollout workers leave every id of the grid."""
    _, jobs = _jobs(make_run)
    again = sweep.plan(make_run("eval.jobs=2"), [20], [0], ["vrp"], [])
    assert [j.artifact_id for j in again] == [j.artifact_id for j in jobs]


def test_the_local_executor_runs_each_job_in_a_free_lane(monkeypatch, make_run):
    _, jobs = _jobs(make_run)
    seen = []

    def fake_run(argv, log, env, artifact_id):
        seen.append((argv, env["OMP_NUM_THREADS"], env["NUMBA_NUM_THREADS"], artifact_id))
        return lanes.Outcome(0)

    monkeypatch.setattr(lanes, "run_command", fake_run)
    submit, close = lanes.local_executor(1, cores=(0, 1))
    evaluation = next(j for j in jobs if j.kind == "eval")
    assert submit(evaluation, list(evaluation.argv), os.devnull).result() == lanes.Outcome(0)
    close()
    ((argv, omp, numba, aid),) = seen
    assert (omp, numba, aid) == ("2", "2", evaluation.artifact_id)
    assert argv[-2:] == ["--set", "eval.jobs=2"]


def test_the_sweep_says_the_cores_its_lanes_use(capsys):
    from perp_cli.cli.sweep_command import _executor

    _, close = _executor("local", None, 2)
    close()
    cores = lanes.machine_cores()
    assert f"2 lane(s) on {len(cores)} core(s)" in capsys.readouterr().err


def test_rollout_workers_start_with_one_thread_each(monkeypatch):
    from perp_cli.pipeline import rollouts

    monkeypatch.setenv("OMP_NUM_THREADS", "2")
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    with rollouts._one_thread_each():
        assert os.environ["OMP_NUM_THREADS"] == os.environ["NUMBA_NUM_THREADS"] == "1"
    assert os.environ["OMP_NUM_THREADS"] == "2" and "NUMBA_NUM_THREADS" not in os.environ


def test_a_grids_evals_skip_their_own_report(make_run):
    """The grid reads its evals itself: an eval job draws no report nobody sees."""
    import concurrent.futures as cf

    run, jobs = _jobs(make_run)
    argvs = {}

    def submit(job, argv, log):
        argvs[job.kind] = argv
        done: cf.Future[lanes.Outcome] = cf.Future()
        done.set_result(lanes.Outcome(0))
        return done

    sweep.execute(run, jobs, ["--artifacts", "/s"], submit, 2, run.store.root / "logs", print)
    evaluation = next(j for j in jobs if j.kind == "eval")
    assert argvs["eval"] == [*evaluation.argv, "--no-report", "--artifacts", "/s"]
    assert "--no-report" not in argvs["pcp"]

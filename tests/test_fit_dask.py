"""The fit on a real Dask cluster (LocalCluster, worker processes): the global stage's candidates
and multi-start, and the large simulation batches of the local passes, the ladder and the
statistics run on the workers, and the result equals the fit in this process bit for bit."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labrig import store
from labrig.cli import main
from labrig.fit import FitOptions, fit_data, load_fit_data
from labrig.fit.model import REMOTE_MIN_TRAJECTORIES, Parametrisation, SimSettings, \
    VelocityGroups
from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
from labrig.physics.params import load_motor

#: a small campaign and a small search: the comparison needs the same work twice, not a good fit
SPEC = SyntheticCampaign(amplitude_frequencies_hz=tuple(np.linspace(1000.0, 5000.0, 8)),
                         preload_targets_n=(3.0, 5.0, 8.0), n_loads=3, measure_cycles=40)
OPTS = FitOptions(search_points=8, search_starts=2, search_refine_nfev=3, max_passes=1,
                  max_nfev=2, search_settle_cycles=10, search_measure_cycles=10)


@pytest.fixture(scope="module")
def archive(tmp_path_factory):
    path = tmp_path_factory.mktemp("fitdask") / "campaign.h5"
    truth = load_motor("paper").replace(k3_n_per_m=1.5e9, mu=0.35)
    write_synthetic_campaign(path, truth, SPEC, seed=4)
    return path


def _search(result):
    return next(q for q in result.info["passes"] if q["pass"] == "global search")


def test_global_stage_on_workers_equals_local(cluster, archive):
    from dask.distributed import Client, get_task_stream

    with store.open(archive) as a:
        data = load_fit_data(a, motor="paper")
    local = fit_data(data, OPTS)
    with Client(cluster) as client, get_task_stream(client) as ts:
        remote = fit_data(data, OPTS, client=client)
    assert _search(remote)["dask"] and not _search(local)["dask"]
    # the candidates' costs and the multi-start end points are computed on the workers ...
    names = {t["key"].split("-")[0] for t in ts.data}
    assert {"candidate_costs", "refine_candidate"} <= names, names
    assert {t["worker"] for t in ts.data} <= set(cluster.scheduler_info["workers"])
    # ... and are the same numbers: the estimate and every cost agree exactly
    for key in ("best_cost", "nominal_cost", "start_costs", "end_costs", "estimate"):
        assert _search(remote)[key] == _search(local)[key], key
    assert remote.values == local.values


def _data(archive):
    with store.open(archive) as a:
        return load_fit_data(a, motor="paper")


def _task_names(ts) -> list[str]:
    return [t["key"].split("-")[0] for t in ts.data]


def test_batches_on_workers_equal_local_bit_for_bit(cluster, archive):
    """A Jacobian-like call (several motors over every point) in chunks on the workers gives
    the very numbers of the batch run here, and the cache then answers without a task."""
    from dask.distributed import Client, get_task_stream

    data = _data(archive)
    vt = data.velocity
    par = Parametrisation.at(data.motor, float(np.median(vt["frequency_hz"])))
    u0 = par.u_of(par.start)
    motors = [par.motor(u0 + 0.05 * k * np.eye(par.n)[k % par.n]) for k in range(4)]
    here = VelocityGroups(vt)
    settings = SimSettings(here.settle_cycles(motors[0]), None, data.steps_per_cycle)
    assert 4 * len(vt) >= REMOTE_MIN_TRAJECTORIES  # large enough to go to the workers
    expected = here.velocities_many(motors, settings)
    with Client(cluster) as client:
        there = VelocityGroups(vt, client)
        with get_task_stream(client) as ts:
            got = there.velocities_many(motors, settings)
        with get_task_stream(client) as ts_again:
            again = there.velocities_many(motors, settings)  # every trajectory in the cache
    names = _task_names(ts)
    assert set(names) == {"steady_velocity_halves"} and len(names) >= 2, names
    assert not ts_again.data
    for e, g, a in zip(expected, got, again):
        np.testing.assert_array_equal(g, e)  # NaN outside the rows in both, values exact
        np.testing.assert_array_equal(a, e)
    assert (there.calls, there.trajectories) == (here.calls, here.trajectories)


def test_local_stages_on_workers_equal_local(cluster, archive):
    """The fit without the global stage (local passes, the ladder and the statistics only):
    identical parameters, errors and chi-squared with the simulations on the workers, the
    same trajectories simulated (the cache works the same), and tasks did run there."""
    from dask.distributed import Client, get_task_stream

    data = _data(archive)
    opts = FitOptions(global_search=False, max_passes=2, max_nfev=3)
    local = fit_data(data, opts)
    with Client(cluster) as client, get_task_stream(client) as ts:
        remote = fit_data(data, opts, client=client)
    assert "steady_velocity_halves" in _task_names(ts)
    assert remote.values == local.values
    assert {n: p.std_error for n, p in remote.parameters.items()} == \
        {n: p.std_error for n, p in local.parameters.items()}
    assert remote.chi2 == local.chi2
    for key in ("simulator_runs", "simulated_trajectories"):
        assert remote.info[key] == local.info[key], key


def test_cli_scheduler_option(cluster, archive, capsys):
    with store.open(archive) as a:
        data = load_fit_data(a, motor="paper")
    expected = fit_data(data).values
    code = main(["fit", str(archive), "--motor", "paper", "--no-write", "--json", "--allow-poor",
                 "--scheduler", cluster.scheduler_address])
    out = json.loads(capsys.readouterr().out)
    assert code == 0
    assert any(q.get("dask") for q in out["info"]["passes"])
    got = {n: out["parameters"][n]["value"] for n in expected}
    assert got == pytest.approx(expected, rel=1e-12)


def test_chunks_keep_a_motors_points_together():
    """A Jacobian-like batch (one motor per difference step) splits between whole motors; one
    motor's points are dealt out alternately; every position is in exactly one chunk."""
    from labrig.fit.model import _chunk_plan, _split

    a, b, c, d = (load_motor("paper").replace(mu=m) for m in (0.2, 0.3, 0.4, 0.5))
    four = [a] * 3 + [b] * 3 + [c] * 3 + [d] * 3
    assert [x.tolist() for x in _split(four, 2)] == [[0, 1, 2, 3, 4, 5], [6, 7, 8, 9, 10, 11]]
    # three motors do not halve: one chunk more, whole motors still
    assert [x.tolist() for x in _split(four[:9], 2)] == [[0, 1, 2], [3, 4, 5], [6, 7, 8]]
    assert [x.tolist() for x in _split([a] * 5, 2)] == [[0, 2, 4], [1, 3]]
    # 12 + 24 trajectories on 2 workers: about 4 chunks of 9; the 24 (4 motors x 6 points)
    # in 3 would put 2 motors in one chunk (12 > 1.25 x 8), so in 4 of one motor each
    jac = [a] * 6 + [b] * 6 + [c] * 6 + [d] * 6
    plan = _chunk_plan([[a] * 12, jac], 2)
    for motors, chunks in zip(([a] * 12, jac), plan):
        assert sorted(np.concatenate(chunks).tolist()) == list(range(len(motors)))
    assert [[len(ch) for ch in chunks] for chunks in plan] == [[12], [6, 6, 6, 6]]

"""The fit's global stage on a real Dask cluster (LocalCluster, worker processes): the candidates
and the multi-start run on the workers, and the result equals the fit in this process."""

from __future__ import annotations

import json

import numpy as np
import pytest

from labrig import store
from labrig.cli import main
from labrig.fit import FitOptions, fit_data, load_fit_data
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

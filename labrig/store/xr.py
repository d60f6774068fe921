"""A run (:meth:`labrig.store.Run.to_xarray`) or a sweep (:func:`sweep_to_xarray`) as an
``xarray.Dataset``."""

from __future__ import annotations

import json
from typing import TYPE_CHECKING, Any

import numpy as np

from labrig.store import layout

if TYPE_CHECKING:
    import h5py
    import xarray as xr


def run_to_xarray(run: Any) -> xr.Dataset:   # a labrig.store.Run (which imports this module)
    """One variable per points column on dimension ``point`` (``units`` attribute each; the
    point's ``timestamp_s`` also as a datetime64 coordinate ``time`` when recorded); traces as
    ``trace_<channel>`` on (``trace``, ``sample``) with the time coordinate ``trace_time_s``
    (``trace_t0_s + k * trace_dt_s``, NaN past a trace's end; 1-D on ``sample`` when every
    trace shares its time base) and ``trace_point`` (the point each trace belongs to)."""
    import xarray as xr

    df = run.points
    units: dict[str, str] = df.attrs.get("units", {})
    n = len(df)
    coords: dict[str, object] = {"point": ("point", np.arange(n))}
    data_vars: dict[str, object] = {}
    for col in run.columns:
        data_vars[col] = ("point", df[col].to_numpy(float), {"units": units.get(col, "")})
    if layout.TIMESTAMP in df.columns:
        ts = df[layout.TIMESTAMP].to_numpy(float)
        data_vars[layout.TIMESTAMP] = ("point", ts, {"units": "s",
                                                "long_name": "Unix time of the point (UTC)"})
        coords["time"] = ("point", (ts * 1e9).astype("datetime64[ns]"))
    tix = df[layout.TRACE_INDEX].to_numpy() if layout.TRACE_INDEX in df.columns else np.array([])
    with_trace = np.flatnonzero(tix >= 0)
    channels = run.trace_channels
    if channels and with_trace.size:
        traces = [run.trace(int(p)) for p in with_trace]
        width = max(t.n_samples for t in traces)
        uniform = len({(t.t0_s, t.dt_s, t.n_samples) for t in traces}) == 1
        coords["trace_point"] = ("trace", with_trace, {"long_name": "point of the trace"})
        if uniform:
            coords["trace_time_s"] = ("sample", traces[0].t_s, {"units": "s"})
        else:
            tt = np.full((len(traces), width), np.nan)
            for i, t in enumerate(traces):
                tt[i, : t.n_samples] = t.t_s
            coords["trace_time_s"] = (("trace", "sample"), tt, {"units": "s"})
        for ch, unit in channels.items():
            arr = np.full((len(traces), width), np.nan)
            for i, t in enumerate(traces):
                arr[i, : t.n_samples] = t.data[ch]
            data_vars[f"trace_{ch}"] = (("trace", "sample"), arr, {"units": unit})
    attrs = {"run": run.name, "protocol": run.protocol, "status": run.status,
             "mode": run.mode, "parameters": json.dumps(run.parameters),
             "summary": json.dumps(run.summary), "labrig_version": run.labrig_version}
    return xr.Dataset(data_vars, coords=coords, attrs=attrs)


def sweep_to_xarray(h5: h5py.File, name: str) -> xr.Dataset:
    """``sweeps/<name>`` of an open archive file as an ``xarray.Dataset``.

    Grid sweeps: one dimension per input (its values as coordinate), outputs on the grid.
    Latin hypercube: dimension ``variant``, the inputs as coordinates along it. Every variable
    has ``attrs["units"]``; not yet computed variants are NaN (``chunk_done`` says which)."""
    import xarray as xr

    from labrig.store.sweeps import read_sweep

    d = read_sweep(h5, name)
    attrs = d["attrs"]
    units = d["units"]
    n = int(attrs["n_variants"])
    chunk = int(attrs["chunk"])
    done = np.repeat(d["chunks"]["done"].astype(bool), chunk)[:n]
    inputs = list(attrs["input_names"])
    kinds = {}
    try:
        kinds = {i[0]: i[1] for i in json.loads(attrs.get("spec_identity", "{}"))["inputs"]}
    except (KeyError, TypeError, ValueError, IndexError):
        pass

    def cattrs(k: str) -> dict[str, str]:
        log = kinds.get(k) in ("log_grid", "log_range")
        return {"units": units[k], "scale": "log" if log else "linear"}

    meta = {"sweep": name, "sampling": attrs["sampling"], "motor": attrs["motor"],
            "fixed": str(attrs["fixed"]), "status": attrs["status"]}
    if attrs["sampling"] == "grid" and inputs:
        shape = tuple(int(s) for s in attrs["grid_shape"])
        coords = {}
        for k, axis in zip(inputs, range(len(inputs))):
            full = d["inputs"][k].reshape(shape)
            index = [0] * len(shape)
            index[axis] = slice(None)  # type: ignore[call-overload]
            coords[k] = (k, full[tuple(index)], cattrs(k))
        data = {o: (inputs, v.reshape(shape), {"units": units[o]})
                for o, v in d["outputs"].items()}
        data["chunk_done"] = (inputs, done.reshape(shape), {"units": "1"})
        return xr.Dataset(data, coords=coords, attrs=meta)
    dim = "variant"
    coords2 = {k: (dim, v, cattrs(k)) for k, v in d["inputs"].items()}
    data2 = {o: (dim, v, {"units": units[o]}) for o, v in d["outputs"].items()}
    data2["chunk_done"] = (dim, done, {"units": "1"})
    return xr.Dataset(data2, coords={dim: np.arange(n), **coords2}, attrs=meta)

"""The HDF5 archive: one file per experiment, one group per run (layout:
``docs/archive-layout.md``).

>>> from labrig import store
>>> with store.open("exp.h5", "a") as archive:              # doctest: +SKIP
...     w = archive.new_run("stall", {"f_hz": 500.0}, mode="sim", columns={"v_m_s": "m/s"})
...     w.add_point({"v_m_s": 1e-3})
...     w.finish("complete")
"""

from labrig.store.archive import Archive, check_writable, locked, open  # noqa: A004
from labrig.store.layout import FINAL_STATUSES, MODES, STATUSES, TRACE_COMPRESSIONS
from labrig.store.run import Run, Trace
from labrig.store.writer import RunWriter

__all__ = ["Archive", "open", "check_writable", "locked", "Run", "RunWriter", "Trace", "STATUSES",
           "FINAL_STATUSES",
           "MODES", "TRACE_COMPRESSIONS"]

"""docs/extending.md, section "Add a sweep output": its python block runs, and the three places
it names agree: every row of ``OUTPUTS`` (labrig/sweep/spec.py) is computed by
``evaluate_variant`` (labrig/sweep/task.py) and defined, with the same unit, in the outputs
table of docs/sweeps.md."""

from __future__ import annotations

import math
import re
from pathlib import Path

from labrig.physics.params import load_motor
from labrig.sweep.spec import DRIVE_INPUTS, ERROR_OUTPUTS, OUTPUTS
from labrig.sweep.task import evaluate_variant, variant_setup

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _section(title: str) -> str:
    text = (DOCS / "extending.md").read_text(encoding="utf-8")
    return text.split(f"\n## {title}\n", 1)[1].split("\n## ", 1)[0]


def test_the_section_example_runs():
    blocks = re.findall(r"```python\n(.*?)```", _section("Add a sweep output"), flags=re.S)
    assert blocks
    namespace: dict = {"__name__": "extending_doc"}
    for block in blocks:
        exec(compile(block, "extending.md (Add a sweep output)", "exec"), namespace)
    # independent of the block: the first mode of `paper` from its own two-mass matrices
    import numpy as np
    m = load_motor("paper")
    k = np.array([[m.k1_n_per_m + m.k3_n_per_m, -m.k1_n_per_m],
                  [-m.k1_n_per_m, m.k1_n_per_m + m.k2_n_per_m]])
    w2 = np.linalg.eigvals(np.linalg.solve(np.diag([m.m1_kg, m.m2_kg]), k))
    assert math.isclose(namespace["out"]["resonance_hz"], math.sqrt(min(w2.real)) / (2 * math.pi),
                        rel_tol=1e-9)


def test_the_places_it_names_exist():
    section = _section("Add a sweep output")
    root = DOCS.parent
    for path, name in [("labrig/sweep/spec.py", "OUTPUTS"), ("labrig/sweep/task.py",
                                                             "evaluate_variant")]:
        assert f"`{path}`" in section and f"`{name}`" in section
        assert re.search(rf"^(def |){name}\b", (root / path).read_text(), re.M), (path, name)


def test_every_output_is_computed_and_defined_with_its_unit():
    table = (DOCS / "sweeps.md").read_text(encoding="utf-8").split("## Outputs (SI)", 1)[1]
    rows: dict[str, str] = {}
    for names, unit in re.findall(r"^\| (`[^|]+`) \| ([^|]+?) \|", table, flags=re.M):
        for name in re.findall(r"`([^`]+)`", names):
            if name == "<output>_error":  # one row for every error dataset, in its unit
                rows.update({f"{o}_error": OUTPUTS[o][0] for o in ERROR_OUTPUTS})
            else:
                rows[name] = unit
    assert {name: unit for name, (unit, _) in OUTPUTS.items()} == rows
    values = {name: spec[4] for name, spec in DRIVE_INPUTS.items()}
    motor, drive, preload_n, cap = variant_setup(load_motor("paper").to_dict(), values)
    sim = {"steps_per_cycle": 200, "settle_cycles": 40, "measure_cycles": 40, "loads": 3,
           "refine_loads": 0}
    plain = [o for o in OUTPUTS if not o.endswith("_error")]  # errors need error_tolerance
    out, simulated_s = evaluate_variant(motor, drive, preload_n, cap, plain, sim)
    assert list(out) == plain
    assert all(isinstance(v, float) for v in out.values())
    assert simulated_s > 0
    # step per cycle is the no-load speed over the drive frequency (docs/sweeps.md)
    assert math.isclose(out["step_per_cycle_m"], out["no_load_speed_m_s"] / drive.frequency_hz)

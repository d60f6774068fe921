"""Each protocol is the one source of its facts (issue 19): its figure, the instrument of each
column, its synthetic-data writer and its model curves are declared on the class; the core
(``labrig/``) reads the declarations, the started event's ``RunStart`` or the stored run, and
names no protocol."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

from labrig import store
from labrig.plotspec import PlotSpec, load_function, plain_label
from labrig.runner.protocol import registered_protocols
from labrig.store.documents import documents
from labrig.bench.stored import StoredBench, stored_bench

CORE = Path(__file__).resolve().parents[1] / "labrig"

#: where a protocol's name appears in the core as a word of its own meaning (file, name): why
ALLOWED = {
    ("runner/manual.py", "preload"): "the operator's manual step kinds: setting a preload",
    ("sim/world.py", "preload"): "where the simulated load cell sits: in the preload string",
    ("fit/advice.py", "preload"): "the quantity a residual range runs over",
}
#: protocol names that are also the name of a physical quantity (the preload F0), which the
#: physics, the fit and the CLI use as variable and option names
QUANTITY_WORDS = {"preload"}


def _names() -> set[str]:
    protocols = registered_protocols()
    return set(protocols) | {cls.__name__ for cls in protocols.values()}


def _hits(tree: ast.AST, names: set[str]) -> list[tuple[int, str, str]]:
    out = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            found, kind = node.value, "string"
        elif isinstance(node, ast.Name):
            found, kind = node.id, "identifier"
        elif isinstance(node, ast.Attribute):
            found, kind = node.attr, "identifier"
        elif isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef, ast.ClassDef)):
            found, kind = node.name, "identifier"
        elif isinstance(node, (ast.arg, ast.keyword)):
            found, kind = node.arg or "", "identifier"
        elif isinstance(node, ast.alias):
            found, kind = (node.asname or node.name).rsplit(".", 1)[-1], "identifier"
        else:
            continue
        if found in names and not (kind == "identifier" and found in QUANTITY_WORDS):
            out.append((getattr(node, "lineno", 0), kind, found))
    return out


def test_the_core_names_no_protocol():
    """No module of labrig/ holds a registered protocol's name (or class name) as a string
    literal or an identifier; the registry (protocols/) is outside labrig/."""
    names = _names()
    assert {"preload", "amplitude_frequency", "mechanical", "frequency_speed",
            "step_resolution"} <= names
    found = []
    for path in sorted(CORE.rglob("*.py")):
        rel = path.relative_to(CORE).as_posix()
        for line, kind, name in _hits(ast.parse(path.read_text(encoding="utf-8")), names):
            if (rel, name) not in ALLOWED:
                found.append(f"labrig/{rel}:{line}: {kind} {name!r}")
    assert not found, "protocol names in the core:\n" + "\n".join(found)


def test_the_scan_finds_a_protocol_name():
    """The scan itself: a literal, a keyword and a class name are found, prose is not."""
    tree = ast.parse("x = 'mechanical'\nf(step_resolution=1)\ny = PreloadSpeed\n"
                     "z = 'add a mechanical run'\npreload = 4.0\n")
    assert sorted((line, name) for line, _, name in _hits(tree, _names())) == \
        [(1, "mechanical"), (2, "step_resolution"), (3, "PreloadSpeed")]


@pytest.mark.parametrize("name", sorted(registered_protocols()))
def test_declarations_name_the_protocols_own_columns(name):
    cls = registered_protocols()[name]
    if cls.plot is not None:
        assert {cls.plot.x, cls.plot.y} <= set(cls.columns)
        assert not cls.plot.series or cls.plot.series in cls.columns
    assert set(cls.sources) <= set(cls.columns)
    if cls.synthetic is not None:
        assert callable(load_function(cls.synthetic, name))
    if cls.model_curves is not None:
        assert callable(load_function(cls.model_curves.tables, name))
        assert callable(load_function(cls.model_curves.draw, name))


def test_speed_comes_from_the_encoder_and_amplitude_from_the_vibrometer():
    """The live view's instrument of each column is the protocol's declaration: the preload,
    mechanical and frequency runs time the mover with the encoder (``encoder_velocity``), the
    amplitude run reads the vibrometer, every run reads its forces from the load cell."""
    from labrig.live import LiveView
    from labrig.runner.engine import RunEvent, RunStart

    protocols = registered_protocols()
    expected = {"preload": {"velocity_m_s": "encoder", "preload_n": "load cell",
                            "preload_target_n": "derived", "frequency_hz": "generator"},
                "mechanical": {"velocity_m_s": "encoder", "load_n": "load cell"},
                "frequency_speed": {"velocity_m_s": "encoder", "spread_m_s": "encoder"},
                "amplitude_frequency": {"amplitude_m": "vibrometer", "preload_n": "load cell"},
                "step_resolution": {"displacement_m": "encoder"}}
    with LiveView(port=0) as view:
        for name in expected:
            cls = protocols[name]
            start = RunStart(parameters={}, columns=dict(cls.columns), trace_channels=None,
                             mode="sim", bench_text="", identities={}, motor_truth=None,
                             plot=cls.plot, sources=dict(cls.sources))
            view.observer(RunEvent("started", "run-0001", name, 0, 1, start=start))
        started = [m for m in view.messages() if m["type"] == "started"]
    for msg in started:
        for column, instrument in expected[msg["protocol"]].items():
            assert msg["instruments"][column] == instrument, (msg["protocol"], column)
    pre = next(m for m in started if m["protocol"] == "preload")
    assert pre["spec"]["x_label"] == "preload F0 (N)"     # mathtext shown plain
    assert pre["spec"]["title"] == "Fig. 18  No-load speed vs preload"


def test_plain_label():
    assert plain_label("longitudinal amplitude $|Y_1|$ (nm)") == \
        "longitudinal amplitude |Y1| (nm)"
    assert plain_label("thrust $F_L$ (N)") == "thrust FL (N)"
    assert plain_label("burst length (drive cycles)") == "burst length (drive cycles)"


def test_the_stored_figure_gives_nexus_and_document_hints(tmp_path):
    """A run finished with its protocol's figure holds it as the NeXus default plot; the
    documents of the archived run hint at its x and y; a run without one, its first two
    columns."""
    cls = registered_protocols()["mechanical"]
    path = tmp_path / "a.h5"
    with store.open(path, "a") as archive:
        for plot in (cls.plot, None):
            w = archive.new_run(cls.name, {}, mode="sim", columns=dict(cls.columns))
            w.plot = plot
            for load in (0.0, 0.5):
                w.add_point({"load_target_n": load, "load_n": load, "velocity_m_s": 1e-3})
            w.finish("complete")
    with store.open(path) as archive:
        first, second = archive.runs
        assert first.plot == PlotSpec("Fig. 20  Mechanical characteristic", "load_n",
                                      "velocity_m_s", "load_n", "velocity_m_s")
        start = dict(documents(first))["start"]
        assert start["hints"] == {"dimensions": [[["load_n"], "primary"]]}
        assert second.plot is not None and (second.plot.x, second.plot.y) == \
            ("load_target_n", "load_n")


BENCH = Path(__file__).resolve().parents[1] / "data" / "benches" / "sim.toml"


def test_stored_bench_view():
    """One parse of a run's bench text: a full bench file validates (values as written, here
    the encoder's 5e-8 m per count); a partial one (a synthetic run's) gives what it holds if
    the schema accepts it, else the schema's defaults; invalid TOML gives defaults."""
    full = StoredBench.parse(BENCH.read_text(encoding="utf-8"))
    assert full.config is not None and full.problem == ""
    assert full.given_value("encoder", "resolution_m_per_count") == 5.0e-8
    assert full.value("bench", "steps_per_cycle") == full.config["bench"]["steps_per_cycle"]
    part = StoredBench.parse('[bench]\nmotor = "table1"\nsteps_per_cycle = 0\n'
                             '[load_cell]\nnoise_n = 0.07\n')
    assert part.config is None and "missing" in part.problem
    assert part.given_value("bench", "motor") == "table1"
    assert part.value("bench", "steps_per_cycle") == 400      # 0 is refused: the default
    assert part.value("load_cell", "noise_n") == 0.07
    assert part.value("load_cell", "resolution_n") == 0.1     # the Mark-10's default
    assert part.given_value("encoder", "resolution_m_per_count") is None
    bad = StoredBench.parse("not toml [[")
    assert bad.config is None and bad.given == {} and bad.value("bench", "motor") == "paper"


def test_model_curves_come_from_the_declarations():
    """``labrig model curves`` writes one table set per protocol declaring ``model_curves``,
    named after the declaration (closed form only here: fast)."""
    from labrig.physics.kinematics import StackDrive
    from labrig.physics.params import load_motor
    from labrig.report.model_curves import model_curves

    declared = {c.model_curves.name for c in registered_protocols().values()
                if c.model_curves is not None}
    curves = model_curves(load_motor("paper"), StackDrive.symmetric(), 4.0, time_domain=False)
    assert set(curves) == declared == {"amplitude_frequency", "thrust_velocity",
                                       "speed_preload"}


def test_synthetic_campaign_writes_each_declaring_protocol_in_its_layout(tmp_path):
    """One run per protocol naming a synthetic writer, in campaign order, each with a subset of
    its protocol's columns in the protocol's units and its declared figure stored."""
    from labrig.fit.synthetic import SyntheticCampaign, write_synthetic_campaign
    from labrig.physics.params import load_motor

    spec = SyntheticCampaign(amplitude_frequencies_hz=(1000.0, 2500.0),
                             preload_targets_n=(4.0,), directions=(1,),
                             mechanical_loads_n=(0.0, 0.2), measure_cycles=20)
    names = write_synthetic_campaign(tmp_path / "s.h5", load_motor("paper"), spec, seed=1,
                                     statuses={"mechanical": "aborted"})
    protocols = registered_protocols()
    expected = sorted((c for c in protocols.values() if c.synthetic is not None),
                      key=lambda c: c.campaign_order)
    with store.open(tmp_path / "s.h5") as archive:
        runs = [archive.run(n) for n in names]
        assert [r.protocol for r in runs] == [c.name for c in expected] == \
            ["amplitude_frequency", "preload", "mechanical"]
        for run, cls in zip(runs, expected):
            assert {c: run.units[c] for c in run.columns} == \
                {c: cls.columns[c] for c in run.columns}
            assert run.plot is not None and (run.plot.x, run.plot.y) == (cls.plot.x, cls.plot.y)
        assert [r.status for r in runs] == ["complete", "complete", "aborted"]


def _fit_data(velocity_protocols: tuple[str, ...], amplitude_points: int):
    import pandas as pd

    from labrig.fit.data import FitData, LoadCellSpec
    from labrig.physics.params import load_motor

    return FitData(path="-", runs_used=(), motor=load_motor("paper"), motor_source="paper",
                   amplitude=pd.DataFrame({"amplitude_m": [1e-6] * amplitude_points}),
                   velocity=pd.DataFrame({"protocol": list(velocity_protocols)}),
                   load_cell=LoadCellSpec(), steps_per_cycle=400, truth=None)


def test_each_declared_fit_information_names_fit_parameters():
    """A protocol's ``adds_to_fit`` names parameters the fit has, and only a protocol the fit
    reads (``fit_role``) declares one; the three the paper's fit needs all do."""
    from labrig.fit.parameters import PARAMETERS

    names = {p.name for p in PARAMETERS}
    declaring = {n: c for n, c in registered_protocols().items() if c.adds_to_fit is not None}
    assert set(declaring) == {"amplitude_frequency", "preload", "mechanical"}
    for name, cls in declaring.items():
        assert cls.fit_role is not None
        assert cls.adds_to_fit.informs and set(cls.adds_to_fit.informs) <= names, name


def test_the_advice_names_the_runs_the_data_lack_from_the_declarations():
    """The fit's advice line for a missing run is the protocol's declaration (name, figure, how
    it is taken, why), in campaign order; a run present in the data is not advised."""
    from labrig.fit.advice import missing_runs

    protocols = registered_protocols()
    assert missing_runs(_fit_data((), 0)) == [
        "add an amplitude_frequency run (Fig. 19): "
        + protocols["amplitude_frequency"].adds_to_fit.why,
        "add a preload run (Fig. 18): " + protocols["preload"].adds_to_fit.why,
        "add a mechanical run (Fig. 20, hung weights): " + protocols["mechanical"].adds_to_fit.why]
    assert missing_runs(_fit_data(("preload",), 3)) == [
        "add a mechanical run (Fig. 20, hung weights): the thrust-velocity slope separates mu "
        "from gamma and the rail friction"]
    assert missing_runs(_fit_data(("preload", "mechanical"), 2)) == []

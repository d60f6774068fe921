"""Runs the python blocks of the "Add a fit parameter" section of docs/extending.md."""

import re
from pathlib import Path

DOC = Path(__file__).resolve().parents[1] / "docs" / "extending.md"


def _section_blocks() -> list[str]:
    text = DOC.read_text("utf-8")
    section = text.split("## Add a fit parameter", 1)[1].split("\n## ", 1)[0]
    return re.findall(r"```python\n(.*?)```", section, flags=re.S)


def test_add_a_fit_parameter_example_runs():
    blocks = _section_blocks()
    assert blocks, "the section has no python block"
    for code in blocks:
        namespace: dict = {}
        exec(compile(code, str(DOC), "exec"), namespace)
        # the example's table and options carry the new row
        assert "contact_damping_n_s_per_m" in [q.name for q in namespace["table"]]
        assert namespace["options"].parameters[-1].unit == "N s/m"
        assert namespace["options"].parameters[-1].role == "term"

"""The README's Python example runs and prints what the README says it prints."""

from __future__ import annotations

import contextlib
import io
import re
from pathlib import Path

from conftest import require_data

README = Path(__file__).resolve().parents[1] / "README.md"


def _python_example() -> tuple[str, str]:
    """The code block under 'From Python' and the output block after it."""
    text = README.read_text()
    section = text[text.index("### From Python") :]
    code = re.search(r"```python\n(.*?)```", section, re.S).group(1)
    after = section[section.index(code) + len(code) + 3 :]
    printed = re.search(r"```\n(.*?)```", after, re.S).group(1)
    return code, printed


def test_readme_python_example_prints_its_stated_scores():
    require_data("ece276a/trainset/imu/imuRaw3.p")
    code, printed = _python_example()
    assert "trajectory.solve" in code and printed.startswith("GN:")
    out = io.StringIO()
    with contextlib.redirect_stdout(out):
        exec(compile(code, str(README), "exec"), {"__name__": "readme_example"})
    assert out.getvalue() == printed

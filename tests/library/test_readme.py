"""The README's library example runs as written."""

import re
from pathlib import Path

import torch


def test_readme_python_example_runs():
    readme = (Path(__file__).parents[2] / "README.md").read_text()
    (example,) = re.findall(r"```python\n(.*?)```", readme, flags=re.S)
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    assert float(namespace["robust"].cost) >= float(namespace["nominal"].cost)
    assert torch.isfinite(namespace["robust"].K).all()

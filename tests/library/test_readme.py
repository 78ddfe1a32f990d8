"""The README's library example runs as written; its client example calls methods the client has
(`examples/tour.py`, run against a service in tests/service/test_client.py, is the whole tour)."""

import re
from pathlib import Path

import torch

from rlqr_client import Client

README = (Path(__file__).parents[2] / "README.md").read_text()
EXAMPLES = re.findall(r"```python\n(.*?)```", README, flags=re.S)


def test_readme_python_example_runs():
    (example,) = [block for block in EXAMPLES if "from robustlqr" in block]
    namespace: dict = {}
    exec(compile(example, "README.md", "exec"), namespace)
    assert float(namespace["robust"].cost) >= float(namespace["nominal"].cost)
    assert torch.isfinite(namespace["robust"].K).all()


def test_readme_client_example_names_the_clients_methods():
    (example,) = [block for block in EXAMPLES if "from rlqr_client" in block]
    compile(example, "README.md", "exec")
    called = set(re.findall(r"client\.(\w+)\(", example))
    assert called and all(callable(getattr(Client, name, None)) for name in called), called

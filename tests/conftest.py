import pytest
import torch

from tests import gradcheck


def pytest_terminal_summary(terminalreporter):
    if gradcheck.ERRORS:
        worst = max(gradcheck.ERRORS, key=lambda item: item[1])
        terminalreporter.write_line(
            f"largest relative gradient error against finite differences: {worst[1]:.2e} ({worst[0]});"
            f" {len(gradcheck.ERRORS)} directional derivatives checked"
        )


@pytest.fixture
def generator():
    return torch.Generator().manual_seed(1234)

"""openapi.yaml at the repository root is what the app serves."""

from pathlib import Path

from app.main import openapi_yaml


def test_openapi_yaml_is_current():
    committed = (Path(__file__).parents[2] / "openapi.yaml").read_text()
    assert committed == openapi_yaml(), "regenerate it: rlqr openapi > openapi.yaml"

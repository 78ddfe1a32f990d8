# scripts/test's checks as git hooks, from the project's own .venv (nothing is downloaded):
#   .venv/bin/pre-commit install --hook-type pre-commit --hook-type pre-push
# Before a commit: ruff, the format check, mypy. Before a push: the fast tier's tests.
repos:
  - repo: local
    hooks:
      - id: ruff
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        pass_filenames: false
        types: [python]
      - id: fast-tests
        name: the tests that start no process
        entry: .venv/bin/pytest -q -m "not processes"
        language: system
        pass_filenames: false
        always_run: true
        stages: [pre-push]

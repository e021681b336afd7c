# `pre-commit install` once (pre-commit is not a project dependency: `pipx install pre-commit`), then these
# run on every commit: the same checks as `make lint` and `make typecheck`.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7  # matches the ruff in .venv (`.venv/bin/ruff --version`)
    hooks:
      - id: ruff-check
        args: [--fix]
      - id: ruff-format
  - repo: local
    hooks:
      - id: mypy
        name: mypy (algorithms/ops, app)
        entry: .venv/bin/python -m mypy
        language: system
        types: [python]
        pass_filenames: false

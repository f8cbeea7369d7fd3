# pre-commit install   # then ruff runs on every commit (the same checks as .ci/run)
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.5  # the ruff version pinned in pyproject.toml's test extra
    hooks:
      - id: ruff-check
      - id: ruff-format

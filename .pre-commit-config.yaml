# `pip install pre-commit && pre-commit install`: the checks of `make lint` before each commit.
# ruff is pinned to the version in pyproject.toml's test extra (a newer ruff formats differently); keep the two equal.
repos:
  - repo: https://github.com/astral-sh/ruff-pre-commit
    rev: v0.17.7
    hooks:
      - id: ruff-check
      - id: ruff-format

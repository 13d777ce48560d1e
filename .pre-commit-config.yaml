# `pre-commit install` (pre-commit is in the [dev] extra): before each commit, the checks of
# `make lint`, with the virtual environment's own ruff and mypy (the versions pinned in [dev],
# the settings in pyproject.toml), so nothing is downloaded. Nothing is rewritten: a finding
# fails the commit; `.venv/bin/ruff check --fix` and `.venv/bin/ruff format` apply the fixes.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: .venv/bin/ruff check
        language: system
        types: [python]
        files: ^(tmskills|envs|scripts|tests)/
      - id: ruff-format
        name: ruff format --check
        entry: .venv/bin/ruff format --check
        language: system
        types: [python]
        files: ^(tmskills|envs|scripts|tests)/
      # The whole of tmskills/ and envs/ (the files pyproject.toml names), not only the staged
      # files: a change in one module can break its callers.
      - id: mypy
        name: mypy
        entry: .venv/bin/mypy
        language: system
        types: [python]
        files: ^(tmskills|envs)/
        pass_filenames: false

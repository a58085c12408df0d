# The lint step of `make test` on every commit: `pip install pre-commit && pre-commit install`
# inside the package's environment (make env; . .venv/bin/activate). The hooks run the tools
# of that environment, configured in pyproject.toml.
repos:
  - repo: local
    hooks:
      - id: ruff-check
        name: ruff check
        entry: ruff check --force-exclude
        language: system
        types: [python]
      - id: ruff-format
        name: ruff format --check
        entry: ruff format --check --force-exclude
        language: system
        types: [python]
      - id: mypy
        name: mypy (the whole package)
        entry: python -m mypy
        language: system
        types: [python]
        pass_filenames: false
      - id: parameter-files
        name: the schemas in config/ and doc/parameters.md follow the parameter records
        entry: >-
          sh -c 'tractor-hosm config schema --out config/schema.json >/dev/null &&
          tractor-hosm config schema --scenario --out config/scenario.schema.json >/dev/null &&
          tractor-hosm config doc --out doc/parameters.md >/dev/null'
        language: system
        files: ^tractor_hosm_ros/core/(params|param_docs|presets)\.py$
        pass_filenames: false

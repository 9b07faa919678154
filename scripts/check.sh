#!/usr/bin/env bash
# The static checks, configured in pyproject.toml; .ci/run runs them before the tests.
#   ruff         lint rules listed under [tool.ruff.lint]
#   lint-imports the import-linter contracts under [tool.importlinter]: the core imports no
#                Qt/VTK/pyvista and never the app; no import loops; the app's layers
#   mypy         symfactor_core, with the strictness stated under [tool.mypy]
set -euo pipefail
cd "$(dirname "$0")/.."
echo "== ruff";         python3 -m ruff check .
echo "== lint-imports"; lint-imports --no-cache
echo "== mypy";         python3 -m mypy

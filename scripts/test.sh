#!/usr/bin/env bash
# Set up .venv/ (if needed) and run the test suite. Extra arguments go to pytest.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
# Offline copy of Drake's iiwa/WSG models, when the checkout sits beside one.
if [ -z "${MANIP_SYSTEM_DRAKE_MODELS:-}" ] && [ -d "$ROOT/../shared/drake_models" ]; then
  export MANIP_SYSTEM_DRAKE_MODELS="$(cd "$ROOT/../shared/drake_models" && pwd)"
fi
TMP_BASE="$(mktemp -d)"
export XDG_CACHE_HOME="$TMP_BASE/cache" MPLCONFIGDIR="$TMP_BASE/mpl"
cd "$ROOT"
exec "$ROOT/.venv/bin/python" -m pytest "$@"

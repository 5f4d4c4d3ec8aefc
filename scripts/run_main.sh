#!/usr/bin/env bash
# Set up .venv/ (if needed) and run the main job: one pick-and-place episode in the Drake station.
# Extra arguments go to `manip-system run`.
set -euo pipefail
ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$ROOT/scripts/setup_env.sh"
if [ -z "${MANIP_SYSTEM_DRAKE_MODELS:-}" ] && [ -d "$ROOT/../shared/drake_models" ]; then
  export MANIP_SYSTEM_DRAKE_MODELS="$(cd "$ROOT/../shared/drake_models" && pwd)"
fi
cd "$ROOT"
if [ "$#" -eq 0 ]; then set -- --scripted --task mug_on_hanger --seed 0; fi
exec "$ROOT/.venv/bin/manip-system" run "$@"

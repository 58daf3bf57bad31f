#!/usr/bin/env bash
# The main job until the embedded sweep lands (issue 4): replay LIBERO's own recorded actions on
# real LIBERO scenes in the native env, healthy and under joint faults, and show what the faults do.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=target/release/faultgrid
"$bin" env tasks | head -5
echo
"$bin" env compare --tasks libero_spatial/0,libero_object/0,libero_goal/0,libero_10/0

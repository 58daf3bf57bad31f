#!/usr/bin/env bash
# `make demo`: a small real sweep on one machine. Starts an orchestrator (SQLite file, HTTP API,
# Zenoh router on loopback), two local workers (real MuJoCo, scripted backbone), launches
# tools/demo-sweep.toml with live progress, and prints the success table by fault and joint.
set -euo pipefail
cd "$(dirname "$0")/.."
bin=${CARGO_TARGET_DIR:-target}/release/faultgrid
work=${FAULTGRID_DEMO_DIR:-target/demo}
http=${FAULTGRID_DEMO_HTTP:-127.0.0.1:7878}
zenoh=${FAULTGRID_DEMO_ZENOH:-tcp/127.0.0.1:7447}
workers=${FAULTGRID_DEMO_WORKERS:-2}
pack="${FAULTGRID_PACK:-${FAULTGRID_CACHE:-$HOME/.cache/faultgrid}/pack}"
mkdir -p "$work"
rm -f "$work"/demo.db "$work"/demo.db-*
[ -f "$pack/manifest.json" ] || { echo "no scene pack at $pack: run make demo (it exports the demo's tasks)" >&2; exit 1; }

pids=()
cleanup() {
  for p in "${pids[@]}"; do kill -TERM "$p" 2>/dev/null || true; done
  wait 2>/dev/null || true
}
trap cleanup EXIT

"$bin" serve --db "$work/demo.db" --http "$http" --zenoh-listen "$zenoh" --pack "$pack" \
  >"$work/serve.log" 2>&1 &
pids+=($!)
for _ in $(seq 100); do
  "$bin" sweep list --api "http://$http" >/dev/null 2>&1 && break
  sleep 0.1
done
for i in $(seq "$workers"); do
  "$bin" worker --connect "$zenoh" --envs 1 --id "demo-worker-$i" >"$work/worker-$i.log" 2>&1 &
  pids+=($!)
done
echo "orchestrator: http://$http (API: /api/sweeps, /api/openapi.json, /metrics), zenoh $zenoh, $workers workers"
echo "logs: $work/*.log"
"$bin" sweep launch tools/demo-sweep.toml --follow --api "http://$http" | tee "$work/launch.txt"
id=$(sed -n 's/.*sweep \([0-9][0-9]*\).*/\1/p' "$work/launch.txt" | head -1)
echo
"$bin" results table "${id:-1}" --group-by fault,joint --api "http://$http"
echo
echo "Per-episode rows: curl http://$http/api/sweeps/${id:-1}/episodes  (the orchestrator stops when this script exits)"

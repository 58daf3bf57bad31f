#!/usr/bin/env bash
# Writes one recorded sweep's episodes as the TSV the stopping bench replays
# (orchestrator/benches/stopping.rs): task, fault, episode, success, steps, max_steps, then the
# first step each stall probe held at ('-' if it never did), in STALL_PROBES order.
#
#   tools/export-grid.sh DB SWEEP_ID | gzip -9n > docs/data/NAME.tsv.gz
#   tools/export-grid.sh --jsonl EVAL.jsonl... | gzip -9n > ...   (`backbone eval --out` files)
set -euo pipefail
if [ "${1:-}" = "--jsonl" ]; then
  shift
  exec python3 - "$@" <<'PY'
import json, sys
probes = [f"w{w}-r{r}mm" for w in (20, 40, 60, 80, 100) for r in (5, 10, 20)]
print("\t".join(["task", "fault", "episode", "success", "steps", "max_steps"] + probes))
rows = []
for path in sys.argv[1:]:
    for line in open(path):
        r = json.loads(line)
        if r["outcome"]["kind"] == "infra_error":
            continue
        stalled = r["metrics"].get("stalled_at") or {}
        rows.append([r["task"], r["fault"], r["init"], int(r["success"]), r["steps"], r["max_steps"]]
                    + [stalled.get(p, "-") for p in probes])
rows.sort(key=lambda x: (x[0], x[1], x[2]))
for x in rows:
    print("\t".join(str(v) for v in x))
PY
fi
db=$1
sweep=$2
probes=""
for w in 20 40 60 80 100; do
  for r in 5 10 20; do
    probes+=", COALESCE(json_extract(e.metrics, '\$.stalled_at.\"w$w-r${r}mm\"'), '-')"
  done
done
printf 'task\tfault\tepisode\tsuccess\tsteps\tmax_steps'
for w in 20 40 60 80 100; do for r in 5 10 20; do printf '\tw%s-r%smm' "$w" "$r"; done; done
printf '\n'
sqlite3 -readonly -separator $'\t' "$db" "
SELECT c.task, c.fault, e.episode, e.outcome = 'success', e.steps,
       json_extract(e.metrics, '\$.max_steps') $probes
FROM episodes e JOIN cells c ON c.pk = e.cell_pk
JOIN sweep_cells x ON x.cell_pk = e.cell_pk AND x.sweep_id = $sweep
WHERE e.episode < (SELECT episodes FROM sweeps WHERE id = $sweep)
ORDER BY c.task, c.fault, e.episode"

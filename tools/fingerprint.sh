#!/usr/bin/env bash
# Behaviour fingerprint of a faultgrid build: a fixed set of real episodes (every suite, faulted
# and fault-free, scripted and bc, none/cik/jparc), each reduced to its outcome, step count,
# queries and a SHA-256 of its metrics and full trajectory (every action, grip-site and joint
# position). Also trains a tiny bc and a tiny J-PARC checkpoint from scratch and records their
# hashes, so the training pipelines are covered too.
#
# A refactor that claims to change no behaviour must leave the output identical:
#   tools/fingerprint.sh target/debug/faultgrid /tmp/fp > after.tsv
#   diff docs/fingerprint.tsv after.tsv
# Needs `make setup` (the test scene pack). Takes a few minutes on 2 cores.
set -euo pipefail
fg="$(realpath "${1:?usage: tools/fingerprint.sh FAULTGRID_BINARY WORKDIR}")"
work="${2:?usage: tools/fingerprint.sh FAULTGRID_BINARY WORKDIR}"
mkdir -p "$work"
cd "$work"

# Tiny learned models, trained the same way every time (seeded, 2 threads).
if [ ! -f bc/config.json ]; then
  "$fg" backbone train-bc --tasks libero_spatial/0,libero_object/0,libero_goal/0 --episodes 3 \
    --epochs 15 --hidden 64,64 --jobs 2 --out bc >/dev/null 2>bc-train.log
fi
if [ ! -f jparc/config.json ]; then
  "$fg" calibrator collect --tasks libero_object/0,libero_object/4 --backbone scripted --inits 25..27 --joints 0,2,6 \
    --jobs 2 --out data >/dev/null 2>collect.log
  "$fg" calibrator train-encoder --data data --out enc --preset cpu --epochs 3 >/dev/null 2>enc.log
  "$fg" calibrator train --data data --encoder enc --out jparc --preset cpu --epochs 3 >/dev/null 2>train.log
fi

printf 'kind\tname\thash\n'
for d in bc jparc; do
  printf 'checkpoint\t%s\t%s\n' "$d" "$(cat "$d/config.json" "$d/model.safetensors" | sha256sum | cut -c1-16)"
done

printf 'task\tinit\tfault\tbackbone\tcalibrator\toutcome\tsteps\treplans\tmetrics+trajectory\n'
episode() { # task init fault backbone calibrator
  # An infrastructure error exits non-zero but still writes its result: that is behaviour too.
  rm -f ep.json
  "$fg" env run --task "$1" --init "$2" --fault "$3" --backbone "$4" --calibrator "$5" \
    --out ep.json --trajectory >/dev/null 2>ep.log || true
  [ -f ep.json ] || { echo "env run failed: $*" >&2; cat ep.log >&2; exit 1; }
  python3 - "$@" <<'PY'
import hashlib, json, sys
r = json.load(open("ep.json"))
# The stall probes (issue 17) only read the state: hashed without them, the line stays comparable
# with fingerprints recorded before they existed.
metrics = {k: v for k, v in r["metrics"].items() if k != "stalled_at"}
# The trajectory's actions, grip-site and joint positions: the step-trace fields added later
# (issue 18: base actions, velocities, torques, fault flags) are left out for the same reason.
t = r.get("trajectory")
if t is not None:
    t = {k: t[k] for k in ("actions", "eef_pos", "joint_pos")}
h = hashlib.sha256(json.dumps([metrics, t], sort_keys=True).encode()).hexdigest()[:16]
outcome = r["outcome"] if isinstance(r["outcome"], str) else r["outcome"].get("kind", str(r["outcome"]))
print("\t".join(sys.argv[1:4] + [sys.argv[4].split(":")[0], sys.argv[5].split(":")[0], str(outcome), str(r["steps"]), str(r["replans"]), h]))
PY
}

# scripted: every test task, fault-free and three fault kinds.
for task in libero_spatial/0 libero_spatial/3 libero_object/0 libero_object/4 libero_goal/0 \
  libero_goal/1 libero_goal/5 libero_10/0 libero_10/3 libero_10/8; do
  for fault in none lock:j2 friction:j1:300 range-stiff:j0:0.05 range:j0:0.05; do
    episode "$task" 0 "$fault" scripted none
  done
done
# A scheduled fault.
episode libero_object/0 1 lock:j3@0..40 scripted none
# bc, fault-free and locked, with every calibrator.
for task in libero_spatial/0 libero_object/0 libero_goal/0; do
  for fault in none lock:j2 range-stiff:j4:0.05; do
    for cal in none cik "jparc:$work/jparc"; do
      episode "$task" 1 "$fault" "bc:$work/bc" "$cal"
    done
  done
done
# scripted with the calibrators.
for fault in none lock:j0 friction:j5:150; do
  for cal in cik "jparc:$work/jparc"; do
    episode libero_spatial/3 2 "$fault" scripted "$cal"
  done
done

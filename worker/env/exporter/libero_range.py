#!/usr/bin/env python3
"""LIBERO's own rollout with one arm joint's range replaced: the study's range fault, as its
appendix defines it (the range becomes the interval of half-width 0.5·s·r around the joint's
position, clipped to the original limits; nothing else changes).

The Rust env's parity test (`worker/env/tests/parity.rs`) runs this beside its own `range` fault
and compares qpos step for step. The fault starts where the Rust env starts it: right after the
init state is set, before the first action.

Usage: libero_range.py SUITE/INDEX INIT JOINT:RATIO [JOINT:RATIO ...] < actions.json > qpos.json
  actions.json: a JSON list of 7-D actions; qpos.json: {"qpos": [[[...] per action] per case]}.
  Each JOINT:RATIO is one rollout from INIT (LIBERO is imported once for all of them). JOINT is
  0-based (j0..j6); RATIO 1 leaves the range as it is.
"""
import contextlib
import json
import sys

import numpy as np

import export_libero as ex


def band(limits: np.ndarray, q: float, ratio: float) -> np.ndarray:
    """The study's range: half-width 0.5·span·ratio around `q`, clipped to `limits`."""
    lo, hi = float(limits[0]), float(limits[1])
    half = 0.5 * (hi - lo) * ratio
    return np.array([max(lo, q - half), min(hi, q + half)])


def rollouts(
    task: str, init: int, cases: list[tuple[int, float]], actions: list[list[float]]
) -> list[list[list[float]]]:
    import mujoco

    ex._init_libero()
    suite_name, index = task.split("/")
    suite = ex._LIBERO["benchmark_dict"][suite_name]()
    t = suite.get_task(int(index))
    bddl = f"{ex._LIBERO['get_libero_path']('bddl_files')}/{t.problem_folder}/{t.bddl_file}"
    init_states = np.asarray(suite.get_task_init_states(int(index)), dtype=np.float64)

    env = ex.make_env(bddl)
    # The exporter's fixture poses: those of the first reset after seeding (export_task).
    env.seed(0)
    env.reset()
    model = env.env.sim.model._model
    ex.FIXTURE_POSES.clear()
    for f in env.env.fixtures_dict.values():
        bid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_BODY, f.root_body)
        ex.FIXTURE_POSES[f.root_body] = (model.body_pos[bid].copy(), model.body_quat[bid].copy())

    out = []
    for joint, ratio in cases:
        ex.fresh_episode(env, init_states[init])
        model, data = env.env.sim.model._model, env.env.sim.data._data
        jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, f"robot0_joint{joint + 1}")
        if jid < 0:
            raise SystemExit(f"no joint robot0_joint{joint + 1} in {task}")
        original = model.jnt_range[jid].copy()
        q = float(data.qpos[model.jnt_qposadr[jid]])
        model.jnt_range[jid] = band(original, q, ratio)
        qpos = []
        for a in actions:
            env.step(np.asarray(a, dtype=np.float64))
            qpos.append(ex.fl(data.qpos))
        model.jnt_range[jid] = original
        out.append(qpos)
    return out


def main() -> None:
    if len(sys.argv) < 4:
        raise SystemExit(__doc__)
    task, init = sys.argv[1], int(sys.argv[2])
    cases = [(int(j), float(r)) for j, r in (c.split(":") for c in sys.argv[3:])]
    actions = json.load(sys.stdin)
    with contextlib.redirect_stdout(sys.stderr):  # LIBERO prints to stdout
        qpos = rollouts(task, init, cases, actions)
    json.dump({"qpos": qpos}, sys.stdout)


if __name__ == "__main__":
    main()

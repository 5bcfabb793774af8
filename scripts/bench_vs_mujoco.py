#!/usr/bin/env python3
"""hwcpipe's simulator against MuJoCo on the same robot, in the same run.

Exports the robot as MJCF (`hwcpipe robot export ROBOT --mjcf`), then, one after the
other on the same machine, measures physics steps per second of:
  - `hwcpipe bench env --bare` for each backend (tree, rapier): ENVS worlds held at the
    standing pose by PD, stepped at the robot's physics rate;
  - MuJoCo (`mujoco.rollout`) on the exported model: ENVS copies from its standing
    keyframe, position actuators holding it (the stand controller's gains and torque
    limits, as hwcpipe's bare worlds use).
Prints each figure and each backend's ratio to MuJoCo, for 1 and 2 threads.

Usage: python3 scripts/bench_vs_mujoco.py [--robot h1] [--envs 64] [--steps 1000]
           [--threads 1,2] [--hwcpipe target/release/hwcpipe] [--json]
Needs the Python `mujoco` package (pip install mujoco).
"""
import argparse
import json
import subprocess
import sys
import tempfile
import time

import numpy as np


def hwcpipe_rate(exe, robot, physics, envs, control_steps, threads):
    out = subprocess.run(
        [exe, "bench", "env", "--bare", "--json", "--robot", robot, "--physics", physics,
         "--envs", str(envs), "--steps", str(control_steps), "--threads", str(threads)],
        check=True, capture_output=True, text=True,
    ).stdout
    r = json.loads(out)
    return r["physics_steps_per_s"], r["fell_fraction"]


def mujoco_rate(model_path, envs, physics_steps, threads):
    import mujoco
    from mujoco import rollout

    m = mujoco.MjModel.from_xml_path(model_path)
    d = mujoco.MjData(m)
    mujoco.mj_resetDataKeyframe(m, d, 0)
    mujoco.mj_forward(m, d)
    kind = mujoco.mjtState.mjSTATE_FULLPHYSICS
    state = np.empty(mujoco.mj_stateSize(m, kind))
    mujoco.mj_getState(m, d, state, kind)
    # Hold the keyframe: each position actuator's target is its joint's standing angle.
    targets = m.key_qpos[0][m.jnt_qposadr[m.actuator_trnid[:, 0]]]
    init = np.repeat(state[None], envs, axis=0)
    ctrl = np.broadcast_to(targets, (envs, physics_steps, m.nu)).copy()
    out = np.empty((envs, physics_steps, state.size))
    datas = [mujoco.MjData(m) for _ in range(threads)]
    runner = rollout.Rollout(nthread=threads) if threads > 1 else None
    t = time.perf_counter()
    if runner is None:
        rollout.rollout(m, datas[0], init, ctrl, state=out)
    else:
        runner.rollout(m, datas, init, ctrl, state=out)
    secs = time.perf_counter() - t
    # state = [time, qpos...]: the root's height is qpos[2].
    fell = float(np.mean(out[:, :, 3].min(axis=1) < 0.5 * out[:, 0, 3]))
    return envs * physics_steps / secs, fell


def main():
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--robot", default="h1")
    ap.add_argument("--envs", type=int, default=64)
    ap.add_argument("--steps", type=int, default=1000, help="control steps per env")
    ap.add_argument("--threads", default="1,2")
    ap.add_argument("--hwcpipe", default="target/release/hwcpipe")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        model = f"{tmp}/{a.robot}.xml"
        # The stand controller's gains, as `bench env --bare` holds the pose with.
        subprocess.run([a.hwcpipe, "robot", "export", a.robot, "--mjcf", model, "--stand-gains"],
                       check=True, capture_output=True)
        # The robot's physics steps per control step, from a one-step bench.
        probe = json.loads(subprocess.run(
            [a.hwcpipe, "bench", "env", "--bare", "--json", "--robot", a.robot, "--envs", "1",
             "--steps", "1"], check=True, capture_output=True, text=True).stdout)
        substeps = round(probe["physics_steps_per_s"] / probe["env_steps_per_s"])
        rows = []
        for threads in [int(t) for t in a.threads.split(",")]:
            mj, mj_fell = mujoco_rate(model, a.envs, a.steps * substeps, threads)
            row = {"robot": a.robot, "envs": a.envs, "threads": threads,
                   "mujoco_steps_per_s": mj, "mujoco_fell": mj_fell}
            for physics in ["tree", "rapier"]:
                rate, fell = hwcpipe_rate(a.hwcpipe, a.robot, physics, a.envs, a.steps, threads)
                row[f"{physics}_steps_per_s"] = rate
                row[f"{physics}_fell"] = fell
                row[f"{physics}_over_mujoco"] = rate / mj
            rows.append(row)
    if a.json:
        print(json.dumps(rows, indent=2))
        return
    for r in rows:
        print(f"{r['robot']} · {r['envs']} envs · {r['threads']} thread(s): "
              f"MuJoCo {r['mujoco_steps_per_s']:,.0f} physics steps/s · "
              f"tree {r['tree_steps_per_s']:,.0f} ({r['tree_over_mujoco']:.2f}x MuJoCo) · "
              f"rapier {r['rapier_steps_per_s']:,.0f} ({r['rapier_over_mujoco']:.2f}x MuJoCo)")
        falls = {k: r[k] for k in ("mujoco_fell", "tree_fell", "rapier_fell") if r[k] > 0}
        if falls:
            print(f"  fell: {falls}", file=sys.stderr)


if __name__ == "__main__":
    main()

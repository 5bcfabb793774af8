#!/usr/bin/env python3
"""Sim2sim in MuJoCo: a URG-profile policy from a train_policy stage (its actor.onnx and
env.toml) walking the robot exported as MJCF, as legged_gym users check a policy in
MuJoCo before trusting it.

    python3 scripts/sim2sim_mujoco.py STAGE_OUTPUT_DIR --robot h1_lower [--envs 20] [--seconds 12]

It exports the robot (`hwcpipe robot export`), sets the actuators to the env's gains, and
runs the env's observation (URG layout: w, g, command, q - q0, qd, last action, sin/cos
of the gait phase), control rate and reference gait in MuJoCo, with forward commands
spread over 0.5-1.0 m/s and no noise. It prints the share of robots standing after the
episode and the v_x mean absolute error (base frame, while up), and `--json` prints both.
Needs `pip install mujoco onnxruntime`.
"""

import argparse
import json
import math
import os
import subprocess
import sys
import tempfile
import tomllib

import mujoco
import numpy as np
import onnxruntime as ort


def quat_rotate_inverse(q, v):
    """v in the frame of the unit quaternion q = (w, x, y, z)."""
    w, x, y, z = q
    r = np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
            [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
            [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
        ]
    )
    return r.T @ v


def roll_pitch(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    return roll, pitch


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("stage", help="a train_policy stage's output directory")
    ap.add_argument("--robot", required=True)
    ap.add_argument("--hwcpipe", default="target/release/hwcpipe")
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    with open(os.path.join(a.stage, "env.toml"), "rb") as f:
        env = tomllib.load(f)
    if env.get("profile") != "urg":
        sys.exit("this script runs URG-profile policies (env.toml profile = \"urg\")")
    xml = os.path.join(tempfile.mkdtemp(), f"{a.robot}.xml")
    subprocess.run([a.hwcpipe, "robot", "export", a.robot, "--mjcf", xml], check=True,
                   stdout=subprocess.DEVNULL)
    show = subprocess.run([a.hwcpipe, "robot", "show", a.robot, "--json"], check=True,
                          capture_output=True, text=True)
    ctl = json.loads(show.stdout)["control"]
    model = mujoco.MjModel.from_xml_path(xml)
    names = [model.actuator(i).name for i in range(model.nu)]
    # The env's gain rules (first match by substring) replace the exported walking gains.
    for i, n in enumerate(names):
        for rule in env.get("gains", []):
            if rule["match"] in n:
                kp, kd = rule["stiffness"], rule["damping"]
                model.actuator_gainprm[i, 0] = kp
                model.actuator_biasprm[i, 1] = -kp
                model.actuator_biasprm[i, 2] = -kd
                break
    key = model.key("stand")
    q0 = np.array(key.ctrl)
    hz = env["control_hz"]
    substeps = round(1.0 / hz / model.opt.timestep)
    sc = env["obs_scales"]
    period = env["rewards"]["gait_period"]
    rg = env["reference_gait"]
    legs = []
    for side in ("left", "right"):
        idx = lambda part: next(i for i, n in enumerate(names) if n.startswith(side) and part in n)
        ankle = [i for i, n in enumerate(names) if n.startswith(side) and "ankle_pitch" in n]
        legs.append((idx("hip_pitch"), idx("knee"), ankle[0] if ankle else idx("ankle")))
    policy = ort.InferenceSession(os.path.join(a.stage, "actor.onnx"))
    nominal = ctl["nominal_base_height"]
    up, err, n_err = 0, 0.0, 0
    for e in range(a.envs):
        vx = 0.5 + 0.5 * (e + 0.5) / a.envs
        d = mujoco.MjData(model)
        mujoco.mj_resetDataKeyframe(model, d, key.id)
        action = np.zeros(model.nu)
        fell = False
        for k in range(round(a.seconds * hz)):
            t = k / hz
            phase = (t % period) / period
            quat = d.qpos[3:7]
            w = d.qvel[3:6]  # body frame for a free joint
            g = quat_rotate_inverse(quat, np.array([0.0, 0.0, -1.0]))
            q, qd = d.qpos[7:], d.qvel[6:]
            cmd = np.array([vx, 0.0, 0.0]) * np.array(sc["command"])
            obs = np.concatenate([w * sc["ang_vel"], g, cmd, (q - q0) * sc["dof_pos"],
                                  qd * sc["dof_vel"], action,
                                  [math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase)]])
            action = policy.run(None, {"obs": obs[None].astype(np.float32)})[0][0].astype(np.float64)
            action = np.clip(action, -env["action_clip"], env["action_clip"])
            target = q0 + ctl["action_scale"] * action
            if rg.get("enabled"):
                theta = rg["stride"] * vx
                for leg, (hip, knee, ank) in enumerate(legs):
                    p = (phase + 0.5 * leg) % 1.0
                    if p < rg["stance"]:
                        sag = theta * (2 * p / rg["stance"] - 1)
                    else:
                        s = (p - rg["stance"]) / (1 - rg["stance"])
                        lift = rg["amplitude"] * math.sin(math.pi * s)
                        target[hip] -= lift
                        target[knee] += 2 * lift
                        target[ank] -= lift
                        sag = theta * math.cos(math.pi * s)
                    target[hip] += sag
                    target[ank] -= sag
            d.ctrl[:] = target
            for _ in range(substeps):
                mujoco.mj_step(model, d)
            roll, pitch = roll_pitch(d.qpos[3:7])
            if d.qpos[2] < 0.5 * nominal or abs(roll) > 0.8 or abs(pitch) > 1.0:
                fell = True
                break
            if t >= 2.0:
                v = quat_rotate_inverse(d.qpos[3:7], d.qvel[0:3])
                err += abs(v[0] - vx)
                n_err += 1
        up += not fell
    out = {"envs": a.envs, "success": up / a.envs, "vx_mae": err / max(n_err, 1)}
    if a.json:
        print(json.dumps(out))
    else:
        print(f"MuJoCo {mujoco.__version__}: {up}/{a.envs} up after {a.seconds} s, "
              f"v_x MAE {out['vx_mae']:.3f} m/s (after 2 s, while up)")


if __name__ == "__main__":
    main()

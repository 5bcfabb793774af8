#!/usr/bin/env python3
"""Sim2sim in MuJoCo: a URG-profile policy (a train_policy output or an exported one under
models/: its actor.onnx and env.toml) walking a robot in MuJoCo, as unitree_rl_gym's
deploy/deploy_mujoco/deploy_mujoco.py checks a policy before it goes on the robot. Given
an HWC-LoCo controller (a train_selector output or models/quickstart/hwcloco: its
selector.onnx and the two policies' folders), the selector picks the acting policy at
every control step from the observation and its previous choice, and the share of steps
the recovery policy acted is printed too.

    python3 scripts/sim2sim_mujoco.py POLICY_DIR --robot h1_lower [--mjcf scene.xml]
        [--envs 20] [--seconds 12] [--delay 0] [--hold-heading] [--json]

Without --mjcf the robot is this project's own, exported (`hwcpipe robot export --mjcf`).
With --mjcf it is any MJCF of the robot, e.g. unitree_rl_gym's
resources/robots/h1/scene.xml: its joints are matched to the policy's by name, and its
actuators are driven as they come, position servos given the env's gains and torque
motors given PD torques computed at every physics step (as deploy_mujoco.py does, at the
model's time step: 2 ms for Unitree's H1). Gains, default pose, torque limits and control
rate are the policy's env's (robot.toml, overridden by the env's gain rules). The env's
observation (URG layout: w, g, command, q - q0, qd, last action, sin/cos of the gait
phase) and reference gait are rebuilt here.

Each robot walks straight ahead at a command spread over 0.5-1.0 m/s, without noise;
--delay applies every action that many control steps late; --hold-heading steers as
heading mode does (as the evaluation's `hold_heading`). It prints the share of robots
up after the episode, the v_x and v_y mean absolute errors (base frame, after 2 s, while
up), the lateral drift (metres off the start heading's line per 10 m walked) and the
heading change (degrees), over the robots up at the end; --json prints them as one object.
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
from collections import deque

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


def roll_pitch_yaw(q):
    w, x, y, z = q
    roll = math.atan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y))
    pitch = math.asin(max(-1.0, min(1.0, 2 * (w * y - z * x))))
    yaw = math.atan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))
    return roll, pitch, yaw


def hwcpipe_json(exe, *args):
    out = subprocess.run([exe, *args], check=True, capture_output=True, text=True)
    return json.loads(out.stdout)


class Robot:
    """The policy's joints in the MJCF: addresses, gains, limits and actuator kind."""

    def __init__(self, model, joints, env):
        self.names = [j["name"] for j in joints]
        self.q0 = np.array([j["default"] for j in joints])
        self.kp = np.array([j["stiffness"] for j in joints], dtype=float)
        self.kd = np.array([j["damping"] for j in joints], dtype=float)
        self.tau_max = np.array([j["torque_limit"] for j in joints], dtype=float)
        # The env's gain rules (first match by joint-name substring) replace the robot's.
        for i, n in enumerate(self.names):
            for rule in env.get("gains", []):
                if rule["match"] in n:
                    self.kp[i], self.kd[i] = rule["stiffness"], rule["damping"]
                    break
        self.qadr, self.vadr, self.act = [], [], []
        by_joint = {int(model.actuator_trnid[a, 0]): a for a in range(model.nu)}
        for n in self.names:
            jid = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_JOINT, n)
            if jid < 0:
                sys.exit(f"the MJCF has no joint `{n}` (the policy's joints: {', '.join(self.names)})")
            if jid not in by_joint:
                sys.exit(f"the MJCF has no actuator on joint `{n}`")
            self.qadr.append(int(model.jnt_qposadr[jid]))
            self.vadr.append(int(model.jnt_dofadr[jid]))
            self.act.append(by_joint[jid])
        # Per leg: the hip pitch, knee, ankle (pitch), hip roll and hip yaw dofs the
        # reference gait moves.
        self.legs = []
        for side in ("left", "right"):
            idx = lambda part: next(i for i, n in enumerate(self.names)
                                    if n.startswith(side) and part in n)
            pitch = [i for i, n in enumerate(self.names) if n.startswith(side) and "ankle_pitch" in n]
            self.legs.append((idx("hip_pitch"), idx("knee"), pitch[0] if pitch else idx("ankle"),
                              idx("hip_roll"), idx("hip_yaw")))
        self.servo = [int(model.actuator_biastype[a]) == int(mujoco.mjtBias.mjBIAS_AFFINE)
                      for a in self.act]
        for i, a in enumerate(self.act):
            if self.servo[i]:
                model.actuator_gainprm[a, 0] = self.kp[i]
                model.actuator_biasprm[a, 1] = -self.kp[i]
                model.actuator_biasprm[a, 2] = -self.kd[i]

    def q(self, d):
        return d.qpos[self.qadr]

    def qd(self, d):
        return d.qvel[self.vadr]

    def drive(self, d, target):
        """Servos get the target; motors the PD torque, at this physics step."""
        tau = np.clip(self.kp * (target - self.q(d)) - self.kd * self.qd(d),
                      -self.tau_max, self.tau_max)
        for i, a in enumerate(self.act):
            d.ctrl[a] = target[i] if self.servo[i] else tau[i]


def reference_offsets(env, robot, phase, cmd):
    """The env's reference gait at the command (v_x, v_y, w_z) (src/env/locomotion.rs)."""
    rg = env["reference_gait"]
    out = np.zeros(len(robot.names))
    if not rg.get("enabled"):
        return out
    theta = rg["stride"] * cmd[0]
    phi = rg.get("side_stride", 0.0) * cmd[1]
    psi = rg.get("turn", 0.0) * cmd[2]
    for leg, (hip, knee, ank, roll, yaw) in enumerate(robot.legs):
        p = (phase + 0.5 * leg) % 1.0
        if p < rg["stance"]:
            sweep = 1 - 2 * p / rg["stance"]
        else:
            s = (p - rg["stance"]) / (1 - rg["stance"])
            lift = rg["amplitude"] * math.sin(math.pi * s)
            out[hip] -= lift
            out[knee] += 2 * lift
            out[ank] -= lift
            sweep = -math.cos(math.pi * s)
        out[hip] += -theta * sweep
        out[ank] -= -theta * sweep
        out[roll] += phi * sweep
        out[yaw] += psi * sweep
    return out


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("policy", help="a train_policy output or exported policy (actor.onnx, env.toml), "
                                   "or an HWC-LoCo controller (selector.onnx and both policies)")
    ap.add_argument("--robot", required=True, help="the robot the policy was trained on")
    ap.add_argument("--mjcf", help="the MJCF to walk (default: the robot, exported)")
    ap.add_argument("--hwcpipe", default="target/release/hwcpipe")
    ap.add_argument("--envs", type=int, default=20)
    ap.add_argument("--seconds", type=float, default=12.0)
    ap.add_argument("--delay", type=int, default=0, help="control steps of action latency")
    ap.add_argument("--hold-heading", action="store_true",
                    help="steer as heading mode does: w_z = 0.5 x the error from the start "
                         "heading, within +-0.5 rad/s")
    ap.add_argument("--json", action="store_true")
    a = ap.parse_args()

    selector = None
    actors_dir = [a.policy]
    if os.path.isfile(os.path.join(a.policy, "controller.json")):
        sel = os.path.join(a.policy, "selector.onnx")
        if not os.path.isfile(sel):
            sys.exit(f"{a.policy}: no selector.onnx (a controller trained before it was exported)")
        selector = ort.InferenceSession(sel)
        actors_dir = [os.path.join(a.policy, "goal_tracking"), os.path.join(a.policy, "recovery")]
    for d in actors_dir:
        for f in ("env.toml", "actor.onnx"):
            if not os.path.isfile(os.path.join(d, f)):
                sys.exit(f"{d}: no {f} (a train_policy output or an exported policy has both)")
    env_file = os.path.join(actors_dir[0], "env.toml")
    try:
        with open(env_file, "rb") as f:
            env = tomllib.load(f)
    except tomllib.TOMLDecodeError as e:
        sys.exit(f"{env_file}: {e}")
    if env.get("profile") != "urg":
        sys.exit("this script runs URG-profile policies (env.toml profile = \"urg\")")
    info = hwcpipe_json(a.hwcpipe, "robot", "show", a.robot, "--json")
    ctl = info["control"]
    xml = a.mjcf
    if xml is None:
        xml = os.path.join(tempfile.mkdtemp(), f"{a.robot}.xml")
        subprocess.run([a.hwcpipe, "robot", "export", a.robot, "--mjcf", xml], check=True,
                       stdout=subprocess.DEVNULL)
    try:
        model = mujoco.MjModel.from_xml_path(xml)
    except ValueError as e:
        sys.exit(f"{xml}: MuJoCo cannot load it: {e}")
    robot = Robot(model, info["joints"], env)
    hz = env.get("control_hz") or ctl["control_hz"]
    substeps = round(1.0 / hz / model.opt.timestep)
    sc = env["obs_scales"]
    period = env["rewards"]["gait_period"]
    actors = [ort.InferenceSession(os.path.join(d, "actor.onnx")) for d in actors_dir]
    nominal = ctl["nominal_base_height"]
    key = mujoco.mj_name2id(model, mujoco.mjtObj.mjOBJ_KEY, "stand")

    up, err, n_err, off, along, turns = 0, np.zeros(2), 0, 0.0, 0.0, []
    choices = [0, 0]
    for e in range(a.envs):
        vx = 0.5 + 0.5 * (e + 0.5) / a.envs
        d = mujoco.MjData(model)
        if key >= 0 and a.mjcf is None:
            mujoco.mj_resetDataKeyframe(model, d, key)
        else:
            d.qpos[0:3] = [0.0, 0.0, nominal + 0.02]
            d.qpos[3:7] = [1.0, 0.0, 0.0, 0.0]
            d.qpos[robot.qadr] = robot.q0
        mujoco.mj_forward(model, d)
        start = d.qpos[0:2].copy()
        yaw0 = roll_pitch_yaw(d.qpos[3:7])[2]
        action = np.zeros(len(robot.names))
        pending = deque()
        fell = False
        previous = -1.0
        for k in range(round(a.seconds * hz)):
            t = k / hz
            phase = (t % period) / period
            quat = d.qpos[3:7]
            w = d.qvel[3:6]  # body frame for a free joint
            g = quat_rotate_inverse(quat, np.array([0.0, 0.0, -1.0]))
            wz = 0.0
            if a.hold_heading:
                # (its own name: `off` sums the lateral offsets over the robots)
                yaw_err = yaw0 - roll_pitch_yaw(quat)[2]
                wz = float(np.clip(0.5 * math.atan2(math.sin(yaw_err), math.cos(yaw_err)),
                                   -0.5, 0.5))
            command = np.array([vx, 0.0, wz])
            cmd = command * np.array(sc["command"])
            obs = np.concatenate([w * sc["ang_vel"], g, cmd,
                                  (robot.q(d) - robot.q0) * sc["dof_pos"],
                                  robot.qd(d) * sc["dof_vel"], action,
                                  [math.sin(2 * math.pi * phase), math.cos(2 * math.pi * phase)]])
            o = obs[None].astype(np.float32)
            pick = 0
            if selector is not None:
                q = selector.run(None, {"obs": o, "previous": np.array([[previous]], np.float32)})[0][0]
                pick = int(np.argmax(q))
                previous = float(pick)
                choices[pick] += 1
            action = actors[pick].run(None, {"obs": o})[0][0].astype(np.float64)
            action = np.clip(action, -env["action_clip"], env["action_clip"])
            # The env's delay line: the oldest of the last `delay + 1` actions.
            pending.append(action)
            while len(pending) > a.delay + 1:
                pending.popleft()
            applied = pending[0]
            target = robot.q0 + reference_offsets(env, robot, phase, command) + ctl["action_scale"] * applied
            for _ in range(substeps):
                robot.drive(d, target)
                mujoco.mj_step(model, d)
            roll, pitch, _ = roll_pitch_yaw(d.qpos[3:7])
            if d.qpos[2] < 0.5 * nominal or abs(roll) > 0.8 or abs(pitch) > 1.0:
                fell = True
                break
            if t >= 2.0:
                v = quat_rotate_inverse(d.qpos[3:7], d.qvel[0:3])
                err += np.abs(v[0:2] - [vx, 0.0])
                n_err += 1
        up += not fell
        dx, dy = d.qpos[0] - start[0], d.qpos[1] - start[1]
        forward = dx * math.cos(yaw0) + dy * math.sin(yaw0)
        lateral = -dx * math.sin(yaw0) + dy * math.cos(yaw0)
        if not fell and forward >= 1.0:
            off += abs(lateral)
            along += forward
            turn = roll_pitch_yaw(d.qpos[3:7])[2] - yaw0
            turns.append(abs(math.degrees(math.atan2(math.sin(turn), math.cos(turn)))))
    out = {
        "envs": a.envs,
        "success": up / a.envs,
        "vx_mae": err[0] / max(n_err, 1),
        "vy_mae": err[1] / max(n_err, 1),
        "lateral_drift_per_10m": 10.0 * off / along if along > 0 else None,
        "heading_change_deg": float(np.mean(turns)) if turns else None,
        "recovery_fraction": choices[1] / max(sum(choices), 1) if selector is not None else None,
        "delay_steps": a.delay,
        "hold_heading": a.hold_heading,
        "mjcf": xml,
    }
    if a.json:
        print(json.dumps(out))
    else:
        drift = "-" if out["lateral_drift_per_10m"] is None else f"{out['lateral_drift_per_10m']:.2f}"
        print(f"MuJoCo {mujoco.__version__}: {up}/{a.envs} up after {a.seconds} s, "
              f"v_x MAE {out['vx_mae']:.3f} m/s, v_y MAE {out['vy_mae']:.3f} m/s "
              f"(after 2 s, while up), drift {drift} m per 10 m, heading change "
              f"{out['heading_change_deg'] or 0:.0f} deg"
              + ("" if selector is None else f", recovery {100 * out['recovery_fraction']:.1f} % of steps"))


if __name__ == "__main__":
    main()

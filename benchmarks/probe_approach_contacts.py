"""Which rollouts touch a task's objects before the grippers close (MuJoCo).

Draws ``--samples`` weight vectors from a run's initial search distribution
(the demonstrations' prior, its std scaled by ``--prior-scale``, as
``LearnConfig.prior_scale`` does) plus the ProMP conditioned on the task's
targets, executes each on the MuJoCo backend one physics step at a time up to
``--until`` seconds (default: the first grasp), and prints, per rollout, the
first time each pair of bodies (an object and anything else) was in contact.
A floating object that is touched before the grasp drifts off, and every error
after it becomes unpredictable to a search: this shows whether the approach
itself touches it (the conditioned mean) or only the broader samples do.

Usage::

    MUJOCO_GL=egl .venv/bin/python benchmarks/probe_approach_contacts.py \\
        --task space_assembly3 --seed 0 --samples 20 --prior-scale 1.0
"""

from __future__ import annotations

import argparse

import mujoco
import numpy as np

from dereps.learn import LearnConfig
from dereps.learn.build import build_skill
from dereps.sim.mujoco.backend import MujocoBackend, _limits
from dereps.skill import condition_on_task


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--task", default="space_assembly3")
    ap.add_argument("--seed", type=int, default=0, help="seed of the demonstrations (and of the draw)")
    ap.add_argument("--samples", type=int, default=20)
    ap.add_argument("--prior-scale", type=float, default=1.0, help="std multiplier of the prior")
    ap.add_argument("--until", type=float, default=None, help="s (default: the first grasp's time)")
    args = ap.parse_args()
    cfg = LearnConfig.for_task(args.task, backend="mujoco", seed=args.seed, threads=1,
                               prior_scale=args.prior_scale)
    skill, demo_promp, _, prior = build_skill(cfg)
    be = skill.backend
    if not isinstance(be, MujocoBackend):
        raise SystemExit("this probe needs the MuJoCo backend")
    until = args.until if args.until is not None else min(g.time for g in skill.task.scene.grasps)
    rng = np.random.default_rng(args.seed)
    W = np.vstack([condition_on_task(demo_promp, skill.task).mean[None],
                   rng.multivariate_normal(prior.mean, prior.cov, size=args.samples)])
    cmd = skill.command(W)
    q = np.asarray(be.rig.ik_trajectory(cmd.pos, cmd.quat, **dict(be.config.ik_options)).q)
    q = np.clip(q, *_limits())  # as MujocoBackend.execute_joint_targets does
    m, dt = be.model, be.timestep
    n_phys = int(round(cmd.time[-1] / dt)) + 1
    grip = be._gripper_schedule(n_phys)
    objects = {mujoco.mj_name2id(m, mujoco.mjtObj.mjOBJ_BODY, o.name) for o in skill.task.scene.objects}

    def body(g: int) -> str:
        b = int(m.geom_bodyid[g])
        return mujoco.mj_id2name(m, mujoco.mjtObj.mjOBJ_BODY, b) or f"body{b}"

    d = mujoco.MjData(m)
    touched = 0
    for k in range(W.shape[0]):
        ctrl = be._controls(cmd.time, q[k:k + 1], n_phys, grip)[0]
        mujoco.mj_setState(m, d, be.initial_state(q[k:k + 1, 0])[0], mujoco.mjtState.mjSTATE_FULLPHYSICS)
        first: dict[tuple[str, str], float] = {}
        for i in range(int(round(until / dt))):
            d.ctrl[:] = ctrl[i]
            mujoco.mj_step(m, d)
            for c in d.contact[:d.ncon]:
                b1, b2 = int(m.geom_bodyid[c.geom1]), int(m.geom_bodyid[c.geom2])
                if c.dist < 0 and (b1 in objects or b2 in objects):
                    first.setdefault(tuple(sorted((body(c.geom1), body(c.geom2)))), round(i * dt, 3))
        touched += bool(first) and k > 0
        label = "conditioned mean" if k == 0 else f"sample {k}"
        print(f"{label:>16}: " + (", ".join(f"{a}-{b} at {t} s" for (a, b), t in sorted(first.items(), key=lambda x: x[1]))
                                  or "no contact"))
    print(f"{touched} of {args.samples} samples touch an object before {until} s "
          f"(prior std x {args.prior_scale})")


if __name__ == "__main__":
    main()

"""Nominal grasp search: an object pose both arms reach, away from limits and singularities.

Runs on the robot alone in MuJoCo C (float64, no compilation), before the
scene is assembled (`jaxident.plants.scene.build`). The inverse kinematics
is the MJX plant's reset IK (`MJXPlant.solve_ik`) written out in NumPy:
damped least squares per arm with a null-space pull towards the seed,
clipped to the joint limits, so a pose accepted here is one the plant's
reset reaches.

Search (docs/ALGORITHM.md §4): candidate nominal grasps perturb the
end-effector poses of the home keyframe (or of qpos0) — the surface
end-effector position within a box, both orientations by a bounded random
rotation — with the object's virtual sticks r1_e1, r2_e2 fixed (eq. (1)).
Each candidate is solved from the home posture and scored by

- reach: IK residual below ``tol``;
- joint limits: the smallest normalised margin
  ``min(q − q_lo, q_hi − q)/(q_hi − q_lo)`` over the limited arm joints;
- manipulability: the smallest singular value of each arm's Jacobian with
  its linear rows divided by the arm's length (base joint to end-effector),
  i.e. of the map from joint speeds to [v/L; ω].

The best few admissible candidates are then checked against randomised
trials drawn around them (the `TrialRanges` spreads), and the one with the
most reachable trials (then the best score) wins.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import mujoco
import numpy as np

from jaxident.plants.nominal import Nominal

IK_ITERS = 40  # as MJXPlant.ik_iters
IK_DAMPING = 1e-4  # as MJXPlant.ik_damping
NULL_GAIN = 0.2  # null-space pull towards the seed, as MJXPlant.solve_ik


class Found(NamedTuple):
    """Result of `find_nominal`."""

    nominal: Nominal
    q: np.ndarray  # arm joints at the nominal grasp, [q1; q2]
    margin: float  # joint-limit margin at the nominal grasp
    manipulability: float  # smallest normalised singular value, both arms
    reachable_fraction: float  # of the randomised trials checked
    counts: dict  # candidates rejected by each criterion


class _Arms:
    """The two arms of a robot model for NumPy IK."""

    def __init__(self, r: mujoco.MjModel, sites, joints):
        self.r = r
        self.d = mujoco.MjData(r)
        self.site = [r.site(s).id for s in sites]
        self.qadr = [np.asarray([r.jnt_qposadr[r.joint(n).id] for n in js]) for js in joints]
        self.dadr = [np.asarray([r.jnt_dofadr[r.joint(n).id] for n in js]) for js in joints]
        jid = [np.asarray([r.joint(n).id for n in js]) for js in joints]
        self.base_jnt = [int(j[0]) for j in jid]
        lim = [r.jnt_limited[j].astype(bool) for j in jid]
        self.lo = [np.where(li, r.jnt_range[j, 0], -np.inf) for li, j in zip(lim, jid, strict=True)]
        self.hi = [np.where(li, r.jnt_range[j, 1], np.inf) for li, j in zip(lim, jid, strict=True)]
        self.n = [len(js) for js in joints]

    def fk(self, q):
        d = self.d
        d.qpos[:] = self.r.qpos0
        d.qpos[self.qadr[0]] = q[: self.n[0]]
        d.qpos[self.qadr[1]] = q[self.n[0] :]
        mujoco.mj_kinematics(self.r, d)
        mujoco.mj_comPos(self.r, d)
        return d

    def pose(self, d, arm):
        s = self.site[arm]
        return d.site_xpos[s].copy(), d.site_xmat[s].reshape(3, 3).copy()

    def jac(self, d, arm):
        jp, jr = np.zeros((3, self.r.nv)), np.zeros((3, self.r.nv))
        mujoco.mj_jacSite(self.r, d, jp, jr, self.site[arm])
        cols = self.dadr[arm]
        return np.concatenate([jp[:, cols], jr[:, cols]])

    def split(self, q):
        return q[: self.n[0]], q[self.n[0] :]


def _rot_error(Rt, R):
    q = np.zeros(4)
    mujoco.mju_mat2Quat(q, (Rt @ R.T).reshape(9))
    return 2.0 * q[1:] * (1.0 if q[0] >= 0 else -1.0)


def _targets(nom: Nominal):
    p2, R2, R1 = (np.asarray(x, float) for x in (nom.p_e2, nom.R_e2, nom.R_e1))
    p_c = p2 + R2 @ np.asarray(nom.r2_e2, float)
    p1 = p_c - R1 @ np.asarray(nom.r1_e1, float)
    return (p1, R1), (p2, R2)


def solve_ik(arms: _Arms, nom: Nominal, seed: np.ndarray, iters: int = IK_ITERS):
    """The plant's reset IK in NumPy: (q, residual)."""
    targets = _targets(nom)
    q = seed.copy()
    seeds = arms.split(seed)
    for _ in range(iters):
        d = arms.fk(q)
        dq = []
        for arm, (pt, Rt) in enumerate(targets):
            p, R = arms.pose(d, arm)
            e = np.concatenate([pt - p, _rot_error(Rt, R)])
            J = arms.jac(d, arm)
            Jp = J.T @ np.linalg.inv(J @ J.T + IK_DAMPING * np.eye(6))
            qa = arms.split(q)[arm]
            if arms.n[arm] > 6:  # null-space pull only where there is a null space
                null = np.eye(arms.n[arm]) - Jp @ J
                dq.append(Jp @ e + null @ (NULL_GAIN * (seeds[arm] - qa)))
            else:
                dq.append(Jp @ e)
        q = np.clip(q + np.concatenate(dq), np.concatenate(arms.lo), np.concatenate(arms.hi))
    d = arms.fk(q)
    err = []
    for arm, (pt, Rt) in enumerate(targets):
        p, R = arms.pose(d, arm)
        err.append(np.concatenate([pt - p, _rot_error(Rt, R)]))
    return q, float(np.linalg.norm(np.concatenate(err)))


def _margin(arms: _Arms, q) -> float:
    lo, hi = np.concatenate(arms.lo), np.concatenate(arms.hi)
    lim = np.isfinite(lo) & np.isfinite(hi)
    if not lim.any():
        return 0.5
    m = np.minimum(q - lo, hi - q)[lim] / (hi - lo)[lim]
    return float(m.min())


def _manipulability(arms: _Arms, q) -> float:
    d = arms.fk(q)
    out = []
    for arm in (0, 1):
        J = arms.jac(d, arm)
        L = max(np.linalg.norm(d.xanchor[arms.base_jnt[arm]] - d.site_xpos[arms.site[arm]]), 0.1)
        J = np.concatenate([J[:3] / L, J[3:]])
        out.append(np.linalg.svd(J, compute_uv=False)[-1])
    return float(min(out))


def _rand_rot(rng, max_angle):
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    ang = max_angle * rng.uniform()
    R = np.zeros(9)
    quat = np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * axis])
    mujoco.mju_quat2Mat(R, quat)
    return R.reshape(3, 3)


def seed_for(r, sites, joints, nominal: Nominal, q_home: np.ndarray) -> np.ndarray:
    """IK seed of the plant for a given nominal grasp.

    The home posture itself when it already holds the nominal object (IK
    residual at home below 1e-3: a robot whose home keyframe was placed at
    its nominal grasp keeps it bit for bit), else the IK solution from home.
    """
    arms = _Arms(r, sites, joints)
    _, res0 = solve_ik(arms, nominal, q_home, iters=0)
    if res0 < 1e-3:
        return q_home
    q, _ = solve_ik(arms, nominal, q_home, iters=4 * IK_ITERS)
    return q


def find_nominal(
    r: mujoco.MjModel,
    sites: tuple,
    joints: tuple,
    *,
    r1_e1=(0.2, 0.0, 0.0),
    r2_e2=(0.0, -0.15, 0.0),
    n_candidates: int = 192,
    pos_box: float = 0.15,
    rot_spread: float | None = None,
    tol: float = 1e-4,
    margin_min: float = 0.05,
    manip_min: float = 0.05,
    n_check: int = 6,
    n_trials: int = 24,
    seed: int = 0,
) -> Found:
    """Search a nominal grasp of the robot ``r`` (robot alone, MuJoCo C).

    Args:
      r: the compiled robot.
      sites: (rod, surface) end-effector site names.
      joints: (rod, surface) lists of arm joint names.
      r1_e1, r2_e2: the nominal object's virtual sticks (eq. (1)) [m]; the
        end-effector x axis is taken as the gripper's approach direction.
      n_candidates: candidate grasps (the first is the home poses unperturbed).
      pos_box: half-width of the box of surface end-effector positions [m].
      rot_spread: largest rotation of each candidate orientation [rad];
        default 0.6 from a home keyframe, π (any orientation) without one.
      tol: IK residual that counts as reached [m, rad].
      margin_min: smallest admissible joint-limit margin (fraction of range).
      manip_min: smallest admissible normalised singular value.
      n_check, n_trials: best candidates checked against randomised trials
        (the default `TrialRanges` spreads), and trials per candidate.
      seed: NumPy seed of the candidates.

    Returns:
      `Found`.

    Raises:
      ValueError: no candidate is admissible; says how many failed each
        criterion and the best value reached.
    """
    arms = _Arms(r, sites, joints)
    key = mujoco.mj_name2id(r, mujoco.mjtObj.mjOBJ_KEY, "home")
    qpos = r.key_qpos[key] if key >= 0 else r.qpos0
    q_home = np.concatenate([qpos[a] for a in arms.qadr])
    d = arms.fk(q_home)
    (p1h, R1h), (p2h, R2h) = arms.pose(d, 0), arms.pose(d, 1)
    d = arms.fk(q_home)  # pose() copied; d is reused below
    r1, r2 = np.asarray(r1_e1, float), np.asarray(r2_e2, float)
    # Centre the object between the hands: the joint point at their midpoint
    # (without a home keyframe, halfway from there to the arms' bases, since
    # qpos0 may stretch the arms to the edge of their reach).
    p_c = 0.5 * (p1h + p2h)
    if key < 0:
        bases = [d.xanchor[j] for j in arms.base_jnt]
        p_c = 0.5 * (p_c + 0.5 * (bases[0] + bases[1]))
    if rot_spread is None:
        rot_spread = 0.6 if key >= 0 else math.pi
    p2_centre = p_c - R2h @ r2
    rng = np.random.default_rng(seed)
    rows = []
    counts = {"reach": 0, "joint_limits": 0, "manipulability": 0}
    best = {"residual": np.inf, "margin": -np.inf, "manipulability": -np.inf}
    for i in range(n_candidates):
        if i == 0:
            p2, R2, R1 = p2_centre, R2h, R1h
        else:
            p2 = p2_centre + rng.uniform(-pos_box, pos_box, 3)
            R2 = _rand_rot(rng, rot_spread) @ R2h
            R1 = _rand_rot(rng, rot_spread) @ R1h
        nom = Nominal(p2, R2, R1, r1, r2)
        # From home, then from that solution (its null-space pull then vanishes:
        # for a 6-joint arm the pull towards a far seed biases the solution).
        q, res = solve_ik(arms, nom, q_home, iters=3 * IK_ITERS)
        q, res = solve_ik(arms, nom, q, iters=IK_ITERS)
        best["residual"] = min(best["residual"], res)
        if not res <= tol:
            counts["reach"] += 1
            continue
        mg = _margin(arms, q)
        best["margin"] = max(best["margin"], mg)
        if mg < margin_min:
            counts["joint_limits"] += 1
            continue
        mp = _manipulability(arms, q)
        best["manipulability"] = max(best["manipulability"], mp)
        if mp < manip_min:
            counts["manipulability"] += 1
            continue
        rows.append((min(mg / margin_min, mp / manip_min), nom, q, mg, mp))
    if not rows:
        raise ValueError(
            f"no reachable nominal object pose for sites {sites[0]!r}, {sites[1]!r}: of "
            f"{n_candidates} candidates around the home posture, {counts['reach']} failed reach "
            f"(best IK residual {best['residual']:.3g} > {tol}), {counts['joint_limits']} joint "
            f"limits (best margin {best['margin']:.3g} < {margin_min}), "
            f"{counts['manipulability']} manipulability (best {best['manipulability']:.3g} < "
            f"{manip_min}): move the home keyframe so that the hands face each other about "
            f"{np.linalg.norm(r1) + np.linalg.norm(r2):.2f} m apart within both arms' reach, "
            f"or pass a nominal grasp"
        )
    rows.sort(key=lambda x: -x[0])
    checked = []
    dev = _trial_deviations(n_trials, r1, r2, seed)
    for score, nom, q, mg, mp in rows[:n_check]:
        ok = 0
        for dp, dR2, dR1, tr1, tr2 in dev:
            tnom = Nominal(nom.p_e2 + dp, dR2 @ nom.R_e2, dR1 @ nom.R_e1, tr1, tr2)
            ok += solve_ik(arms, tnom, q)[1] <= 1e-3
        checked.append((ok / n_trials, score, nom, q, mg, mp))
    checked.sort(key=lambda x: (-x[0], -x[1]))
    frac, _, nom, q, mg, mp = checked[0]
    nom = Nominal(*(np.asarray(x).tolist() for x in nom))
    return Found(nom, q, mg, mp, frac, counts)


def _trial_deviations(n, r1, r2, seed):
    """Perturbations of the default `TrialRanges` spreads (position, rotations, sticks)."""
    from jaxident.trials import TrialRanges

    tr = TrialRanges()
    rng = np.random.default_rng(seed + 1)
    out = []
    for _ in range(n):
        dp = tr.pos_spread * rng.uniform(-1, 1, 3)
        sticks = []
        for v in (r1, r2):
            u = v / np.linalg.norm(v)
            axis = np.cross(u, rng.normal(size=3))
            axis /= np.linalg.norm(axis)
            ang = tr.offset_tilt * rng.uniform()
            R = np.zeros(9)
            mujoco.mju_quat2Mat(R, np.concatenate([[math.cos(ang / 2)], math.sin(ang / 2) * axis]))
            scale = rng.uniform(1 - tr.offset_scale, 1 + tr.offset_scale)
            sticks.append(R.reshape(3, 3) @ v * scale)
        out.append((dp, _rand_rot(rng, tr.rot_spread), _rand_rot(rng, tr.rot_spread), *sticks))
    return out


__all__ = ["Found", "find_nominal", "seed_for", "solve_ik"]

"""Which of the quadruped's MJX geom pairs can ever touch: evidence for `quadruped.EXCLUDED_BODY_PAIRS`.

MJX (impl="jax") evaluates every geom pair its static pair list holds, on every substep (no
broadphase), and gives each a constraint row, so pairs that can never touch still cost. Three
analyses, all on MuJoCo C (fast), written as one JSON:

  kinematic  For every self-collision pair (both geoms on the robot) the distance depends only on
             the joints between them, so we minimise it over the joint-limit box widened by
             --overshoot degrees (soft limits can be exceeded): random samples + Powell refinement.
             Pairs whose minimum stays > 0 cannot touch, whatever the policy.
  rollouts   dm_control's quadruped walk and run (its own initial-state distribution), with
             dm_control's solver (100/50 iterations) and with ours (4/8), under several action
             processes (iid uniform, held, bang-bang, sinusoids, OU noise, constant corners, zero).
             After every physics substep a detector copy of the model (geom margins --margin/2,
             i.e. pairs reported within --margin) runs collision; we record per geom pair the
             minimum distance and the number of penetrating substeps, and the largest joint-limit
             violation (to check --overshoot).
  bench      MJX physics-only and full env step (render + composite), full vs pruned pair sets,
             batch --batch, in one process so the ratio is fair on a shared machine.

    python scripts/quadruped_contacts.py kinematic rollouts --episodes 400 --out docs/results/quadruped_contacts.json
    python scripts/quadruped_contacts.py bench --batch 64
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import itertools
import json
import time

import numpy as np

from mjx_infopower import outputs


def self_pairs(m):
  """MJX's geom pairs (collision_driver.geom_pairs) without the floor: [(g1, g2)]."""
  from mujoco.mjx._src import collision_driver  # pylint: disable=g-import-not-at-top
  floor = m.geom("floor").id
  return [(int(a), int(b)) for a, b, _ in collision_driver.geom_pairs(m) if floor not in (a, b)]


def _chain_joints(m, body):
  """Hinge joint ids on the path from `body` up to the root."""
  out = []
  while body > 0:
    out += [j for j in range(m.jnt_bodyid.size) if m.jnt_bodyid[j] == body and m.jnt_type[j] == 3]
    body = m.body_parentid[body]
  return out


def _coupled(m):
  """{ankle joint id: (pitch id, knee id)}: dm_control's coupling equality pitch + knee + ankle = 0."""
  out = {}
  for j in range(m.njnt):
    name = m.joint(j).name
    if name.startswith("ankle_"):
      leg = name[len("ankle_"):]
      out[j] = (m.joint("pitch_" + leg).id, m.joint("knee_" + leg).id)
  return out


def kinematic(m, overshoot_deg, samples: int, coupling_deg: float | None = None, seed: int = 0,
              pairs=None, restarts: int = 5):
  """{pair name: min distance over the widened joint box} for every self-collision pair.

  overshoot_deg: degrees beyond each hinge's range, one number or {"yaw": .., "pitch": ..,
  "knee": .., "ankle": ..} by joint kind.
  coupling_deg: if set, each leg also keeps |pitch + knee + ankle| <= coupling_deg (dm_control's
  soft coupling equality, widened by what rollouts show); None: the box only. pairs: geom id
  pairs to check (default: all of MJX's robot-robot pairs).
  """
  import mujoco  # pylint: disable=g-import-not-at-top
  from scipy import optimize  # pylint: disable=g-import-not-at-top
  rng = np.random.default_rng(seed)
  d = mujoco.MjData(m)
  base = m.qpos0.copy()
  base[3:7] = [1, 0, 0, 0]
  kinds = np.array([m.joint(j).name.split("_")[0] for j in range(m.njnt)])
  over = np.radians([overshoot_deg.get(k, 0.0) if isinstance(overshoot_deg, dict) else overshoot_deg
                     for k in kinds])
  coupled = _coupled(m)
  out = {}
  for g1, g2 in self_pairs(m) if pairs is None else pairs:
    joints = sorted(set(_chain_joints(m, m.geom_bodyid[g1]) + _chain_joints(m, m.geom_bodyid[g2])))
    adr = m.jnt_qposadr[joints]
    lo, hi = m.jnt_range[joints, 0] - over[joints], m.jnt_range[joints, 1] + over[joints]

    ankles = [i for i, j in enumerate(joints) if coupling_deg is not None and j in coupled]
    a_lo, a_hi = lo[ankles], hi[ankles]  # the ankle's own (widened) limits still hold
    if ankles:  # the ankle's coordinate becomes its coupling slack e = pitch + knee + ankle
      lo[ankles], hi[ankles] = -np.radians(coupling_deg), np.radians(coupling_deg)
    partners = {i: [joints.index(k) for k in coupled[joints[i]]] for i in ankles}

    def dist(q, adr=adr, lo=lo, hi=hi, g1=g1, g2=g2, partners=partners, a_lo=a_lo, a_hi=a_hi):
      q = np.clip(q, lo, hi)
      for i, (p, k) in partners.items():
        q[i] = q[i] - q[p] - q[k]
      if partners:  # outside the feasible set: as far as it gets (10 m)
        qa = q[list(partners)]
        if (qa < a_lo).any() or (qa > a_hi).any():
          return 10.0
      d.qpos[:] = base
      d.qpos[adr] = q
      mujoco.mj_kinematics(m, d)
      return mujoco.mj_geomDistance(m, d, g1, g2, 10.0, None)

    qs = rng.uniform(lo, hi, (samples, len(joints)))
    corners = np.array(list(itertools.product(*zip(lo, hi))))  # the box's vertices too
    qs = np.concatenate([qs, corners])
    ds = np.array([dist(q) for q in qs])
    best = ds.min()
    for i in np.argsort(ds)[:restarts]:
      res = optimize.minimize(dist, qs[i], method="Powell", bounds=list(zip(lo, hi)),
                              options={"xtol": 1e-4, "ftol": 1e-7})
      best = min(best, float(res.fun))
    out[f"{m.geom(g1).name}|{m.geom(g2).name}"] = float(best)
  return out


def _policies():
  """name -> (rng, A, T) -> actions [T, A] in [-1, 1]."""
  def held(rng, a, t):
    out, i = np.empty((t, a)), 0
    while i < t:
      k = rng.integers(2, 51)
      out[i:i + k] = rng.uniform(-1, 1, a)
      i += k
    return out

  def bang(rng, a, t):
    out = np.empty((t, a))
    for j in range(a):
      i = 0
      while i < t:
        k = rng.integers(1, 41)
        out[i:i + k, j] = rng.choice([-1.0, 1.0])
        i += k
    return out

  def sine(rng, a, t):
    f = rng.uniform(0.5, 5.0)  # Hz, one frequency (a gait), random phases and amplitudes
    time_s = np.arange(t)[:, None] * 0.02
    return np.clip(rng.uniform(0.5, 1.5, a) * np.sin(2 * np.pi * f * time_s + rng.uniform(0, 2 * np.pi, a)), -1, 1)

  def ou(rng, a, t):
    out, x = np.empty((t, a)), np.zeros(a)
    for i in range(t):
      x = 0.9 * x + 0.45 * rng.normal(size=a)
      out[i] = np.clip(x, -1, 1)
    return out

  return {
      "uniform": lambda rng, a, t: rng.uniform(-1, 1, (t, a)),
      "held": held, "bang": bang, "sine": sine, "ou": ou,
      "corner": lambda rng, a, t: np.broadcast_to(rng.choice([-1.0, 1.0], a), (t, a)),
      "zero": lambda rng, a, t: np.zeros((t, a)),
  }


@dataclasses.dataclass
class _Record:
  min_dist: dict
  penetrating_substeps: dict
  substeps: int = 0
  episodes: int = 0
  max_limit_violation_deg: float = 0.0
  limit_violation_deg: dict = dataclasses.field(default_factory=dict)  # per hinge joint
  max_coupling_violation_deg: float = 0.0  # max |pitch + knee + ankle| of any leg


def rollouts(episodes: int, margin: float, steps: int, seed: int = 0):
  """Per (task, solver): geom-pair min distance within `margin` and penetrating substep counts."""
  import mujoco  # pylint: disable=g-import-not-at-top
  from dm_control import suite  # pylint: disable=g-import-not-at-top
  policies = _policies()
  results = {}
  for k, (task, solver) in enumerate(itertools.product(("walk", "run"), ("dm_control", "ours"))):
    env = suite.load("quadruped", task, task_kwargs={"random": seed + k})
    physics = env.physics
    m, d = physics.model.ptr, physics.data.ptr
    if solver == "ours":
      m.opt.iterations, m.opt.ls_iterations = 4, 8
    det = copy.copy(m)  # same pair filters as MJX (parent-child, weld, contype); only margins differ
    det.geom_margin[:] = margin / 2
    dd = mujoco.MjData(det)
    spec = env.action_spec()
    lo_a, hi_a = spec.minimum, spec.maximum
    hinge = [j for j in range(m.njnt) if m.jnt_type[j] == 3]
    adr, rlo, rhi = m.jnt_qposadr[hinge], m.jnt_range[hinge, 0], m.jnt_range[hinge, 1]
    coupled = _coupled(m)
    c_adr = m.jnt_qposadr[np.array([[p, k, a] for a, (p, k) in coupled.items()])]
    n_sub = round(env.control_timestep() / m.opt.timestep)
    rec = _Record({}, {})
    rng = np.random.default_rng(seed + k)
    names = [m.geom(g).name for g in range(m.ngeom)]
    viol = np.full(len(hinge), -np.inf)
    t0 = time.time()
    for ep in range(episodes):
      env.reset()
      pol = list(policies)[ep % len(policies)]
      acts = policies[pol](rng, len(lo_a), steps)
      acts = lo_a + (acts + 1) / 2 * (hi_a - lo_a)
      for a in acts:
        d.ctrl[:] = a
        for _ in range(n_sub):
          mujoco.mj_step(m, d)
          dd.qpos[:] = d.qpos
          mujoco.mj_kinematics(det, dd)
          mujoco.mj_collision(det, dd)
          n = dd.ncon
          if n:
            geom, dist = dd.contact.geom[:n], dd.contact.dist[:n]
            for (g1, g2), x in zip(geom, dist):
              key = "|".join(sorted((names[g1], names[g2])))
              if x < rec.min_dist.get(key, np.inf):
                rec.min_dist[key] = float(x)
              if x < 0:
                rec.penetrating_substeps[key] = rec.penetrating_substeps.get(key, 0) + 1
          q = d.qpos[adr]
          viol = np.maximum(viol, np.maximum(rlo - q, q - rhi))
          rec.max_coupling_violation_deg = max(rec.max_coupling_violation_deg,
                                               float(np.degrees(np.abs(d.qpos[c_adr].sum(-1)).max())))
        rec.substeps += n_sub
      rec.episodes += 1
    rec.limit_violation_deg = {m.joint(j).name: float(np.degrees(v)) for j, v in zip(hinge, viol)}
    rec.max_limit_violation_deg = float(np.degrees(viol.max()))
    results[f"{task}/{solver}"] = dataclasses.asdict(rec)
    print(f"{task}/{solver}: {episodes} episodes in {time.time() - t0:.0f}s, "
          f"{len(rec.min_dist)} pairs within {margin} m, {len(rec.penetrating_substeps)} penetrating, "
          f"max joint-limit violation {rec.max_limit_violation_deg:.1f} deg, "
          f"max coupling violation {rec.max_coupling_violation_deg:.1f} deg", flush=True)
  return results


def _envs(image_size: int):
  """{contacts: PixelEnv} for quadruped-walk with natural distractors, full and pruned."""
  from mjx_infopower import envs  # pylint: disable=g-import-not-at-top
  from mjx_infopower.envs import pixel_env  # pylint: disable=g-import-not-at-top
  from mjx_infopower.envs import quadruped  # pylint: disable=g-import-not-at-top
  base = envs.make("quadruped-walk", image_size=image_size, distractor="natural")
  task = base._task  # pylint: disable=protected-access
  return {c: pixel_env.PixelEnv(quadruped.with_contacts(task, c), base.config) for c in ("full", "pruned")}


def parity(batch: int, steps: int, seed: int = 0, chaos_eps: float = 0.0):
  """Full vs pruned MJX from the same initial states and random actions (physics_step, repeat 2).

  Returns max |qpos_full - qpos_pruned| per agent step (over the batch), and, from the full run,
  the smallest distance any pruned geom pair reached at an agent-step boundary. chaos_eps > 0:
  instead of the pruned model, the full one again with the initial qpos moved by chaos_eps (a
  float32 rounding-sized change), i.e. how fast this system amplifies round-off by itself.
  """
  import jax  # pylint: disable=g-import-not-at-top
  import jax.numpy as jnp  # pylint: disable=g-import-not-at-top
  env = _envs(16)
  m = env["full"].mj_model
  hinge = np.array([j for j in range(m.njnt) if m.jnt_type[j] == 3])
  adr, rlo, rhi = m.jnt_qposadr[hinge], m.jnt_range[hinge, 0], m.jnt_range[hinge, 1]
  c_adr = m.jnt_qposadr[np.array([[p, k, a] for a, (p, k) in _coupled(m).items()])]
  keys = jax.random.split(jax.random.PRNGKey(seed), batch)
  actions = jax.random.uniform(jax.random.PRNGKey(seed + 1), (steps, batch, env["full"].action_size),
                               minval=-1, maxval=1)
  out = {}
  runs = {"full": (env["full"], 0.0), "pruned": (env["pruned"], 0.0)}
  if chaos_eps:  # the second run: the full model, initial qpos moved by chaos_eps
    runs["pruned"] = (env["full"], chaos_eps)
  for c, (e, eps) in runs.items():
    def run(keys, actions, e=e, eps=eps):
      s = jax.vmap(e.reset)(keys)
      s = s.replace(data=s.data.replace(qpos=s.data.qpos + eps))
      floor = s.data._impl.contact.geom[0].min(-1) == 0  # [ncon]: floor contacts (geom 0)
      def body(carry, a):
        s, dmin = carry
        s = jax.vmap(e.physics_step)(s, a)
        pen = s.data._impl.contact.dist < 0
        counts = jnp.stack([(pen & floor).sum(-1), (pen & ~floor).sum(-1)]).max(-1)  # [2]
        return (s, jnp.minimum(dmin, s.data._impl.contact.dist)), (s.data.qpos, counts)
      dmin = jnp.full_like(s.data._impl.contact.dist, jnp.inf)
      (s, dmin), (qpos, counts) = jax.lax.scan(body, (s, dmin), actions)
      return qpos, dmin, s.data._impl.contact.geom[0], counts.max(0)
    t0 = time.time()
    out[c] = jax.device_get(jax.jit(run)(keys, actions))  # qpos, min dist per contact, geoms
    print(f"parity {c}: {time.time() - t0:.0f}s", flush=True)
  diff = np.abs(out["full"][0] - out["pruned"][0]).max(axis=(1, 2))
  q = out["full"][0]  # [T, B, nq]
  viol = np.degrees(np.maximum(rlo - q[..., adr], q[..., adr] - rhi).max(axis=(0, 1)))
  coupling = float(np.degrees(np.abs(q[..., c_adr].sum(-1)).max()))
  m_full, m_pruned = env["full"].mj_model, env["pruned"].mj_model
  from mjx_infopower.envs import quadruped  # pylint: disable=g-import-not-at-top
  from mujoco.mjx._src import collision_driver  # pylint: disable=g-import-not-at-top
  pruned_pairs = {(a, b) for a, b, _ in collision_driver.geom_pairs(m_full)} - {
      (a, b) for a, b, _ in collision_driver.geom_pairs(m_pruned)}
  geom = out["full"][2]  # [ncon, 2], static
  is_pruned = np.array([tuple(g) in pruned_pairs for g in geom])
  dmin_pruned = float(out["full"][1][:, is_pruned].min())
  res = {"batch": batch, "steps": steps, "max_abs_qpos_diff": float(diff.max()),
         "max_abs_qpos_diff_by_step": diff.tolist(), "min_dist_pruned_pairs_full_run": dmin_pruned,
         "limit_violation_deg_full_run": {m.joint(j).name: float(v) for j, v in zip(hinge, viol)},
         "max_coupling_violation_deg_full_run": coupling,
         "max_penetrating_contacts_full_run": {"floor": int(out["full"][3][0]), "self": int(out["full"][3][1])},
         "pairs": {"full": quadruped.n_geom_pairs(m_full), "pruned": quadruped.n_geom_pairs(m_pruned)},
         "contacts": {"full": len(collision_driver.make_condim(m_full)),
                      "pruned": len(collision_driver.make_condim(m_pruned))}}
  print(json.dumps({k: v for k, v in res.items() if k != "max_abs_qpos_diff_by_step"}), flush=True)
  return res


def bench(batch: int, steps: int, repeats: int, image_size: int, modes=("physics", "env")):
  """Agent steps/s at `batch`, contacts full vs pruned, per mode ("physics": physics_step,
  "env": step = physics + render + composite). Both are compiled first, then timed alternately
  (`repeats` rounds, best of each), so load from other users hits both alike."""
  import jax  # pylint: disable=g-import-not-at-top
  from mjx_infopower.envs import quadruped  # pylint: disable=g-import-not-at-top
  rows = []
  for mode in modes:
    runs = {}
    for contacts, env in _envs(image_size).items():
      fn = env.physics_step if mode == "physics" else env.step
      run = jax.jit(lambda s, a, fn=fn: jax.lax.scan(lambda s, a: (jax.vmap(fn)(s, a), None), s, a)[0])
      keys = jax.random.split(jax.random.PRNGKey(0), batch)
      actions = jax.random.uniform(jax.random.PRNGKey(1), (steps, batch, env.action_size), minval=-1, maxval=1)
      s = jax.jit(jax.vmap(env.reset))(keys)
      t0 = time.perf_counter()
      jax.block_until_ready(run(s, actions))  # compile
      print(f"bench {mode}/{contacts}: compiled and ran once in {time.perf_counter() - t0:.0f}s",
            flush=True)
      runs[contacts] = (run, s, actions, quadruped.n_geom_pairs(env.mj_model))
    best = {c: np.inf for c in runs}
    for _ in range(repeats):
      for c, (run, s, actions, _) in runs.items():
        t0 = time.perf_counter()
        jax.block_until_ready(run(s, actions))
        best[c] = min(best[c], time.perf_counter() - t0)
    for c, (_, _, _, pairs) in runs.items():
      rows.append({"contacts": c, "mode": mode, "batch": batch, "steps": steps, "pairs": pairs,
                   "sps": batch * steps / best[c], "speedup_vs_full": best["full"] / best[c]})
      print(json.dumps(rows[-1]), flush=True)
  return rows


def main():
  p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
  p.add_argument("analyses", nargs="+", choices=["kinematic", "rollouts", "parity", "bench"])
  p.add_argument("--overshoot", type=str, default="15",
                 help="degrees beyond each joint limit: one number or yaw,pitch,knee,ankle")
  p.add_argument("--coupling", type=float, default=None,
                 help="kinematic: also keep |pitch + knee + ankle| <= this many degrees")
  p.add_argument("--samples", type=int, default=3000, help="random joint configurations per pair")
  p.add_argument("--episodes", type=int, default=100, help="per (task, solver)")
  p.add_argument("--steps", type=int, default=1000, help="control steps per episode")
  p.add_argument("--margin", type=float, default=0.05, help="report pairs closer than this (m)")
  p.add_argument("--batch", type=int, default=64)
  p.add_argument("--parity-steps", type=int, default=500, help="agent steps (action repeat 2)")
  p.add_argument("--chaos-eps", type=float, default=0.0,
                 help="parity: compare full with full started eps away instead of with pruned")
  p.add_argument("--bench-steps", type=int, default=10)
  p.add_argument("--repeats", type=int, default=2)
  p.add_argument("--image-size", type=int, default=64)
  p.add_argument("--modes", default="physics,env", help="bench: physics,env")
  p.add_argument("--out", default=None)
  outputs.add_overwrite_flag(p)
  args = p.parse_args()
  outputs.check_new(p, args, args.out)
  from mjx_infopower.envs import quadruped  # pylint: disable=g-import-not-at-top
  out = {"args": vars(args)}
  if "kinematic" in args.analyses:
    t0 = time.time()
    over = [float(x) for x in args.overshoot.split(",")]
    over = over[0] if len(over) == 1 else dict(zip(("yaw", "pitch", "knee", "ankle"), over))
    out["kinematic"] = kinematic(quadruped.make_mj_model(quadruped.WALK_SPEED, contacts="full"),
                                 over, args.samples, args.coupling)
    touch = sorted(k for k, v in out["kinematic"].items() if v <= 0)
    print(f"kinematic ({time.time() - t0:.0f}s): {len(touch)} of {len(out['kinematic'])} self pairs "
          f"can touch within limits +- {args.overshoot} deg:", touch, flush=True)
  if "rollouts" in args.analyses:
    out["rollouts"] = rollouts(args.episodes, args.margin, args.steps)
  if "parity" in args.analyses:
    out["parity"] = parity(args.batch, args.parity_steps, chaos_eps=args.chaos_eps)
  if "bench" in args.analyses:
    out["bench"] = bench(args.batch, args.bench_steps, args.repeats, args.image_size, args.modes.split(","))
  if args.out:
    with open(args.out, "w") as f:
      json.dump(out, f, indent=1, sort_keys=True)


if __name__ == "__main__":
  main()

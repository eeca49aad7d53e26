"""Behavioural similarity of latents and simulator states (paper section 4.2, appendix
"Behavioral Similarity metric details"): a shortest-path graph kernel between two complete graphs.

Definition (paper). Given n latents z^i and the n matching simulator states z^i_gt, build two
complete graphs on vertices labelled 0..n-1 (vertex i of both graphs is time step i), weight every
edge {u, v} by the Euclidean distance between its end points, rescale each graph's weights so that
the shortest edges agree, and compare the graphs with the shortest-path kernel

    k(G_z, G_gt) = 1/|E_z| sum_{e_i in E_z} sum_{e_j in E_gt} k^(e_i, e_j),
    k^(e_i, e_j) = k_v(u_i, u_j) k_e(w_i, w_j) k_v(v_i, v_j) + k_v(u_i, v_j) k_e(w_i, w_j) k_v(v_i, u_j),
    k_e(x, y) = max(0, c - |x - y|) / c                               (Brownian ridge kernel).

Decision on k_v. The paper calls k_v "a Dirac delta kernel" and then writes "k_e(x, y) = 1 - delta".
We take k_v(a, b) = delta(a, b) (1 iff the labels are equal), for three reasons: (1) it is what
"Dirac kernel" means and the standard shortest-path kernel (Borgwardt & Kriegel 2005) uses it on
labels; (2) the labels exist only to put corresponding vertices in correspondence ("corresponding
vertices in the two graphs are labelled similarly"), and with 1 - delta the sum would compare every
edge with every *unrelated* edge; (3) with 1 - delta the value grows like |E| (about n^2/2), so it
could not take the values 0.3-0.85 of Table 1. The paper's sentence "k is low when ... corresponding
vertices have the same edge length" contradicts Table 1 ("higher is better for Sim"); with
k_v = delta the metric is high exactly when corresponding edges have the same length, so we follow
Table 1: **higher is better, the value lies in [0, 1], and 1 means the two distance matrices agree
after rescaling.**

Closed form, O(n^2) instead of O(n^4). Store each unordered edge once, e = {u, v} with u < v.
Both graphs have the same vertex labels, so with k_v = delta the first product of k^(e_i, e_j) is 1
iff (u_j, v_j) = (u_i, v_i), and the second iff (u_j, v_j) = (v_i, u_i), which cannot happen with
u < v (whatever orientation an edge is stored in, exactly one of the two terms fires for the one
matching edge and neither for any other). So for every e_i exactly one e_j counts, the edge on the
same vertex pair, and

    k(G_z, G_gt) = 1/|E| sum_{u<v} k_e(w_z(u, v), w_gt(u, v)),     |E| = n (n - 1) / 2,

a mean over the n(n-1)/2 vertex pairs of the ridge kernel between the two rescaled distances.
We never build the |E| x |E| array; the cost is two n x n distance matrices.

Rescaling. Each graph is divided by its own shortest edge, so the shortest edge of both is 1 (the
paper: "scale the distances such that the shortest edge weight ... are equal in both graphs";
scaling both to 1 is the same up to one common factor, which c absorbs). The metric is therefore
invariant to global scaling of either set. Edges shorter than `rtol` times the longest edge
(duplicate points, e.g. two identical frames) are skipped when looking for the shortest edge, since
dividing by zero would make the metric undefined; a set of n identical points keeps weights 0.

Choice of c. The paper only says "c is a large number". A ridge width in units of the shortest edge
that is larger than every |w_z - w_gt| never clips, and then the kernel is linear in the error.
`c=None` (the default) takes the smallest such c, the largest rescaled edge weight of either graph
(the larger diameter), so the metric is parameter-free and

    sim = 1 - mean_{u<v} |w_z(u, v) - w_gt(u, v)| / max(max w_z, max w_gt)     in [0, 1].

A float `c` is a ridge width in units of the shortest edge (edge pairs differing by more than c
count 0). Absolute values depend on c, n and the state features, so they are comparable between
methods evaluated the same way, not with the paper's numbers (which give no c). For reference, on
200 points of a smooth 9-D trajectory, an unrelated random 230-D latent set scores about 0.53 and
the same latents in shuffled order (same distance distribution, no correspondence) about 0.75,
while a noiseless tanh-of-linear embedding scores about 0.87: report chance levels with results.

Caveat: the paper's scale is one edge. Dividing by the shortest edge lets a single near-duplicate
pair of points set the whole graph's scale, so one pair moving closer changes every rescaled
weight. On 64 points of a smooth 9-D trajectory (c=None): the set against itself scores 1.0; the
same set with one pair moved to 1e-3 of its distance 0.40; a constant latent set 0.36; random
230-D latents 0.37; a tanh-of-linear embedding 0.83 with its shuffled chance level 0.80. An agent
at rest for part of an eval episode (balance, stand) makes such pairs, so `sim` there is noisy;
compare methods on the same episodes and with the chance level. A growing coordinate the pixels
do not show (walker's root x under its tracking camera) likewise dominates the state graph:
latents equal to the state without it score 0.42 (`untracked_root_qpos`, evaluate.py's
`sim_state="qpos-local"`).
"""
from __future__ import annotations

import functools
from typing import Sequence

import jax
import jax.numpy as jnp

# Upper bound on the number of float32 elements of one chunk of point differences (16 MiB).
_CHUNK_ELEMENTS = 1 << 22


def distance_matrix(x: jax.Array) -> jax.Array:
    """Euclidean distances of n points x [n, D] -> [n, n].

    Computed from explicit differences, not from the Gram matrix (|a|^2 + |b|^2 - 2ab loses the
    shortest edges to cancellation in float32, and the shortest edge sets the scale). Rows are
    processed in chunks so that memory stays O(n^2 + chunk * n * D) rather than O(n^2 D).
    """
    assert x.ndim == 2, f"expected points [n, D], got shape {x.shape}"
    n, d = x.shape
    x = x - jnp.mean(x, axis=0)  # centring changes no distance and keeps magnitudes small

    def row(xi):
        diff = x - xi  # [n, D]
        return jnp.sqrt(jnp.sum(diff * diff, axis=-1))

    batch = int(max(1, min(n, _CHUNK_ELEMENTS // max(1, n * d))))
    dist = jax.lax.map(row, x, batch_size=batch)
    assert dist.shape == (n, n), (dist.shape, (n, n))
    return dist


def rescale_shortest(dist: jax.Array, rtol: float = 1e-6) -> jax.Array:
    """Divide a distance matrix [n, n] by its shortest edge (ignoring edges <= rtol * longest)."""
    n = dist.shape[0]
    off_diag = ~jnp.eye(n, dtype=bool)
    longest = jnp.max(jnp.where(off_diag, dist, 0.0))
    valid = off_diag & (dist > rtol * longest)
    shortest = jnp.min(jnp.where(valid, dist, jnp.inf))
    shortest = jnp.where(jnp.isfinite(shortest), shortest, 1.0)  # all points identical: keep 0s
    return dist / shortest


def similarity_from_distances(dist_z: jax.Array, dist_gt: jax.Array, c=None, rtol: float = 1e-6) -> jax.Array:
    """The closed-form shortest-path kernel on two distance matrices [n, n] (see module docstring)."""
    assert dist_z.shape == dist_gt.shape and dist_z.ndim == 2, (dist_z.shape, dist_gt.shape)
    n = dist_z.shape[0]
    w_z = rescale_shortest(dist_z, rtol)
    w_gt = rescale_shortest(dist_gt, rtol)
    upper = jnp.triu(jnp.ones((n, n), dtype=bool), k=1)  # each unordered edge once, u < v
    if c is None:
        c = jnp.maximum(jnp.max(jnp.where(upper, w_z, 0.0)), jnp.max(jnp.where(upper, w_gt, 0.0)))
        c = jnp.maximum(c, jnp.finfo(w_z.dtype).tiny)  # both sets degenerate: sim = 1
    k_e = jnp.maximum(0.0, c - jnp.abs(w_z - w_gt)) / c
    num_edges = n * (n - 1) // 2
    return jnp.sum(jnp.where(upper, k_e, 0.0)) / num_edges


def _checked_points(latents, states, c) -> tuple[jax.Array, jax.Array]:
    """float32 latents [n, Z] and states [n, S], or a ValueError naming what is wrong."""
    latents = jnp.asarray(latents)
    states = jnp.asarray(states)
    if latents.ndim != 2 or states.ndim != 2:
        raise ValueError(
            f"behavioural_similarity wants latents [n, Z] and states [n, S] (vmap for batches), "
            f"got latents {latents.shape} and states {states.shape}")
    if latents.shape[0] != states.shape[0]:
        raise ValueError(f"latents and states must have the same number of points n, got "
                         f"{latents.shape[0]} latents and {states.shape[0]} states")
    if latents.shape[0] < 2:
        raise ValueError(f"need at least 2 points for a graph with an edge, got n={latents.shape[0]}")
    if isinstance(c, (int, float)) and not c > 0:
        raise ValueError(f"ridge width c must be > 0 (or None for the diameter), got {c}")
    return latents.astype(jnp.float32), states.astype(jnp.float32)


def behavioural_similarity(latents: jax.Array, states: jax.Array, c=None, rtol: float = 1e-6) -> jax.Array:
    """Paper's behavioural similarity (sec. 4.2, appendix) of latents [n, Z] and states [n, S] -> [].

    Row i of both arrays belongs to the same time step. Higher is better, range [0, 1], 1 when
    the two sets have proportional pairwise distances. `c=None`: ridge width = the larger rescaled
    diameter (kernel never clips); a float c is a width in units of the shortest edge; c may be a
    traced scalar. Pure jnp: jit / vmap over leading batch axes with `jax.vmap`. Cost O(n^2 (Z+S)).
    """
    latents, states = _checked_points(latents, states, c)
    return _similarity_jit(latents, states, c, rtol)


def chance_similarity(latents: jax.Array, states: jax.Array, rng: jax.Array, c=None,
                      num_permutations: int = 4, rtol: float = 1e-6) -> jax.Array:
    """Chance level of `behavioural_similarity`: its mean over random re-orderings of the latents.

    Shuffling keeps the latent graph's distance distribution and breaks only the correspondence
    with the states, so `sim - chance` measures how much of `sim` comes from matching time steps.
    `num_permutations` is static. Cost: that many extra metric evaluations (the state graph's
    distances are shared).
    """
    latents, states = _checked_points(latents, states, c)
    return _chance_jit(latents, states, rng, c, int(num_permutations), rtol)


@functools.partial(jax.jit, static_argnums=(3,))
def _similarity_jit(latents, states, c, rtol):
    # One compiled program per shape also for eager callers (c=None is an empty pytree leaf).
    return similarity_from_distances(distance_matrix(latents), distance_matrix(states), c, rtol)


@functools.partial(jax.jit, static_argnums=(4, 5))
def _chance_jit(latents, states, rng, c, num_permutations, rtol):
    n = latents.shape[0]
    dist_z = distance_matrix(latents)
    dist_gt = distance_matrix(states)

    def one(key):
        perm = jax.random.permutation(key, n)
        return similarity_from_distances(dist_z[perm][:, perm], dist_gt, c, rtol)

    return jnp.mean(jax.vmap(one)(jax.random.split(rng, num_permutations)))


def state_features(qpos: jax.Array, qvel: jax.Array | None = None,
                   exclude_qpos: Sequence[int] = ()) -> jax.Array:
    """Ground-truth vertex positions from the simulator state: qpos [..., nq] (and qvel [..., nv]).

    The paper compares with "the positions of the joints", so qpos alone is the default; pass qvel
    to use the full state (qvel has other units and usually larger values, so it then dominates).
    `exclude_qpos` (static ints) drops coordinates the camera cannot see, e.g. the unbounded
    root x that a tracking camera never shows (`untracked_root_qpos` finds them: walker 1,
    cheetah and hopper 0, quadruped 0 and 1).
    """
    qpos = jnp.asarray(qpos, jnp.float32)
    if exclude_qpos:
        nq = qpos.shape[-1]
        bad = [i for i in exclude_qpos if not -nq <= int(i) < nq]
        if bad:
            raise ValueError(f"exclude_qpos indices {bad} out of range for qpos of size {nq}")
        drop = {int(i) % nq for i in exclude_qpos}
        keep = [i for i in range(nq) if i not in drop]
        qpos = qpos[..., jnp.asarray(keep, dtype=jnp.int32)]
    if qvel is None:
        return qpos
    qvel = jnp.asarray(qvel, jnp.float32)
    if qvel.shape[:-1] != qpos.shape[:-1]:
        raise ValueError(f"qpos {qpos.shape} and qvel {qvel.shape} disagree on leading (batch) axes")
    return jnp.concatenate([qpos, qvel], axis=-1)


def untracked_root_qpos(mj_model, camera: int) -> tuple[int, ...]:
    """qpos indices of the root's horizontal world position when `camera` moves with the agent.

    A camera that tracks the body (mode track / trackcom, or fixed to a moving body) keeps the
    agent in frame however far it walks, so the pixels do not show where it is along the floor
    (at most through the floor's checker pattern); that coordinate grows without bound in walk and
    run tasks and then dominates the state graph's distances. Returned: the slide joints of bodies
    attached to the world with a horizontal axis, and x, y of a free joint (walker: (1,), cheetah
    and hopper: (0,), quadruped: (0, 1)); () for a camera fixed in the world (cartpole,
    ball_in_cup, finger, reacher), which does show those positions. Host side, static.
    """
    fixed_in_world = int(mj_model.cam_mode[camera]) == 0 and int(mj_model.cam_bodyid[camera]) == 0
    if fixed_in_world:
        return ()
    out = []
    for j in range(mj_model.njnt):
        if int(mj_model.body_parentid[mj_model.jnt_bodyid[j]]) != 0:
            continue
        adr, kind = int(mj_model.jnt_qposadr[j]), int(mj_model.jnt_type[j])
        if kind == 0:                                                 # mjJNT_FREE: x, y, z, quat
            out += [adr, adr + 1]
        elif kind == 2 and abs(float(mj_model.jnt_axis[j][2])) < 1e-6:  # mjJNT_SLIDE, horizontal
            out.append(adr)
    return tuple(sorted(out))

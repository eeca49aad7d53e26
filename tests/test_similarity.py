"""Behavioural similarity metric: hand-worked values, invariances, vmap, O(n^4) reference."""
import itertools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from mjx_infopower.train import similarity


def brute_force(latents, states, c=None, seed=0):
    """The paper's definition literally: sum over all edge pairs of k^ with a Dirac k_v, O(n^4).

    Each unordered edge is stored once in a random orientation, to check that the two-term k^
    makes the orientation irrelevant.
    """
    rng = np.random.default_rng(seed)
    latents, states = np.asarray(latents, np.float64), np.asarray(states, np.float64)
    n = len(latents)

    def graph(x):
        edges = []
        for u, v in itertools.combinations(range(n), 2):
            if rng.random() < 0.5:
                u, v = v, u
            edges.append((u, v, np.linalg.norm(x[u] - x[v])))
        w = np.array([e[2] for e in edges])
        shortest = w[w > 1e-6 * w.max()].min()
        return [(u, v, d / shortest) for u, v, d in edges]

    gz, gg = graph(latents), graph(states)
    if c is None:
        c = max(max(e[2] for e in gz), max(e[2] for e in gg))
    k_v = lambda a, b: float(a == b)  # noqa: E731  Dirac kernel on vertex labels
    k_e = lambda x, y: max(0.0, c - abs(x - y)) / c  # noqa: E731  Brownian ridge
    total = 0.0
    for ui, vi, wi in gz:
        for uj, vj, wj in gg:
            total += k_v(ui, uj) * k_e(wi, wj) * k_v(vi, vj) + k_v(ui, vj) * k_e(wi, wj) * k_v(vi, uj)
    return total / len(gz)


def test_hand_worked_line():
    # latents 0, 1, 2 and states 0, 1, 3 on a line. Edges (0,1), (0,2), (1,2):
    # w_z = [1, 2, 1] (shortest 1), w_gt = [1, 3, 2] (shortest 1), |w_z - w_gt| = [0, 1, 1].
    # c=None -> c = max(2, 3) = 3: k_e = [1, 2/3, 2/3], mean = 7/9.
    # c=1.5: k_e = [1, 1/3, 1/3], mean = 5/9.   c=0.5: k_e = [1, 0, 0], mean = 1/3.
    z = jnp.array([[0.0], [1.0], [2.0]])
    s = jnp.array([[0.0], [1.0], [3.0]])
    np.testing.assert_allclose(similarity.behavioural_similarity(z, s), 7 / 9, rtol=1e-6)
    np.testing.assert_allclose(similarity.behavioural_similarity(z, s, c=1.5), 5 / 9, rtol=1e-6)
    np.testing.assert_allclose(similarity.behavioural_similarity(z, s, c=0.5), 1 / 3, rtol=1e-6)
    # Scaling the states by 10 changes nothing (shortest edges are rescaled to 1).
    np.testing.assert_allclose(similarity.behavioural_similarity(z, 10 * s), 7 / 9, rtol=1e-6)


def test_identical_scaled_and_permuted():
    rng = np.random.default_rng(1)
    states = rng.normal(size=(12, 5)).astype(np.float32)
    assert float(similarity.behavioural_similarity(states, states)) == pytest.approx(1.0, abs=1e-6)
    # A rotated, scaled and shifted copy in more dimensions is the same configuration.
    q, _ = np.linalg.qr(rng.normal(size=(8, 8)))
    latents = 3.7 * np.concatenate([states, np.zeros((12, 3), np.float32)], 1) @ q.astype(np.float32) + 5.0
    assert float(similarity.behavioural_similarity(latents, states)) == pytest.approx(1.0, abs=1e-5)
    # Same points in a shuffled order: same distance distribution, broken correspondence.
    shuffled = states[rng.permutation(12)]
    sim_shuffled = float(similarity.behavioural_similarity(shuffled, states))
    assert sim_shuffled < 0.95, sim_shuffled
    # Small noise costs less than unrelated random latents.
    noisy = latents + 0.05 * rng.normal(size=latents.shape).astype(np.float32)
    random = rng.normal(size=latents.shape).astype(np.float32)
    sim_noisy = float(similarity.behavioural_similarity(noisy, states))
    sim_random = float(similarity.behavioural_similarity(random, states))
    assert 1.0 > sim_noisy > sim_random, (sim_noisy, sim_random)
    assert 0.0 <= sim_random <= 1.0


def test_global_scaling_invariance_both_sets():
    rng = np.random.default_rng(2)
    z = rng.normal(size=(10, 6)).astype(np.float32)
    s = rng.normal(size=(10, 3)).astype(np.float32)
    base = float(similarity.behavioural_similarity(z, s))
    for az, as_ in [(1e-3, 1.0), (1.0, 250.0), (40.0, 0.02)]:
        got = float(similarity.behavioural_similarity(az * z, as_ * s))
        assert got == pytest.approx(base, rel=1e-5), (az, as_, got, base)


@pytest.mark.parametrize("c", [None, 0.7, 3.0])
def test_closed_form_equals_brute_force(c):
    rng = np.random.default_rng(3 if c is None else int(c * 10))
    for trial in range(3):
        n = int(rng.integers(3, 8))
        z = rng.normal(size=(n, int(rng.integers(1, 6)))).astype(np.float32)
        s = rng.normal(size=(n, int(rng.integers(1, 4)))).astype(np.float32)
        want = brute_force(z, s, c=c, seed=trial)
        got = float(similarity.behavioural_similarity(z, s, c=c))
        assert got == pytest.approx(want, rel=1e-5, abs=1e-6), (n, c, got, want)


def test_jit_and_vmap_over_batch_and_traced_c():
    rng = np.random.default_rng(4)
    zs = rng.normal(size=(3, 9, 4)).astype(np.float32)
    ss = rng.normal(size=(3, 9, 2)).astype(np.float32)
    batched = jax.jit(jax.vmap(similarity.behavioural_similarity))(zs, ss)
    assert batched.shape == (3,)
    looped = [float(similarity.behavioural_similarity(z, s)) for z, s in zip(zs, ss)]
    np.testing.assert_allclose(np.asarray(batched), looped, rtol=1e-6)
    # c as a traced, vmapped hyperparameter.
    cs = jnp.array([0.5, 1.0, 2.0])
    per_c = jax.vmap(lambda c: similarity.behavioural_similarity(zs[0], ss[0], c=c))(cs)
    np.testing.assert_allclose(np.asarray(per_c), [brute_force(zs[0], ss[0], c=float(c)) for c in cs], rtol=1e-5)


def test_duplicates_and_degenerate_sets():
    s = np.array([[0.0, 0.0], [0.0, 0.0], [1.0, 0.0], [0.0, 2.0]], np.float32)  # rows 0, 1 coincide
    z = s * 2.0
    got = float(similarity.behavioural_similarity(z, s))
    assert got == pytest.approx(1.0, abs=1e-6)
    assert np.isfinite(float(similarity.behavioural_similarity(np.ones((4, 3)), s)))
    assert float(similarity.behavioural_similarity(np.ones((4, 3)), np.zeros((4, 2)))) == pytest.approx(1.0)


def test_distance_matrix_is_accurate_for_close_points_far_from_origin():
    # The Gram-matrix formula loses these to float32 cancellation; explicit differences do not.
    rng = np.random.default_rng(5)
    x = 100.0 + 1e-2 * rng.normal(size=(6, 16))
    want = np.linalg.norm(x[:, None] - x[None], axis=-1)
    got = np.asarray(similarity.distance_matrix(jnp.asarray(x, jnp.float32)))
    np.testing.assert_allclose(got, want, rtol=2e-3, atol=1e-6)


def test_bad_input_errors():
    with pytest.raises(ValueError, match="same number of points"):
        similarity.behavioural_similarity(np.zeros((5, 2)), np.zeros((4, 2)))
    with pytest.raises(ValueError, match=r"latents \[n, Z\]"):
        similarity.behavioural_similarity(np.zeros((2, 5, 2)), np.zeros((2, 5, 2)))
    with pytest.raises(ValueError, match="at least 2 points"):
        similarity.behavioural_similarity(np.zeros((1, 2)), np.zeros((1, 2)))
    with pytest.raises(ValueError, match="c must be > 0"):
        similarity.behavioural_similarity(np.zeros((3, 2)), np.zeros((3, 2)), c=0.0)


def test_state_features():
    qpos = jnp.arange(2 * 5, dtype=jnp.float32).reshape(2, 5)
    qvel = -jnp.ones((2, 4))
    np.testing.assert_array_equal(similarity.state_features(qpos), qpos)
    feats = similarity.state_features(qpos, qvel, exclude_qpos=(0,))
    assert feats.shape == (2, 4 + 4), feats.shape
    np.testing.assert_array_equal(feats[:, :4], qpos[:, 1:])
    np.testing.assert_array_equal(feats[:, 4:], qvel)
    with pytest.raises(ValueError, match="out of range"):
        similarity.state_features(qpos, exclude_qpos=(7,))
    with pytest.raises(ValueError, match="leading"):
        similarity.state_features(qpos, jnp.zeros((3, 4)))


def test_untracked_root_qpos_and_the_qpos_local_states():
    """Where the camera tracks the agent, the root's horizontal position is dropped from the
    similarity states (`--sim-state qpos-local`); a camera fixed in the world keeps everything.
    Indices from dm_control's joint order: walker rootz, rootx, rooty; cheetah / hopper rootx,
    rootz, rooty; quadruped's free joint x, y, z, quaternion; cartpole's slider is seen by a
    fixed camera, as are ball_in_cup's cup_x / ball_x."""
    from mjx_infopower.envs import tasks
    from mjx_infopower.train import config, evaluate
    expected = {"walker-walk": (1,), "cheetah-run": (0,), "hopper-hop": (0,),
                "quadruped-walk": (0, 1), "cartpole-swingup": (), "ball_in_cup-catch": ()}
    for name, want in expected.items():
        phys = tasks.build(tasks.get_spec(name))
        assert similarity.untracked_root_qpos(phys.mj_model, phys.spec.camera) == want, name
    walker = tasks.build(tasks.get_spec("walker-walk"))
    env = type("Env", (), {"mj_model": walker.mj_model, "camera": walker.spec.camera})()
    qpos = jax.random.normal(jax.random.key(0), (6, walker.mj_model.nq))
    qvel = jax.random.normal(jax.random.key(1), (6, walker.mj_model.nv))
    local = evaluate.sim_states(config.load("debug", sim_state="qpos-local"), env, qpos, qvel)
    np.testing.assert_array_equal(local, np.delete(np.asarray(qpos), 1, axis=1))
    np.testing.assert_array_equal(
        evaluate.sim_states(config.load("debug"), env, qpos, qvel), qpos)
    both = evaluate.sim_states(config.load("debug", sim_state="qpos+qvel"), env, qpos, qvel)
    np.testing.assert_array_equal(both, np.concatenate([qpos, qvel], axis=1))
    with pytest.raises(ValueError, match="qpos-local"):
        config.load("debug", sim_state="qpos-global").check()


def test_chance_similarity_is_the_shuffled_mean():
    rng = np.random.default_rng(6)
    s = rng.normal(size=(10, 3)).astype(np.float32)
    z = np.concatenate([2 * s, np.zeros((10, 2), np.float32)], 1)
    key = jax.random.PRNGKey(0)
    chance = float(similarity.chance_similarity(z, s, key, num_permutations=3))
    perms = [np.asarray(jax.random.permutation(k, 10)) for k in jax.random.split(key, 3)]
    want = np.mean([float(similarity.behavioural_similarity(z[p], s)) for p in perms])
    assert chance == pytest.approx(want, rel=1e-5)
    assert chance < 0.95 < float(similarity.behavioural_similarity(z, s))
    with pytest.raises(ValueError, match="same number of points"):
        similarity.chance_similarity(z[:9], s, key)

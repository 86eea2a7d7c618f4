"""The closed-form two-contact support solver (``ihm_jax.hand._two_contact``) against
Clarabel on random grasps, an independent numpy check of the balance, the cones and the
axis moment, finite differences for its gradient, and the SOCP fallback for the
instances it leaves undecided."""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.hand._two_contact import two_contact
from ihm_jax.hand.support import SupportProblem, solve_support, support_socp
from ihm_jax.opt import SOCPStatus

from .socp_reference import clarabel_socp

TOL = 1e-11


def _frames(rng, n):
    """Contact points on a sphere of radius 5 cm and frames [t₁ t₂ n], n inward."""
    p = rng.standard_normal((n, 3))
    p /= np.linalg.norm(p, axis=1, keepdims=True)
    nrm = -p
    a = rng.standard_normal((n, 3))
    t1 = a - np.sum(a * nrm, axis=1, keepdims=True) * nrm
    t1 /= np.linalg.norm(t1, axis=1, keepdims=True)
    return 0.05 * p, np.stack([t1, np.cross(nrm, t1), nrm], axis=-1)


def random_pairs(B: int, seed: int = 0):
    """Two-contact grasps: (problem, kind, planted local forces). Kinds: 0 planted inside
    the cones, 1 planted on a cone's surface, 2 zero force at one contact (the apex),
    3 a random wrench (a moment about the contact line: infeasible), 4 a planted force
    far outside its cone (feasible or not: the squeeze may bring it back)."""
    rng = np.random.default_rng(seed)
    p, Q = _frames(rng, 2 * B)
    p, Q = p.reshape(B, 2, 3), Q.reshape(B, 2, 3, 3)
    mu = np.exp(rng.uniform(np.log(0.05), np.log(2.0), (B, 2)))
    kind = rng.integers(0, 5, B)
    ratio = rng.uniform(0.0, 0.95, (B, 2))
    ratio[kind == 1, 0] = 1.0
    ratio[kind == 4, 0] = rng.uniform(1.5, 4.0, int(np.sum(kind == 4)))
    fz = rng.uniform(0.2, 5.0, (B, 2))
    fz[kind == 2, 1] = 0.0
    ang = rng.uniform(0.0, 2 * np.pi, (B, 2))
    ft = ratio * mu * fz
    f = np.stack([ft * np.cos(ang), ft * np.sin(ang), fz], axis=-1)
    F = np.einsum("bmij,bmj->bmi", Q, f)
    w = np.concatenate([-F.sum(1), -np.cross(p, F).sum(1)], axis=1)
    w[kind == 3] = rng.standard_normal((int(np.sum(kind == 3)), 6))
    pr = SupportProblem(p, Q, mu, w, np.zeros((B, 2, 3)))
    return pr, kind, f


_closed = jax.jit(jax.vmap(lambda p, Q, mu, w: two_contact(p, Q, mu, w, TOL)))


def _axis_moment(pr):
    d = pr.p[:, 0] - pr.p[:, 1]
    m = -pr.wrench[:, 3:] + np.cross(pr.p[:, 1], pr.wrench[:, :3])
    return np.abs(np.sum(d * m, axis=1)) / np.linalg.norm(d, axis=1)


def _check_solved(pr, f):
    """Balance and cones recomputed in numpy: (max wrench residual, min cone margin)."""
    F = np.einsum("bmij,bmj->bmi", pr.Q, f)
    res = np.concatenate(
        [F.sum(1) + pr.wrench[:, :3], np.cross(pr.p, F).sum(1) + pr.wrench[:, 3:]], 1
    )
    margin = pr.mu * f[..., 2] - np.hypot(f[..., 0], f[..., 1])
    return np.abs(res).max(), margin.min()


def test_closed_form_matches_clarabel_on_random_pairs():
    B = 2000
    pr, kind, f_star = random_pairs(B)
    out = _closed(*(jnp.asarray(a) for a in pr[:4]))
    solved, infeasible = np.asarray(out.solved), np.asarray(out.infeasible)
    f = np.asarray(out.f_local)
    assert not (solved & infeasible).any()
    undecided = ~solved & ~infeasible
    assert undecided.mean() <= 0.01, undecided.sum()
    # Every planted grasp is feasible: never called infeasible; solved (or, rarely,
    # left to the SOCP), and no worse than the planted forces.
    planted = kind <= 2
    assert not infeasible[planted].any(), np.flatnonzero(planted & infeasible)[:10]
    assert solved[planted].mean() >= 0.99
    fmax = np.linalg.norm(f, axis=-1).max(-1)
    assert (fmax[planted] <= np.linalg.norm(f_star, axis=-1).max(-1)[planted] + 1e-12).all()
    res, margin = _check_solved(SupportProblem(*(np.asarray(a)[solved] for a in pr)), f[solved])
    assert res <= 1e-10 and margin >= -1e-10, (res, margin)
    # A random wrench has a moment about the contact line: infeasible, by numpy.
    assert infeasible[kind == 3].all()
    assert (_axis_moment(pr)[kind == 3] > 1e-6).all()
    assert (kind[solved | infeasible] == 4).sum() > 100  # the far-outside kind splits
    assert solved[kind == 4].any() and infeasible[kind == 4].any()
    data = jax.vmap(lambda x: support_socp(x, "load"))(
        SupportProblem(*(jnp.asarray(a) for a in pr))
    )
    data = {k: np.asarray(v) for k, v in data.items()}
    n_inf = 0
    for i in range(B):
        if undecided[i]:
            continue
        status, obj = clarabel_socp(
            data["c"][i],
            data["A_eq"][i],
            data["b_eq"][i],
            data["G"][i],
            data["h"][i],
            0,
            (3, 3, 4, 4),
        )
        if solved[i]:
            assert status == "Solved", (i, status)
            assert abs(fmax[i] - obj) <= 1e-7 * (1 + abs(obj)), (i, fmax[i], obj)
        elif status != "Solved":  # Clarabel may also stop short of a certificate
            n_inf += status in ("PrimalInfeasible", "AlmostPrimalInfeasible")
        else:
            pytest.fail(f"grasp {i}: closed form infeasible, Clarabel solved ({obj})")
    assert n_inf >= 0.9 * infeasible.sum()


def test_borderline_and_invalid_cases_are_left_undecided():
    pr, _, _ = random_pairs(8, seed=3)
    p, Q, mu, w = (np.array(a) for a in pr[:4])
    p[1, 1] = p[1, 0]  # coincident contacts
    w[2, 0] = np.nan  # non-finite data
    # Frictionless, normal forces only: feasible at one squeeze alone (a tangent line).
    mu[3] = 0.0
    F = np.stack([Q[3, 0][:, 2], Q[3, 1][:, 2]])
    w[3] = np.concatenate([-F.sum(0), -np.cross(p[3], F).sum(0)])
    out = _closed(jnp.asarray(p), jnp.asarray(Q), jnp.asarray(mu), jnp.asarray(w))
    solved, infeasible = np.asarray(out.solved), np.asarray(out.infeasible)
    for i in (1, 2):
        assert not solved[i] and not infeasible[i], i
    assert not infeasible[3]  # never called infeasible
    assert np.isfinite(np.asarray(out.f_local)).all()


def test_gradient_matches_finite_differences():
    """d F^max / d(θ, μ) along wrenches that stay balanced, w(θ) = −Σ A_i (f*_i + θ δ_i)
    (any other change of w adds a moment about the contact line: infeasible)."""
    pr, kind, f_star = random_pairs(200, seed=7)
    args = [jnp.asarray(a) for a in pr[:4]]
    out = _closed(*args)
    rng = np.random.default_rng(1)
    picked = np.flatnonzero(np.asarray(out.solved) & (kind <= 1))[:16]
    assert len(picked) == 16
    fs = jnp.asarray(f_star)

    def fmax(theta, mu, i, delta):
        F = jnp.einsum("mij,mj->mi", args[1][i], fs[i] + theta * delta)
        w = -jnp.concatenate([F.sum(0), jnp.cross(args[0][i], F).sum(0)])
        r = two_contact(args[0][i], args[1][i], mu, w, TOL)
        return jnp.max(jnp.linalg.norm(r.f_local, axis=-1))

    grad = jax.jit(jax.grad(fmax, argnums=(0, 1)))
    fmax = jax.jit(fmax)
    h = 1e-6
    for i in picked:
        delta = jnp.asarray(rng.standard_normal((2, 3)) * 0.1)
        mu = args[2][i]
        g_t, g_mu = grad(0.0, mu, i, delta)
        fd_t = (fmax(h, mu, i, delta) - fmax(-h, mu, i, delta)) / (2 * h)
        fd_mu = [
            (fmax(0.0, mu + h * e, i, delta) - fmax(0.0, mu - h * e, i, delta)) / (2 * h)
            for e in jnp.eye(2)
        ]
        np.testing.assert_allclose(float(g_t), float(fd_t), rtol=1e-5, atol=1e-7)
        np.testing.assert_allclose(np.asarray(g_mu), np.asarray(fd_mu), rtol=1e-5, atol=1e-7)
    # Both kinds of optimum are covered: a cone active (F^max depends on μ) or not.
    actives = [
        bool(np.any(np.abs(np.asarray(grad(0.0, args[2][i], i, jnp.zeros((2, 3)))[1])) > 0))
        for i in picked
    ]
    assert any(actives) and not all(actives), actives


def test_solve_support_falls_back_to_the_socp_only_where_undecided():
    pr, _, _ = random_pairs(16, seed=11)
    p, Q, mu, w = (np.array(a) for a in pr[:4])
    p[5, 1] = p[5, 0]  # coincident contacts: undecided
    w[9, 3] = np.inf  # non-finite: undecided, INVALID_INPUT from the SOCP
    bad = SupportProblem(p, Q, mu, w, np.asarray(pr.plane_normal))
    run = jax.jit(lambda x: solve_support(x))
    auto = run(SupportProblem(*(jnp.asarray(a) for a in bad)))
    clean = _closed(jnp.asarray(p), jnp.asarray(Q), jnp.asarray(mu), jnp.asarray(w))
    decided = np.asarray(clean.solved | clean.infeasible)
    assert not decided[5] and not decided[9] and decided.sum() >= 12
    assert (np.asarray(auto.iterations)[decided] == 0).all()
    # The closed form, in another program: XLA may round it differently (4e-16 apart with
    # its legacy CPU emitters); the SOCP's forces differ from it by 1e-13 to 4e-11 here.
    np.testing.assert_allclose(
        np.asarray(auto.f_local)[decided], np.asarray(clean.f_local)[decided], rtol=0, atol=1e-14
    )
    st = np.asarray(auto.socp_status)
    assert st[9] == SOCPStatus.INVALID_INPUT
    # Both forces at one point leave a moment about it, −τ + p × f ≠ 0: the SOCP's
    # certificate (its equality rows are inconsistent).
    assert np.abs(-w[5, 3:] + np.cross(p[5, 0], w[5, :3])).max() > 1e-3
    assert st[5] == SOCPStatus.PRIMAL_INFEASIBLE
    assert (st[np.asarray(clean.solved)] == SOCPStatus.SOLVED).all()
    assert (st[np.asarray(clean.infeasible)] == SOCPStatus.PRIMAL_INFEASIBLE).all()
    # The eager call (host-side decision) gives the same statuses and forces.
    eager = solve_support(SupportProblem(*(jnp.asarray(a) for a in bad)))
    np.testing.assert_array_equal(np.asarray(eager.socp_status), st)
    np.testing.assert_allclose(
        np.asarray(eager.f_local)[decided], np.asarray(auto.f_local)[decided], rtol=0, atol=1e-13
    )

"""solve_socp against Clarabel (direct and through cvxpy) on random grasps and on the
outcome classes trusted solvers test.

Compilation dominates the runtime, so the big grasp batch (5,000 feasible + 1,200
infeasible, 4 contact slots) is one jitted call that the cap and poison tests reuse.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from ihm_jax.opt import SOCPInputError, SOCPStatus, solve_lp, solve_socp, validate_socp
from ihm_jax.opt.problems import random_feasible_lp, random_grasp_socp

from .lp_reference import highs
from .socp_reference import clarabel_socp, cone_violation, cvxpy_grasp, kkt_residuals

N_FEAS = 5000
KEYS = ("c", "A_eq", "b_eq", "G", "h")


def _concat(*gs):
    return {k: np.concatenate([getattr(g, k) for g in gs]) for k in KEYS}


@pytest.fixture(scope="module")
def grasps():
    feas = random_grasp_socp(N_FEAS, seed=101)
    infeas = [
        random_grasp_socp(400, seed=200 + i, kind=k)
        for i, k in enumerate(("tangential", "frictionless", "pull"))
    ]
    data = _concat(feas, *infeas)
    sol = solve_socp(**data, q=feas.q)
    return feas, infeas, data, sol


def _np(sol):
    return {f: np.asarray(getattr(sol, f)) for f in sol._fields}


def test_feasible_grasps_all_solved_with_certified_kkt(grasps):
    feas, _, data, sol = grasps
    s = _np(sol)
    st = s["status"][:N_FEAS]
    assert (st == SOCPStatus.SOLVED).all(), np.bincount(st, minlength=6)
    worst = np.zeros(3)
    for i in range(N_FEAS):
        r = kkt_residuals(s["x"][i], s["y"][i], s["z"][i], *(data[k][i] for k in KEYS), 0, feas.q)
        worst = np.maximum(worst, r)
    assert worst.max() <= 1e-8, worst
    assert s["primal_residual"][:N_FEAS].max() <= 1e-8
    assert s["dual_residual"][:N_FEAS].max() <= 1e-8


def test_feasible_grasps_match_clarabel(grasps):
    """Clarabel's own API on all 5,000; cvxpy+Clarabel, modelled from the contact data
    alone, on the first 100 (cvxpy's modelling takes ~10–30 ms a problem)."""
    feas, _, data, sol = grasps
    obj = np.asarray(sol.objective)[:N_FEAS]
    ref = np.empty(N_FEAS)
    for i in range(N_FEAS):
        status, ref[i] = clarabel_socp(*(data[k][i] for k in KEYS), 0, feas.q)
        assert status == "Solved", (i, status)
    rel = np.abs(obj - ref) / (1 + np.abs(ref))
    assert rel.max() <= 1e-6, rel.max()
    for i in range(100):
        k = feas.contacts[i]
        status, val = cvxpy_grasp(feas.A_eq[i][:, : 3 * k], -feas.b_eq[i], feas.mu[i, :k])
        assert status == "optimal"
        assert abs(obj[i] - val) <= 1e-6 * (1 + abs(val)), (i, obj[i], val)


def test_single_contact_optimum_is_the_planted_force(grasps):
    """With one contact the balancing force is unique: the optimum is ‖f*‖ (no solver)."""
    feas, _, _, sol = grasps
    one = np.flatnonzero(feas.contacts == 1)
    assert len(one) > 500
    planted = np.linalg.norm(feas.f_star[one, 0], axis=1)
    obj = np.asarray(sol.objective)[one]
    assert np.abs(obj - planted).max() <= 1e-7 * (1 + planted.max())


def test_wrench_balance_on_solved(grasps):
    _, _, data, sol = grasps
    x = np.asarray(sol.x)
    ok = np.asarray(sol.status) == SOCPStatus.SOLVED
    resid = np.einsum("bmn,bn->bm", data["A_eq"], x) - data["b_eq"]
    assert np.abs(resid[ok]).max() <= 1e-9
    # Every contact force inside its friction cone, to the solver's tolerance, which is
    # relative: the margin against the force's size (a few newtons here).
    mu = np.concatenate([grasps[0].mu, *(g.mu for g in grasps[1])])
    f = x[:, :-1].reshape(len(x), -1, 3)
    margin = mu * f[..., 2] - np.linalg.norm(f[..., :2], axis=-1)
    size = 1.0 + np.linalg.norm(f, axis=-1)
    assert (margin / size)[ok].min() >= -1e-8


def test_infeasible_grasps_flagged_never_solved(grasps):
    feas, _, data, sol = grasps
    st = np.asarray(sol.status)[N_FEAS:]
    assert len(st) >= 1000
    assert not (st == SOCPStatus.SOLVED).any(), np.bincount(st, minlength=6)
    assert np.isin(st, [SOCPStatus.PRIMAL_INFEASIBLE, SOCPStatus.NUMERICAL_ERROR]).all()
    certified = st == SOCPStatus.PRIMAL_INFEASIBLE
    assert certified.mean() >= 0.95, np.bincount(st, minlength=6)
    # Farkas certificates: Aᵀy + Gᵀz = 0, z ∈ K, bᵀy + hᵀz = −1.
    y, z = np.asarray(sol.y)[N_FEAS:], np.asarray(sol.z)[N_FEAS:]
    A, G = data["A_eq"][N_FEAS:], data["G"][N_FEAS:]
    r = np.einsum("bpn,bp->bn", A, y) + np.einsum("bmn,bm->bn", G, z)
    scale = 1 + np.abs(y).max(axis=1) + np.abs(z).max(axis=1)
    assert (np.abs(r).max(axis=1) / scale)[certified].max() <= 1e-7
    val = np.einsum("bp,bp->b", data["b_eq"][N_FEAS:], y)
    np.testing.assert_allclose(val[certified], -1.0, atol=1e-9)
    for i in np.flatnonzero(certified)[::40]:
        assert cone_violation(z[i], 0, feas.q) <= 1e-9 * scale[i]
    # Clarabel agrees they are infeasible.
    for i in range(0, len(st), 30):
        j = N_FEAS + i
        status, _ = clarabel_socp(*(data[k][j] for k in KEYS), 0, feas.q)
        assert status == "PrimalInfeasible", (i, status)
    assert np.isinf(np.asarray(sol.objective)[N_FEAS:][certified]).all()


@pytest.mark.parametrize("cap", [1, 2, 4])
def test_iteration_cap(grasps, cap):
    feas, _, data, sol = grasps
    capped = solve_socp(**data, q=feas.q, max_iter=cap)  # the cap is traced: no recompile
    need = np.asarray(sol.iterations) > cap
    assert need.sum() > 1000
    st = np.asarray(capped.status)
    assert (st[need] == SOCPStatus.MAX_ITERATIONS).all()
    assert (np.asarray(capped.iterations)[need] == cap).all()
    assert np.isfinite(np.asarray(capped.x)).all()


def test_poisoned_batch_isolated_and_bit_identical(grasps):
    feas, _, data, clean = grasps
    bad = np.arange(7, len(data["c"]), 617)[:10]
    poisoned = {k: v.copy() for k, v in data.items()}
    for j, i in enumerate(bad):
        key = KEYS[j % 5]
        poisoned[key][i].flat[j % poisoned[key][i].size] = [np.nan, np.inf, -np.inf][j % 3]
    sol = solve_socp(**poisoned, q=feas.q)
    st = np.asarray(sol.status)
    assert set(np.flatnonzero(st == SOCPStatus.INVALID_INPUT)) == set(bad)
    good = np.setdiff1d(np.arange(len(st)), bad)
    for f in ("x", "s", "y", "z", "objective", "status", "iterations"):
        np.testing.assert_array_equal(
            np.asarray(getattr(sol, f))[good], np.asarray(getattr(clean, f))[good]
        )
    assert np.isnan(np.asarray(sol.objective)[bad]).all()


def test_vmap_equals_loop(grasps):
    """Statuses and objectives agree; x too where the optimum is unique (one contact).

    With several contacts only the largest force norm is minimised, so the optimal set
    is a face and rounding differences between the batched and unbatched programs may
    stop the iterates at different points of it.
    """
    feas, _, data, sol = grasps
    one_contact = [int(i) for i in np.flatnonzero(feas.contacts == 1)[:2]]
    for i in (0, 1, 2, *one_contact, N_FEAS + 5, N_FEAS + 405, N_FEAS + 805):
        one = solve_socp(**{k: v[i] for k, v in data.items()}, q=feas.q)
        assert int(one.status) == int(sol.status[i])
        if int(one.status) == SOCPStatus.SOLVED:
            np.testing.assert_allclose(one.objective, sol.objective[i], rtol=1e-8)
            if i < N_FEAS and feas.contacts[i] == 1:
                np.testing.assert_allclose(one.x, sol.x[i], rtol=1e-7, atol=1e-8)
    # Two leading axes and shared (unbatched) cone rows.
    two = solve_socp(**{k: v[:6].reshape((2, 3) + v.shape[1:]) for k, v in data.items()}, q=feas.q)
    assert two.x.shape == (2, 3, data["c"].shape[1]) and two.status.shape == (2, 3)
    np.testing.assert_allclose(np.asarray(two.objective).ravel(), sol.objective[:6], rtol=1e-8)


def test_chunked_batch_agrees_with_one_vmap(grasps):
    """The fixture ran in the CPU default's lax.map chunks; one vmap gives the same."""
    feas, _, data, sol = grasps
    idx = np.r_[0:150, N_FEAS : N_FEAS + 50]  # feasible and infeasible grasps
    whole = solve_socp(**{k: v[idx] for k, v in data.items()}, q=feas.q, chunk=None)
    np.testing.assert_array_equal(np.asarray(whole.status), np.asarray(sol.status)[idx])
    ok = np.asarray(whole.status) == SOCPStatus.SOLVED
    # Each run stops inside the tolerance; the chunk shape changes the rounding path
    # (seen: 3e-8 relative), so the bound is the one against Clarabel, 10× tighter.
    np.testing.assert_allclose(
        np.asarray(whole.objective)[ok], np.asarray(sol.objective)[idx][ok], rtol=1e-7
    )


# ---------------------------------------------------------------------------
# One grasp, unbatched: apex and gradients share one compilation.


def _one_grasp(seed, k=4):
    g = random_grasp_socp(64, seed=seed)
    i = int(np.flatnonzero(g.contacts == k)[0])
    return g, {key: jnp.asarray(getattr(g, key)[i]) for key in KEYS}, i


@jax.jit
def _loss_and_grad(c, A, b, G, h, wx):
    def loss(c, A, b, G, h):
        sol = solve_socp(c=c, A_eq=A, b_eq=b, G=G, h=h, q=(3,) * 4 + (4,) * 4)
        return sol.objective + wx @ sol.x, sol

    (val, sol), grads = jax.value_and_grad(loss, argnums=(0, 1, 2, 3, 4), has_aux=True)(
        c, A, b, G, h
    )
    return val, sol, grads


def test_cone_apex_zero_force_no_nan():
    """No load: every force is 0 (every cone at its apex). One contact unused by the
    load (zero planted force at a 2-contact grasp): its cones at the apex."""
    g, d, _ = _one_grasp(5)
    wx = jnp.asarray(np.random.default_rng(0).standard_normal(d["c"].shape[0]))
    val, sol, grads = _loss_and_grad(d["c"], d["A_eq"], jnp.zeros(6), d["G"], d["h"], wx)
    assert int(sol.status) == SOCPStatus.SOLVED
    assert abs(float(sol.objective)) <= 1e-8
    assert np.abs(np.asarray(sol.x)).max() <= 1e-7
    for a in (val, sol.x, sol.y, sol.z, sol.s, *grads):
        assert np.isfinite(np.asarray(a)).all()
    # Load carried by contacts 0 and 1 only; contacts 2, 3 with zero planted force.
    A = np.asarray(d["A_eq"])
    f = np.zeros(12)
    f[:3] = [0.1, -0.05, 1.0]
    f[3:6] = [0.0, 0.1, 0.8]
    b = A[:, :12] @ f
    val, sol, grads = _loss_and_grad(d["c"], d["A_eq"], jnp.asarray(b), d["G"], d["h"], wx)
    assert int(sol.status) == SOCPStatus.SOLVED
    for a in (val, sol.x, sol.y, sol.z, *grads):
        assert np.isfinite(np.asarray(a)).all()
    mu = np.asarray(g.mu)
    k = 4
    A6 = np.asarray(d["A_eq"])[:, : 3 * k]
    idx = _one_grasp(5)[2]
    _, ref = cvxpy_grasp(A6, -b, mu[idx, :k])
    assert abs(float(sol.objective) - ref) <= 1e-6 * (1 + ref)


def test_gradients_match_finite_differences():
    _, d, _ = _one_grasp(7)
    wx = jnp.asarray(np.random.default_rng(1).standard_normal(d["c"].shape[0]))
    args = [d[k] for k in KEYS]
    _, sol, grads = _loss_and_grad(*args, wx)
    assert int(sol.status) == SOCPStatus.SOLVED
    rng = np.random.default_rng(2)
    for j, name in enumerate(KEYS):
        v0 = np.asarray(args[j])

        def f(v, j=j):
            a = list(args)
            a[j] = jnp.asarray(v)
            return float(_loss_and_grad(*a, wx)[0])

        g = np.asarray(grads[j])
        # A random subset of entries (the structural zeros of G included).
        flat = rng.choice(v0.size, size=min(v0.size, 12), replace=False)
        for k in flat:
            e = np.zeros(v0.size)
            e[k] = 1e-6
            e = e.reshape(v0.shape)
            fd = (f(v0 + e) - f(v0 - e)) / 2e-6
            assert abs(g.flat[k] - fd) <= 1e-4 * (1 + abs(fd)), (name, k, g.flat[k], fd)

    # Friction coefficient μ₀ enters G at one entry: d loss / dμ₀ by the chain rule.
    def loss_mu(m):
        G = np.asarray(d["G"]).copy()
        G[0, 2] = -m
        return float(_loss_and_grad(args[0], args[1], args[2], jnp.asarray(G), args[4], wx)[0])

    mu0 = -float(d["G"][0, 2])
    fd = (loss_mu(mu0 + 1e-6) - loss_mu(mu0 - 1e-6)) / 2e-6
    dmu = -float(grads[3][0, 2])
    assert abs(dmu - fd) <= 1e-4 * (1 + abs(fd)), (dmu, fd)


# ---------------------------------------------------------------------------
# Small generic SOCPs: unbounded, pure LP, float32, validation.


def _dual_infeasible(B, seed):
    """Feasible SOCPs with a planted recession direction d: A d = 0, −G d ∈ int K, cᵀd < 0."""
    rng = np.random.default_rng(seed)
    n, p, l, q = 6, 2, 2, (3, 4)
    m = l + sum(q)

    def interior(B):
        u = rng.standard_normal((B, m))
        u[:, :l] = np.abs(u[:, :l]) + 0.1
        u[:, l] = np.linalg.norm(u[:, l + 1 : l + 3], axis=1) + 0.2
        u[:, l + 3] = np.linalg.norm(u[:, l + 4 :], axis=1) + 0.2
        return u

    A = rng.standard_normal((B, p, n))
    G = rng.standard_normal((B, m, n))
    d = rng.standard_normal((B, n))
    dn = d / np.sum(d * d, axis=1, keepdims=True)
    A -= np.einsum("bp,bn->bpn", np.einsum("bpn,bn->bp", A, d), dn)
    G -= np.einsum("bm,bn->bmn", np.einsum("bmn,bn->bm", G, d) + interior(B), dn)
    x0 = rng.standard_normal((B, n))
    c = rng.standard_normal((B, n))
    c -= np.outer(np.sum(c * d, axis=1) + rng.uniform(0.1, 1.0, B), np.ones(n)) * dn
    data = dict(
        c=c,
        A_eq=A,
        b_eq=np.einsum("bpn,bn->bp", A, x0),
        G=G,
        h=np.einsum("bmn,bn->bm", G, x0) + interior(B),
    )
    return data, l, q


def test_dual_infeasible_flagged_with_recession_direction():
    data, l, q = _dual_infeasible(300, seed=4)
    sol = solve_socp(**data, l=l, q=q)
    st = np.asarray(sol.status)
    flagged = st == SOCPStatus.DUAL_INFEASIBLE
    assert flagged.mean() >= 0.99, np.bincount(st, minlength=6)
    assert np.isin(st, [SOCPStatus.DUAL_INFEASIBLE, SOCPStatus.NUMERICAL_ERROR]).all()
    x = np.asarray(sol.x)[flagged]
    data = {k: v[flagged] for k, v in data.items()}
    assert np.isfinite(x).all()
    np.testing.assert_allclose(np.sum(data["c"] * x, axis=1), -1.0, atol=1e-9)
    assert np.abs(np.einsum("bpn,bn->bp", data["A_eq"], x)).max() <= 1e-7
    for i in range(0, len(x), 10):
        assert cone_violation(-data["G"][i] @ x[i], l, q) <= 1e-7
        assert clarabel_socp(*(data[k][i] for k in KEYS), l, q)[0] == "DualInfeasible"
    assert np.isneginf(np.asarray(sol.objective)[flagged]).all()


def test_pure_lp_matches_solve_lp_and_highs():
    lp = random_feasible_lp(300, 10, 9, 10, seed=31, free_fraction=1.0)
    sol = solve_socp(c=lp.c, A_eq=lp.A_eq, b_eq=lp.b_eq, G=lp.G, h=lp.h, q=())
    assert (np.asarray(sol.status) == SOCPStatus.SOLVED).all()
    obj = np.asarray(sol.objective)
    ref = np.asarray(solve_lp(c=lp.c, A_eq=lp.A_eq, b_eq=lp.b_eq, G=lp.G, h=lp.h).objective)
    assert (np.abs(obj - ref) / (1 + np.abs(ref))).max() <= 1e-7
    for i in range(0, 300, 15):
        status, val = highs(lp.c[i], lp.A_eq[i], lp.b_eq[i], lp.G[i], lp.h[i])
        assert status == 0 and abs(obj[i] - val) <= 1e-7 * (1 + abs(val))


def test_float32_accuracy():
    """The README's float32 statement: ≥ 99.9 % SOLVED; of those, ≥ 98 % within 1e-4 of
    Clarabel's float64 objective and ≥ 99.5 % within 1e-3, all within 1e-2 (measured
    over 6,000 grasps: 98.7–99.3 %, 99.95–100 %, worst 1.9e-3)."""
    g = random_grasp_socp(1000, seed=41)
    data32 = {k: getattr(g, k).astype(np.float32) for k in KEYS}
    sol = solve_socp(**data32, q=g.q)
    assert sol.x.dtype == jnp.float32
    st = np.asarray(sol.status)
    ok = st == SOCPStatus.SOLVED
    assert ok.mean() >= 0.999, np.bincount(st, minlength=6)
    assert np.isin(
        st, [SOCPStatus.SOLVED, SOCPStatus.NUMERICAL_ERROR, SOCPStatus.MAX_ITERATIONS]
    ).all()
    # Reference: Clarabel on the original float64 data (rounding the data to float32 can
    # make a one-contact grasp's equalities inconsistent in exact arithmetic).
    ref = np.array(
        [clarabel_socp(*(getattr(g, k)[i] for k in KEYS), 0, g.q)[1] for i in range(1000)]
    )
    rel = (np.abs(np.asarray(sol.objective, np.float64) - ref) / (1 + np.abs(ref)))[ok]
    assert (rel <= 1e-4).mean() >= 0.98, np.sort(rel)[-20:]
    assert (rel <= 1e-3).mean() >= 0.995, np.sort(rel)[-20:]
    assert rel.max() <= 1e-2, rel.max()


def test_validation_names_array_and_index():
    g = random_grasp_socp(1, seed=51)
    kw = {k: getattr(g, k)[0].copy() for k in KEYS}
    kw["G"][2, 3] = np.nan
    with pytest.raises(SOCPInputError, match=r"G\[2, 3\]"):
        validate_socp(**kw, q=g.q)
    with pytest.raises(SOCPInputError, match=r"G\[2, 3\]"):
        solve_socp(**kw, q=g.q, validate=True)
    kw["G"][2, 3] = 0.0
    kw["b_eq"][4] = -np.inf
    with pytest.raises(SOCPInputError, match=r"b_eq\[4\]"):
        validate_socp(**kw, q=g.q)
    with pytest.raises(SOCPInputError, match="must equal the 28 rows"):
        solve_socp(**kw, l=0, q=(3, 4))
    with pytest.raises(SOCPInputError, match="≥ 1"):
        solve_socp(**kw, q=(0,) + g.q)
    with pytest.raises(ValueError, match="A_eq has core shape"):
        solve_socp(c=np.ones(3), A_eq=np.ones((2, 4)), b_eq=np.ones(2))
    kw["b_eq"][4] = 0.0
    for bad in (-1, 2**31, 1.5):
        with pytest.raises(ValueError, match="max_iter"):
            solve_socp(**kw, q=g.q, max_iter=bad)

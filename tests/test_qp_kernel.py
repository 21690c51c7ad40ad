"""Tests of the compiled run steps of the box QP's active set (motorbench/box_kernel.c, TrackingQP(kernel=...)):
the kernel and the Python reference give the same statuses, iteration counts, warm-start state and plans (to
1e-13 of the bound's magnitude) on a recorded Case III transition and on seeded random box QPs from every kind of
warm start, both equal to quadprog and DAQP; the switch's rules; the kernel's refusals of bad data."""

from __future__ import annotations

import gc
import weakref
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from motorbench import qp as qp_module
from motorbench.controllers import build_controller
from motorbench.errors import ParameterError
from motorbench.factory import build_context, build_plant, build_signals, initial_state
from motorbench.kernels import not_built
from motorbench.qp import KERNEL, TrackingQP
from motorbench.scenario import load_scenario
from motorbench.simulate import simulate

from .conftest import quadprog_box
from .test_qp import U_MAX, daqp_box, motor_model

needs_kernel = pytest.mark.skipif(not KERNEL, reason=not_built("box_kernel"))
CONFIGS = Path(__file__).resolve().parents[1] / "configs"
#: plans of the two paths agree to this share of max(1, |bound|) (they differ by the mat-vecs' rounding)
REL = 1e-13


def state(qp: TrackingQP) -> tuple:
    """The warm start a solve leaves: the previous set, the tail guess's ratio, the masks where they hold it."""
    masks = (qp._as_up.tobytes(), qp._as_lo.tobytes()) if qp._as_prev == "masks" else None
    return qp._as_prev, qp._tail_ratio, masks


def assert_same_solutions(a, b, scale: float) -> None:
    assert (a.status, a.iterations, a.fallback) == (b.status, b.iterations, b.fallback)
    assert np.max(np.abs(a.u - b.u)) <= REL * max(1.0, scale)


def random_qp(rng, N, **kw):
    n = 3
    A = rng.normal(size=(n, n))
    A *= rng.uniform(0.8, 0.99) / max(abs(np.linalg.eigvals(A)))  # a random stable model
    B, C = rng.normal(size=n), rng.normal(size=n)
    weights = dict(qy=rng.uniform(1.0, 10.0), qu=rng.uniform(0.05, 0.5), qdu=rng.uniform(0.0, 1.0))
    return lambda kernel: TrackingQP(A, B, C, horizon=N, **weights, u_min=-1.0, u_max=1.0, kernel=kernel, **kw)


def bumps(rng, N, count):
    t = np.arange(N)
    u = rng.normal(scale=0.3, size=N)
    for _ in range(count):  # bumps beyond the box, up or down, somewhere along the horizon
        c, w = rng.uniform(-0.1, 1.1) * N, rng.uniform(0.03, 0.3) * N
        u += rng.choice([-1, 1]) * rng.uniform(1.5, 4.0) * np.exp(-(((t - c) / w) ** 2))
    return u


def set_start(qp: TrackingQP, start, up, low) -> None:
    N = qp.horizon
    if start == "masks":  # the optimum's set (maybe several runs, both bounds) one sample late
        qp._as_up[1:], qp._as_lo[1:] = up[:-1], low[:-1]
        qp._as_up[0] = qp._as_lo[0] = False
        qp._as_prev = "masks"
    elif start is None:
        qp._as_prev = None
    else:
        s_a, s_b, s_up = start
        qp._as_prev = (min(s_a + 1, N - 1), s_b + 1 if s_b < N else N, s_up)  # shifted back by one


@needs_kernel
@pytest.mark.parametrize("solver", ["active_set", "piqp"])
@pytest.mark.parametrize("N, seed", [(30, 0), (100, 1), (100, 4), (200, 2)])
def test_random_box_qps_give_the_same_plans_on_both_paths(N, seed, solver, monkeypatch):
    """Seeded random box QPs (one to three bumps beyond the box, up or down: heads, middles, tails, both bounds,
    several runs) from every kind of warm start (the optimum's masks one sample late; its outer run right, moved,
    widened, narrowed, at the opposite bound; every entry at a bound; none), then the same QPs as a sequence
    (each solve warm-starting the next): the kernel and the Python path give the same status, iterations and
    warm-start state and plans within 1e-13 V (|bounds| = 1), both within 1e-9 V of quadprog and 1e-8 V of DAQP.
    The run-factor cache starts empty and the kernel solves first, so it builds middle-run factors through its
    callback (counted)."""
    rng = np.random.default_rng(seed)
    make = random_qp(rng, N, constrained=solver)
    built = []  # the starts whose middle-run factor the kernel asked for (its builder captures the function)
    original = qp_module._make_run_factor
    monkeypatch.setattr(qp_module, "_make_run_factor", lambda Hinv, runs, a: built.append(a) or original(Hinv, runs, a))
    ker = make(True)
    monkeypatch.setattr(qp_module, "_make_run_factor", original)
    py = make(False)
    assert ker.kernel and not py.kernel
    ker._runs.clear()  # the process cache the two share (and an earlier test of the same model may have filled)
    H = py.hessian
    checked = 0
    kinds = set()
    for trial in range(12):
        u_unc = bumps(rng, N, 1 + trial % 3)
        if u_unc.min() >= -1.0 and u_unc.max() <= 1.0:
            continue
        ref = quadprog_box(H, -(H @ u_unc), -1.0, 1.0)
        ref_daqp = daqp_box(H, -(H @ u_unc), -1.0, 1.0)
        up, low = ref >= 1.0 - 1e-9, ref <= -1.0 + 1e-9
        ix = np.flatnonzero(up | low)
        a, b = int(ix[0]), int(ix[-1]) + 1
        side = bool(up[ix[0]])
        kinds.add("head" if a == 0 else ("tail" if b == N else "middle"))
        starts = [None, "masks", (a, b, side), (a + 1, b + 1, side), (max(a - 2, 0), min(b + 3, N), side),
                  (a + 3, max(b - 1, a + 4), side), (a, b, not side), (0, N, side)]
        for start in starts:
            set_start(ker, start, up, low)
            set_start(py, start, up, low)
            sk, sp = ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc)
            assert_same_solutions(sk, sp, 1.0)
            assert state(ker) == state(py), (trial, start)
            for s in (sk, sp):
                assert s.status == "active_set", (trial, start, s.status)
                assert np.max(np.abs(s.u - ref)) <= 1e-9 and np.max(np.abs(s.u - ref_daqp)) <= 1e-8
            checked += 1
    assert checked >= 40 and {"head", "middle", "tail"} <= kinds
    assert built  # middle runs were solved from factors the kernel had built through its callback
    # the same QPs again as one sequence, each warm-started by the previous
    rng = np.random.default_rng(seed + 100)
    for _ in range(40):
        u_unc = bumps(rng, N, int(rng.integers(1, 4)))
        assert_same_solutions(ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc), 1.0)
        assert state(ker) == state(py)
    assert ker.piqp_certified + ker.piqp_uncertified == py.piqp_certified + py.piqp_uncertified


def recorded_case3(duration: float, limit: float):
    """The unconstrained plans of MPC_p's loop on configs/case3.yaml with +-limit V and its first reference
    transition in 0.1 s (the benchmark's box-only sequence), for ``duration`` s."""
    base = load_scenario(CONFIGS / "case3.yaml")
    first = base.reference.transitions[0]
    sc = base.with_overrides({"duration": duration, "input_limits.min": -limit, "input_limits.max": limit,
                              "reference.transitions": [{"start": first.start, "end": first.start + 0.1,
                                                         "to": first.to}]})
    spec = next(c for c in sc.controllers if c.label == "MPC_p")
    ctx = build_context(sc)

    def fresh_qp(solver: str) -> TrackingQP:
        params = {**dict(spec.params), "qp_solver": solver}
        return build_controller(spec.type, ctx, label="MPC_p", params=params).qp

    ctrl = build_controller(spec.type, ctx, label="MPC_p", params=dict(spec.params))
    calls = []
    original = ctrl.qp.solve_from_unconstrained

    def hook(u_unc):
        calls.append(np.array(u_unc))
        return original(u_unc)

    ctrl.qp.solve_from_unconstrained = hook
    signals = build_signals(sc, sc.seed)
    plant = build_plant(sc)
    simulate(ctrl, plant, signals, initial_state=initial_state(sc, plant, signals))
    return fresh_qp, calls


@needs_kernel
@pytest.mark.parametrize("solver", ["active_set", "piqp"])
def test_the_recorded_case3_transition_gives_the_same_plans_on_both_paths(solver):
    """The QPs of MPC_p's loop on Case III with +-20 V and the reference transition in 0.1 s (the box-only
    benchmark sequence, its first 1.3 s: the 148 QPs the loop's own fast path leaves), replayed through a fresh
    TrackingQP of the controller's on each path: the same status, iterations and warm-start state on every step and
    plans within 1e-13 of 20 V."""
    fresh_qp, calls = recorded_case3(1.3, 20.0)
    ker, py = fresh_qp(solver), fresh_qp(solver)
    py.kernel = False
    assert ker.kernel and ker.constrained == solver
    statuses = {}
    for u_unc in calls:
        sk, sp = ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc)
        assert_same_solutions(sk, sp, 20.0)
        assert state(ker) == state(py)
        statuses[sk.status] = statuses.get(sk.status, 0) + 1
    assert statuses == {"active_set": 148}  # the lean loop calls it on the steps its own fast path leaves


def small(kernel=None, N=8, **kw):
    A, B, C = motor_model()
    return TrackingQP(A, B, C, horizon=N, qy=1e5, qu=1.0, u_min=-U_MAX, u_max=U_MAX, kernel=kernel, **kw)


def test_the_kernel_switch_and_its_refusals(monkeypatch):
    """kernel=False builds nothing for the kernel and switching it on later builds it; kernel=None uses it where it
    is built and N <= 200; kernel=True without a build, or for N > 200 (no run-factor cache), is a clear error;
    a module that refuses the data makes the default the Python path with a warning; a bad value is refused."""
    off = small(kernel=False)
    assert not off.kernel and off._box is None
    with pytest.raises(ParameterError, match="kernel must be None, True or False"):
        small(kernel="yes")
    if KERNEL:
        assert small().kernel
        off.kernel = True
        assert off.kernel
        off.kernel = False
        assert not off.kernel
        with pytest.raises(ParameterError, match="needs horizon <= 200"):
            small(kernel=True, N=201)
    assert not small(N=201).kernel
    built = []

    class Refuses:
        def __init__(self, *args):
            built.append(args)
            raise ValueError("an older interface")

    monkeypatch.setattr(qp_module, "box_kernel", SimpleNamespace(Box=Refuses))
    with pytest.warns(UserWarning, match="refused the data"):
        auto = small()
    assert len(built) == 1 and not auto.kernel
    with pytest.raises(ValueError, match="older interface"):
        small(kernel=True)
    monkeypatch.setattr(qp_module, "box_kernel", None)
    with pytest.raises(RuntimeError, match="not built"):
        small(kernel=True)
    assert not small().kernel


@needs_kernel
def test_a_trackingqp_with_the_kernel_is_freed_without_a_cycle():
    """The kernel holds the factors and a builder that is a function of the data, not a bound method: a TrackingQP
    is freed when its last reference goes, with the garbage collector off (a cycle through the kernel object, which
    the collector does not traverse, would keep it forever; any other cycle would wait for a collection)."""
    qp = small(kernel=True, N=40)
    ref = weakref.ref(qp)
    enabled = gc.isenabled()
    gc.disable()  # freed by reference counting alone: no cycle, not even one the collector could break
    try:
        del qp
        assert ref() is None
    finally:
        if enabled:
            gc.enable()


def box_args(qp: TrackingQP, **changes):
    args = dict(Hc=qp._Hc, Hinv=qp._Hinv, R=qp._tail_plan, V=qp._tail_factor, C0=qp._head_plan,
                Ci0=qp._head_factor, runs={}, build=lambda a: None, up=np.zeros(qp.horizon, dtype=bool),
                low=np.zeros(qp.horizon, dtype=bool), u_min=qp.u_min, u_max=qp.u_max, tol_x=1e-9, tol_l=1e-10,
                stat2=1e-18)
    args.update(changes)
    return args


@needs_kernel
def test_the_kernel_refuses_bad_data():
    """box_kernel.Box and Box.solve say no (TypeError/ValueError/RuntimeError, never a crash) to matrices of another
    shape, dtype or layout or writable ones (the kernel holds them), masks that are not bool or share a byte, bad
    bounds and tolerances, a second __init__, a solve on an uninitialised object, a plan vector of another size or
    non-finite entries, an out that overlaps the masks, a previous run out of range, a negative budget, a bad tail
    ratio, a middle-run factor of the wrong shape (or a failing builder) and a solve re-entered from the builder."""
    Box = qp_module.box_kernel.Box
    qp = small(kernel=False, N=12)
    N = qp.horizon
    box = Box(**box_args(qp))
    bad_inits = [
        (dict(Hc=np.zeros((N, N + 1))), ValueError), (dict(Hinv=np.zeros((N + 1, N + 1))), ValueError),
        (dict(R=np.zeros((N, N), dtype=np.float32)), TypeError), (dict(V=np.asfortranarray(qp._Hc)), ValueError),
        (dict(C0=np.zeros((0, 0))), ValueError), (dict(up=np.zeros(N)), TypeError),
        (dict(low=np.zeros(N + 1, dtype=bool)), ValueError), (dict(runs=[]), TypeError), (dict(build=3), TypeError),
        (dict(u_min=1e3), ValueError), (dict(u_max=np.inf), ValueError), (dict(tol_x=-1.0), ValueError),
        (dict(stat2=np.nan), ValueError),
    ]
    for changes, error in bad_inits:
        with pytest.raises(error):
            Box(**box_args(qp, **changes))
    for name in ("Hc", "Hinv", "R", "V", "C0", "Ci0"):  # held, not copied: a writable matrix is refused
        writable = np.array(box_args(qp)[name])
        with pytest.raises(ValueError, match=f"{name} must be read-only"):
            Box(**box_args(qp, **{name: writable}))
    shared = np.zeros(N, dtype=bool)
    with pytest.raises(ValueError, match="two arrays"):
        Box(**box_args(qp, up=shared, low=shared))
    joint = np.zeros(N + 1, dtype=bool)  # masks that share all bytes but one, either way round
    for up, low in [(joint[:N], joint[1:]), (joint[1:], joint[:N])]:
        with pytest.raises(ValueError, match="no byte in common"):
            Box(**box_args(qp, up=up, low=low))
    masks = np.zeros(2 * N, dtype=bool)  # adjacent masks share no byte: accepted
    Box(**box_args(qp, up=masks[:N], low=masks[N:]))
    readonly = np.zeros(N, dtype=bool)
    readonly.setflags(write=False)
    with pytest.raises((BufferError, ValueError, TypeError)):
        Box(**box_args(qp, up=readonly))
    with pytest.raises(TypeError, match="already initialised"):
        box.__init__(**box_args(qp))
    fresh = Box.__new__(Box)
    with pytest.raises(ValueError, match="not initialised"):
        fresh.solve(np.zeros(N), np.empty(N), None, 5, 1.0)
    u = np.full(N, 2 * U_MAX)
    out = np.empty(N)
    assert box.solve(u, out, None, 5, 1.0)[0] == 0 and np.all(out == U_MAX)  # every entry at the bound
    for args, error in [((np.zeros(N + 1), out, None, 5, 1.0), ValueError),
                        ((np.r_[u[:-1], np.nan], out, None, 5, 1.0), ValueError),
                        ((np.r_[u[:-1], np.inf], out, None, 5, 1.0), ValueError),
                        ((u.astype(np.float32), out, None, 5, 1.0), ValueError),
                        ((u, np.empty(N - 1), None, 5, 1.0), ValueError),
                        ((u, np.empty(N)[::2], None, 5, 1.0), (ValueError, BufferError)),
                        ((u, out, (0, N + 1, True), 5, 1.0), ValueError),
                        ((u, out, (-1, 3, True), 5, 1.0), ValueError),
                        ((u, out, (0, 3), 5, 1.0), ValueError),
                        ((u, out, None, 5, -1.0), ValueError), ((u, out, None, 5, np.nan), ValueError),
                        ((u, out, None, -1, 1.0), ValueError),
                        ((u, out, None, "5", 1.0), TypeError)]:
        with pytest.raises(error):
            box.solve(*args)
    with pytest.raises(TypeError, match="5 arguments"):
        box.solve(u, out, None, 5)
    # an out (8 N bytes) that overlaps one mask or both is refused, the masks untouched
    together = np.zeros(10 * N, dtype=bool)
    overlapped = Box(**box_args(qp, up=together[:N], low=together[N:2 * N]))
    for start in (0, 2 * N - 8, N - 3):
        with pytest.raises(ValueError, match="out must have no byte in common"):
            overlapped.solve(u, together[start:start + 8 * N].view(np.float64), None, 5, 1.0)
    assert not together.any()
    assert overlapped.solve(u, together[2 * N:2 * N + 8 * N].view(np.float64), None, 5, 1.0)[0] == 0  # adjacent
    assert box.solve(u[::-1].copy()[::-1], out, None, 5, 1.0)[0] == 0  # a strided plan is read by its strides
    # a middle run: the start set (3, 6) shifted by one is {2..4}; its factor comes from runs or build
    bump = np.zeros(N)
    bump[2:5] = 3 * U_MAX
    wrong = Box(**box_args(qp, build=lambda a: np.zeros((N - a + 1, N - a + 1))))
    with pytest.raises(ValueError, match="middle-run factor"):
        wrong.solve(bump, out, (3, 6, True), 5, 1.0)

    def failing(a):
        raise ArithmeticError("no factor")

    with pytest.raises(ArithmeticError, match="no factor"):
        Box(**box_args(qp, build=failing)).solve(bump, out, (3, 6, True), 5, 1.0)
    holder = {}

    def reenter(a):
        return holder["box"].solve(bump, np.empty(N), None, 5, 1.0)

    holder["box"] = Box(**box_args(qp, build=reenter))
    with pytest.raises(RuntimeError, match="already running"):
        holder["box"].solve(bump, out, (3, 6, True), 5, 1.0)
    # the same middle run from the real factors equals the Python path
    ker, py = small(kernel=True, N=12), small(kernel=False, N=12)
    for q in (ker, py):
        q._as_prev = (3, 6, True)
    assert_same_solutions(ker.solve_from_unconstrained(bump), py.solve_from_unconstrained(bump), U_MAX)


@needs_kernel
@pytest.mark.parametrize("case", ["budget", "loose_feasibility", "no_stationarity"])
def test_the_rare_branches_give_the_same_results_on_both_paths(case, monkeypatch):
    """Branches the shipped sequences hardly reach, forced on both paths alike: a budget of one or two active sets
    (the run steps run out and leave their set in the masks; PIQP takes the step), a feasibility tolerance of
    0.05 V (the sets a looser test accepts; the run steps' clipping of a free entry beyond the box is forced in
    test_a_free_entry_within_tol_x_beyond_the_box_is_clipped_on_both_paths), and a stationarity tolerance of 0 (no
    run certificate holds: the set goes to the general iteration, whose certificate fails too, then PIQP). The
    same statuses, iterations, warm-start state and plans (PIQP's to 1e-9 V: the two paths hand it the same QP)."""
    if case == "loose_feasibility":
        monkeypatch.setattr(qp_module, "_TOL_X", 0.05)
    elif case == "no_stationarity":
        monkeypatch.setattr(qp_module, "KKT_EXACT", SimpleNamespace(stationarity=0.0))
    rng = np.random.default_rng(7)
    N = 60
    make = random_qp(rng, N, constrained="active_set")
    ker, py = make(True), make(False)
    t = np.arange(N)
    statuses = set()
    for k in range(80):
        if case == "budget":
            ker._as_steps = py._as_steps = 1 + k % 2
        if k % 2:
            u_unc = bumps(rng, N, 1 + k % 3)
        else:  # a plateau just inside the box with a small bump: free entries end a little beyond the bound
            h = rng.uniform(0.01, 0.2) * rng.choice([-1, 1])
            u_unc = np.sign(h) * rng.uniform(0.7, 0.99) + 3 * h * np.exp(-((t - rng.uniform(5, 55))
                                                                          / rng.uniform(1, 6)) ** 2)
        if case == "budget" and k % 3 == 0:  # a wrong one-run start: the run steps need several sets
            ref = quadprog_box(py.hessian, -(py.hessian @ u_unc), -1.0, 1.0)
            up, low = ref >= 1.0 - 1e-9, ref <= -1.0 + 1e-9
            ix = np.flatnonzero(up | low)
            if ix.size:
                start = (min(int(ix[0]) + 2, N - 1), N, bool(up[ix[0]]))
                set_start(ker, start, up, low)
                set_start(py, start, up, low)
        sk, sp = ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc)
        assert (sk.status, sk.iterations) == (sp.status, sp.iterations), k
        tol = REL if sk.status == "active_set" else 1e-9
        assert np.max(np.abs(sk.u - sp.u)) <= tol, k
        assert state(ker) == state(py), k
        statuses.add(sk.status)
    expected = {"budget": {"fast_path", "active_set", "solved"}, "loose_feasibility": {"fast_path", "active_set"},
                "no_stationarity": {"fast_path", "solved"}}
    assert statuses == expected[case]


def clip_qp(kernel: bool, N: int = 20) -> TrackingQP:
    A, B, C = np.array([[0.9, 0.1], [0.0, 0.8]]), np.array([0.1, 0.2]), np.array([1.0, 0.0])
    return TrackingQP(A, B, C, horizon=N, qy=1.0, qu=0.1, qdu=0.3, u_min=-1.0, u_max=1.0, kernel=kernel,
                      constrained="active_set")


@needs_kernel
@pytest.mark.parametrize("a, b, upper, pos, value", [
    (5, 9, True, 12, 1.02), (0, 4, True, 10, 1.03), (14, 20, True, 3, 1.01), (5, 9, True, 15, -1.02),
    (5, 9, False, 12, -1.02), (0, 4, False, 10, 1.02), (14, 20, False, 3, -1.03)])
def test_a_free_entry_within_tol_x_beyond_the_box_is_clipped_on_both_paths(a, b, upper, pos, value, monkeypatch):
    """The run step's clipping, with the feasibility tolerance at 0.05 V: the plan U* is the bound on {a..b-1}
    (a middle run, a head, a tail; either bound) and free elsewhere, one free entry 0.01-0.03 V beyond the box (above
    or below it); u_unc = U* + (H^-1)[:, a:b] lambda with lambda of the bound's sign, so U* is the optimum of the
    set {a..b-1} with the right multipliers, which the previous run (a + 1, b + 1) shifted by one starts from. Both
    paths accept it in one set and give U* with that entry clipped exactly to the bound it left."""
    monkeypatch.setattr(qp_module, "_TOL_X", 0.05)
    N = 20
    ker, py = clip_qp(True, N), clip_qp(False, N)
    rng = np.random.default_rng(pos)
    bound = 1.0 if upper else -1.0
    U = rng.uniform(-0.5, 0.5, N)
    U[a:b] = bound
    U[pos] = value
    lam = rng.uniform(0.5, 2.0, b - a) * bound
    u_unc = U + py._Hinv[:, a:b] @ lam
    expected = np.clip(U, -1.0, 1.0)
    assert expected[pos] == np.sign(value) and abs(U[pos]) - 1.0 >= 0.01
    for q in (ker, py):
        q._as_prev = (a + 1 if a else 0, b + 1 if b < N else N, upper)
    sk, sp = ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc)
    assert_same_solutions(sk, sp, 1.0)
    for s, q in ((sk, ker), (sp, py)):
        assert (s.status, s.iterations, q._as_prev) == ("active_set", 1, (a, b, upper))
        assert s.u[pos] == np.sign(value) and s.u.min() >= -1.0 and s.u.max() <= 1.0  # clipped exactly
        assert np.max(np.abs(s.u - expected)) <= 1e-12


@needs_kernel
@pytest.mark.parametrize("ratio", [0.0, 0.2, 1.0])
@pytest.mark.parametrize("upper", [True, False])
def test_the_tail_guess_gives_the_same_results_on_both_paths(ratio, upper):
    """The tail bisection from guesses of the tail's length: ratio 0 rounds the tail to none, and the guess is
    capped at N - 1 (the last entry held); 0.2 and 1 start inside. The same statuses, candidates counted, learnt
    ratio and plans on both paths, within 1e-9 V of quadprog."""
    rng = np.random.default_rng(11)
    N = 40
    make = random_qp(rng, N, constrained="active_set")
    ker, py = make(True), make(False)
    H = py.hessian
    t = np.arange(N)
    sign = 1.0 if upper else -1.0
    for k in range(6):  # a plan that leaves the box over its last 5..20 entries
        u_unc = rng.normal(scale=0.2, size=N) + sign * 3.0 / (1.0 + np.exp(-(t - N + rng.uniform(5, 20)) / 2.0))
        assert sign * u_unc[-1] > 1.0
        for q in (ker, py):
            q._as_prev, q._tail_ratio = None, ratio
        sk, sp = ker.solve_from_unconstrained(u_unc), py.solve_from_unconstrained(u_unc)
        assert_same_solutions(sk, sp, 1.0)
        assert state(ker) == state(py), k
        assert sk.status == "active_set" and ker._as_prev[1:] == (N, upper), k
        assert np.max(np.abs(sk.u - quadprog_box(H, -(H @ u_unc), -1.0, 1.0))) <= 1e-9

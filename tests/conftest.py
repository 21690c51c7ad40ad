"""Shared fixtures: short scenarios on the paper's plant."""

import numpy as np
import pytest

from motorbench.controllers.base import ControlContext
from motorbench.plant import DiscretePlant, MotorParameters
from motorbench.signals import Reference, make_signals, step_load, transitions_from


@pytest.fixture
def params():
    return MotorParameters()


def make_context(Ts=0.01, T=4.0, level=2.0, params=None, u_limits=(-48.0, 48.0)):
    n = int(round(T / Ts))
    ref = Reference(0.0, transitions_from([(0.2, 0.8, level)]))
    return ControlContext(params or MotorParameters(), Ts, u_limits[0], u_limits[1], ref, n)


def constant_load_signals(ctx, magnitude=3.5, at=1.5, speed_std=0.0, seed=0):
    t = np.arange(ctx.n_steps) * ctx.sampling_time
    return make_signals(n_steps=ctx.n_steps, sampling_time=ctx.sampling_time, reference=ctx.reference,
                        deterministic_load=step_load(t, time=at, magnitude=magnitude), speed_std=speed_std, seed=seed)


@pytest.fixture
def context():
    return make_context()


@pytest.fixture
def plant(params):
    return DiscretePlant(params, 0.01)


def quadprog_box(H, g, lo, hi):
    """min 1/2 U'HU + g'U subject to lo <= U <= hi, by quadprog (an independent QP solver for cross-checks)."""
    quadprog = pytest.importorskip("quadprog")
    N = g.size
    G = np.hstack([np.eye(N), -np.eye(N)])
    b = np.r_[np.full(N, lo), np.full(N, -hi)]
    return quadprog.solve_qp(np.array(H, dtype=float), -g, G, b, 0)[0]

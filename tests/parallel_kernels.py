"""Small kernels of the (t, x, u, params) form for tests of the engine's
helper processes; each is a different function, so each is compiled on its
own."""

import glob
import os
import tempfile
import time

from numba import njit


@njit(cache=True)
def shifted(t, x, u, params):
    return x + params[0] * t


@njit(cache=True)
def scaled(t, x, u, params):
    return params[0] * x


@njit(cache=True)
def summed(t, x, u, params):
    return x + u


@njit(cache=True)
def squared(t, x, u, params):
    return x * x


@njit(cache=True)
def reversed_state(t, x, u, params):
    return x[::-1].copy()


@njit(cache=True)
def accumulated(t, x, u, params):
    return x.cumsum()


@njit(cache=True)
def doubled(values):
    return 2.0 * values


@njit(cache=True)
def _model(x):
    """Shared by two kernels, and large enough that both belong with it."""
    total = 0.0
    for i in range(x.shape[0]):
        for j in range(x.shape[0]):
            total += x[i] * x[j] * (i + 1.0) / (j + 2.0)
            total -= x[j] / (1.0 + abs(x[i]) + abs(x[j]))
            total += (x[i] - x[j]) ** 2 / (3.0 + i + j)
            total *= 0.5 + 0.5 / (1.0 + i * j)
    return total


@njit(cache=True)
def modelled(t, x, u, params):
    return x * _model(x) + u


@njit(cache=True)
def modelled_twice(t, x, u, params):
    def inner(v):
        return _model(v) * params[0]
    return x * inner(x)


PREFETCH = {"doubled": (doubled, "(float64[::1],)")}
"""A table for start_helpers' prefetch."""


def compile_after_the_helper_claims(kernels):
    """Make the first of `kernels` this process compiles wait until every
    one of them is claimed, so that a helper's share is all the others."""
    def waiting(compile):
        def wait_then_compile(signature):
            deadline = time.monotonic() + 120
            while time.monotonic() < deadline:
                claims = glob.glob(os.path.join(
                    tempfile.gettempdir(), "flexforce-claims-*", "[0-9]"))
                if len(claims) == len(kernels):
                    break
                time.sleep(0.05)
            return compile(signature)
        return wait_then_compile

    for kernel in kernels:
        kernel.compile = waiting(kernel.compile)

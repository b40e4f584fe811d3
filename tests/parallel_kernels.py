"""Small kernels of the (t, x, u, params) form for tests of the engine's
helper processes; each is a different function, so each is compiled on its
own."""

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

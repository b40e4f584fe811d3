"""Errors that the command line reports without a traceback."""

import math

__all__ = ["FlexforceError", "SimulationDiverged", "state_stop_reason"]


class FlexforceError(ValueError):
    """A bad input to a flexforce command: a scenario, an option, a file."""


class SimulationDiverged(RuntimeError):
    """A simulation stopped early; `result` holds what it computed.

    Parameters
    ----------
    message : str
        Why it stopped: the time and the signal that left its bounds.
    result : object
        The partial result, up to the stop.
    """

    def __init__(self, message, result=None):
        super().__init__(message)
        self.result = result


def state_stop_reason(time, label, value, bound):
    """Why a run stopped on a state, in the same words from either engine.

    Parameters
    ----------
    time : float
        When, s.
    label : str
        The state's label (``observer_q_hat[1]``).
    value : float
        Its value then: not finite, or beyond `bound` in magnitude.
    bound : float

    Returns
    -------
    str
    """
    if math.isfinite(value):
        what = f"= {value:.6g} exceeds the bound {bound:g}"
    else:
        what = f"is not finite ({value:g})"
    return f"t = {time:.6g} s: state {label} {what}"

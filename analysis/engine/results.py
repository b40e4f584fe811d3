"""What an engine run returns: the logs and the fate of every member."""

from __future__ import annotations

import numpy as np

from ..errors import state_stop_reason
from .codegen import (BAD_SIGNAL, BAD_STATE, OUTPUT_BOUND, RUNNING,
                      STATE_BOUND, UNSETTLED)


_REASONS = {
    BAD_SIGNAL: "signal {label} is not finite ({value:g})",
    OUTPUT_BOUND: "output {label} = {value:.6g} exceeds the bound {bound:g}",
    UNSETTLED: "algebraic loop: the outputs of the blocks {label} did not "
               "settle (their outputs depend on each other instantly)",
}


class SimulationResult:
    """Logged trajectories of a batch of engine runs.

    Attributes
    ----------
    time : ndarray, shape (n_log,)
        Log instants, s.
    outputs : ndarray, shape (N, n_log, n_outputs)
        Logged diagram outputs (NaN after a member stopped).
    states : ndarray, shape (N, n_log, n_states)
        Logged states (NaN after a member stopped).
    output_labels, state_labels : list of str
        Names of the logged columns.
    status : list of str
        ``"finished"`` or ``"stopped"`` per member.
    reasons : list of str or None
        Why a member stopped, with the time, the signal and its value.
    stop_time : ndarray, shape (N,)
        Time of the stop, NaN for finished members.
    rhs_evaluations : ndarray, shape (N,)
        Evaluations of the fused right-hand side per member.
    params : list of dict
        The parameter overrides of each member.
    dt : float
        The integration step, s.
    method : str
        The integrator, ``"rk4"`` or ``"euler"``.
    sample_periods : dict
        The sampled blocks and their periods, s.
    wall_time : float
        Seconds in the compiled loop (the whole batch).
    compile_time : float
        One-off seconds of
        :func:`~flexforce.analysis.engine.compiled.compile_diagram`.
    """

    def __init__(self, time, outputs, states, output_labels, state_labels,
                 status, reasons, stop_time, rhs_evaluations, params, dt,
                 method, sample_periods, wall_time, compile_time,
                 system_name):
        self.time = time
        self.outputs = outputs
        self.states = states
        self.output_labels = output_labels
        self.state_labels = state_labels
        self.status = status
        self.reasons = reasons
        self.stop_time = stop_time
        self.rhs_evaluations = rhs_evaluations
        self.params = params
        self.dt = dt
        self.method = method
        self.sample_periods = sample_periods
        self.wall_time = wall_time
        self.compile_time = compile_time
        self.system_name = system_name

    @classmethod
    def _from_report(cls, compiled, report, time_grid, log_y, log_x,
                     output_labels, state_labels, bound_rows, bound_values,
                     state_bound, params, extra):
        status, reasons = [], []
        stop_time = np.full(report.shape[0], np.nan)
        for m, (code, when, where, value, _, _) in enumerate(report):
            code, where = int(code), int(where)
            if code == RUNNING:
                status.append("finished")
                reasons.append(None)
                continue
            status.append("stopped")
            stop_time[m] = when
            if code in (BAD_STATE, STATE_BOUND):
                reasons.append(state_stop_reason(
                    when, compiled.state_labels[where], value, state_bound))
                continue
            if code == BAD_SIGNAL:
                label, bound = compiled._signal_labels[where], None
            elif code == UNSETTLED:
                label = ", ".join(repr(n) for n in compiled.cycles[where])
                bound, value = None, 0.0
            else:
                label = compiled.output_labels[bound_rows[where]]
                bound = bound_values[where]
            reasons.append(f"t = {when:.6g} s: " + _REASONS[code].format(
                label=label, value=value, bound=bound))
        return cls(time_grid, log_y, log_x, output_labels, state_labels,
                   status, reasons, stop_time,
                   report[:, 4].astype(np.int64), params,
                   extra["dt"], extra["method"], extra["sample_periods"],
                   extra["wall_time"], extra["compile_time"],
                   compiled.name)

    def __len__(self):
        return self.outputs.shape[0]

    @property
    def finished(self):
        """Boolean array: which members ran to the end."""
        return np.array([s == "finished" for s in self.status])

    def output(self, label, member=0):
        """Logged diagram output `label` of `member`, shape (n_log,)."""
        return self.outputs[member, :, self._column(self.output_labels,
                                                    label)]

    def state(self, label, member=0):
        """Logged state `label` of `member`, shape (n_log,)."""
        return self.states[member, :, self._column(self.state_labels, label)]

    @staticmethod
    def _column(labels, label):
        try:
            return labels.index(label)
        except ValueError:
            raise KeyError(f"{label!r} was not logged; logged: "
                           f"{labels}") from None

    def response(self, member=0):
        """`member` as a :class:`control.TimeResponseData`.

        Its ``outputs`` and ``states`` are python-control's named signals,
        so ``response.outputs["q[0]"]`` works as for
        :func:`control.input_output_response`.
        """
        import control as ct
        return ct.TimeResponseData(
            self.time, self.outputs[member].T,
            states=self.states[member].T if self.state_labels else None,
            output_labels=self.output_labels,
            state_labels=self.state_labels or None, issiso=False,
            sysname=self.system_name, params=self.params[member],
            success=self.status[member] == "finished",
            message=self.reasons[member])


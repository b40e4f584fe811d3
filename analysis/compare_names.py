"""Names of the controllers and conditions that ``flexforce compare`` knows.

A module of its own, holding only these tables, so that the command line
can offer them without importing the simulation (:mod:`.compare`
implements them).
"""

__all__ = ["CONTROLLERS", "CONDITIONS", "REALISTIC", "DEFAULT_CONTROLLERS",
           "DEFAULT_CONDITIONS"]

CONTROLLERS = {
    "fstsmc": "super-twisting with the fuzzy sign (the paper's)",
    "stsmc": "super-twisting with the plain sign",
    "stsmc-bl": "super-twisting with a boundary layer sat(S / stc_phi)",
    "smc": "first-order sliding mode u_eq - k sign(S), k = 10 N m",
    "pd": "motor-side PD with spring-torque feed-forward, no integral "
          "action",
    "rigid": "super-twisting (fuzzy sign) with theta_d = q_d, q_hat = "
             "theta: no gravity, contact or link-inertia torque (not "
             "computed torque)",
}
"""Controller names of :func:`.compare.controller_setup` and what each is."""

REALISTIC = ("digital-1khz", "quantised", "noisy", "limited", "heavy-10",
             "damped")
"""The conditions that the condition ``realistic`` combines."""

CONDITIONS = {
    "ideal": "the scenario as it is",
    "digital-1khz": "controller sampled at 1 kHz, zero-order hold",
    "digital-4khz": "controller sampled at 4 kHz, zero-order hold",
    "quantised": "motor encoders with 2^16 counts per motor turn",
    "noisy": "noise of 1e-3 rad/s on the motor speeds and 0.5 N on each "
             "force component, new every 0.1 ms",
    "limited": "motor torques limited to 100 N m",
    "heavy-10": "the controller's model 10 % heavy (links' masses)",
    "heavy-20": "the controller's model 20 % heavy",
    "light-10": "the controller's model 10 % light",
    "light-20": "the controller's model 20 % light",
    "damped": "physical joint damping of 5 % of critical at the start pose",
    "realistic": " + ".join(REALISTIC),
}
"""Condition names of :func:`.compare.apply_condition`. ``digital-<f>khz``
accepts a rate f > 0 whose hold 1/f is a whole number of engine steps
``solver.dt / n`` for some n <= 10 (the run then takes n times as long),
and caps the S' filter's bandwidth at the rate; ``heavy-<n>`` and
``light-<n>`` any n below 100 (%); names joined by ``+`` combine
(``digital-1khz+noisy``)."""

DEFAULT_CONTROLLERS = tuple(CONTROLLERS)
"""Controllers that ``flexforce compare`` runs by default: all of them."""

DEFAULT_CONDITIONS = ("ideal", "digital-1khz")
"""Conditions that ``flexforce compare`` runs by default."""

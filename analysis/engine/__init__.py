"""A compiled, multirate, batched simulator for flexforce block diagrams.

python-control simulates an :class:`~control.InterconnectedSystem` by
sweeping every block's output function until the signals settle, on every
right-hand-side evaluation, through Python. This package takes the same
diagram, whose blocks are :class:`~flexforce.blocks.system.KernelSystem`
objects, and turns it into one compiled loop:

* **Ordering.** The outputs of the blocks without direct feedthrough are
  evaluated first (they depend on state and time only), then the
  feedthrough blocks in a topological order of the feedthrough graph, so
  that every input is computed before it is read; there is no sweep over
  the diagram. Feedthrough is declared per block, not per signal, so a
  block-level cycle need not be an algebraic loop: in the paper diagram
  the controller's tau needs the switching block's sgn, which needs the
  controller's S, which needs no sgn. Such a cycle (and only it) is
  evaluated repeatedly until its inputs repeat exactly, two passes for
  the controller and the switching block; a genuine algebraic loop never
  settles and stops the run with a reason naming its blocks.
* **Code generation.** Python source for the fused loop is generated: it
  calls each block's own compiled kernels (imported, never retyped),
  gathers each block's input vector from the outputs through the
  diagram's connection gains, and fills the state derivative. The source
  lives in a cache directory under a name derived from a hash of its text
  (which records the digests of the kernels' source files), so numba's
  ``cache=True`` keeps the machine code between processes.
  ``CompiledDiagram.compile_time`` reports the one-off cost.
* **Integration.** Fixed-step classical Runge-Kutta (RK4), ``dt = 1e-4`` s
  by default, or forward Euler (``method="euler"``), with the diagram's
  outputs and states logged every ``log_every`` steps into preallocated
  arrays. :meth:`CompiledDiagram.rk4_stability` linearises the diagram
  and gives RK4's largest stable step.
* **Multirate.** A block can be sampled with a period ``T_s`` that is a
  whole number of steps: at the sample instants ``t_k`` its output is
  computed from its inputs at ``t_k`` (no computation delay) and held
  until the next instant (zero-order hold), and its state advances by one
  forward-Euler step of its own update kernel,
  ``x(t_k + T_s) = x(t_k) + T_s f(t_k, x(t_k), u(t_k))``, taking that
  value at ``t_k + T_s``; the continuous blocks integrate with RK4
  meanwhile. Sensor blocks (quantisation, noise from
  :func:`~flexforce.blocks.sensors.gaussian_noise`) are ordinary
  blocks sampled the same way.
* **Batches.** N parameter sets (flat python-control ``params`` dicts) and
  initial states run as N members, handed one at a time to as many
  threads as there are cores (the compiled loop releases the GIL); a
  member's result does not depend on the rest of the batch.
* **Divergence.** A non-finite signal or state, a state beyond a bound or
  a diagram output beyond its bound stops that member only, with the time,
  the signal and the value recorded; everything logged before stays.

How a sampled block relates to the continuous run: with ``T_s = dt`` the
sampled block is evaluated once per step, at the step's start, and its
state takes an Euler step. With forward Euler that is exactly what the
continuous run does, and the two results are equal (the tests check it
bit for bit). With RK4 the continuous run evaluates the block at its
four stages, while the held output stays at the step's start value: the
two differ by O(dt) (the hold delays the output by dt/2 on average), and
the tests check that first-order convergence. The multirate scheme
itself is checked exactly against an independent implementation built
from python-control's own interconnection.

Compilation takes tens of seconds the first time: numba compiles every
kernel (when its own cache is empty), then LLVM optimises them once more
inside the fused loop; a cached diagram loads in well under a second.
Helper processes, one per further CPU and at most three
(``FLEXFORCE_COMPILE_HELPERS`` sets their number), compile some of the
kernels meanwhile, each process those that call the same functions, then,
while the fused loop compiles, the functions the caller runs next, such as
a task's initial state (:mod:`.parallel`); ``flexforce run`` starts them
before its own imports, to compile what building the diagram needs
(:mod:`.helpers`). The ``flexforce`` command compiles at LLVM level 1
(``NUMBA_OPT=1`` unless set), which on the paper's diagram shortened a
first, uncached compilation by about a tenth (31.5 s to 28.3 s) and left
the run's speed the same within 3 %; from Python, numba's default level 3
applies unless NUMBA_OPT is set.

The subpackage follows those steps: :mod:`.graph` reads the diagram
(blocks, evaluation order, checks), :mod:`.codegen` writes and caches the
fused loop, :mod:`.compiled` compiles and runs it (one member or a batch),
:mod:`.parallel` shares the kernels' first compilation with the helper
processes of :mod:`.helpers`, :mod:`.results` holds what a run returns
and :mod:`.stability` RK4's stability about a state.

Examples
--------
>>> from flexforce.analysis.simulate import initial_state
>>> from flexforce.diagrams.hybrid import hybrid_force_position
>>> from flexforce.diagrams.scenario import default_scenario
>>> scenario = default_scenario()
>>> diagram = hybrid_force_position(scenario)               # doctest: +SKIP
>>> x0 = initial_state(diagram, scenario)                   # doctest: +SKIP
>>> compiled = compile_diagram(diagram)                     # doctest: +SKIP
>>> result = compiled.simulate(0.5, x0=x0, params=[
...     {"stc_alpha": 300}, {"stc_alpha": 600}])            # doctest: +SKIP
>>> result.output("tau[0]", member=1)                       # doctest: +SKIP
"""

import importlib

# Where each public name lives. They are imported on first use, so that
# importing a submodule alone (engine.helpers, with which flexforce run
# starts its helper before anything else) does not import numba and the
# rest of the engine.
_PUBLIC = {"compile_diagram": "compiled", "simulate": "compiled",
           "simulate_compiled": "compiled", "run_compiled": "compiled",
           "CompiledDiagram": "compiled", "check_horizon": "compiled",
           "diagram_keys": "compiled",
           "DEFAULT_DT": "compiled", "DEFAULT_STATE_BOUND": "compiled",
           "SimulationResult": "results", "StabilityReport": "stability",
           "cache_directory": "codegen"}

__all__ = list(_PUBLIC)


def __getattr__(name):
    if name not in _PUBLIC:
        raise AttributeError(f"module {__name__!r} has no attribute "
                             f"{name!r}")
    value = getattr(importlib.import_module(f".{_PUBLIC[name]}", __name__),
                    name)
    globals()[name] = value
    return value


def __dir__():
    return sorted(set(globals()) | set(_PUBLIC))

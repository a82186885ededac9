"""Manipulators: pieces that only intervene in a run (libcosim's fourth noun), declared in the scenario.

A manipulator acts on a *wire*, the path of one signal from its sender to its receiver, at macro step k:

* ``y`` of agent i: plant i -> controller i (the measurement);
* ``u`` of agent i: controller i -> plant i (the command);
* ``v`` on edge j -> i: controller j -> controller i (the exchanged value).

Wire manipulators run at the receiver, in the order the scenario lists them: ``delay`` (the value sent
``n`` steps earlier arrives), ``loss`` (a message is lost with probability p; the receiver holds the
last value it received), ``dropout`` (controller i sends nothing: its plant holds its last input, its
out-neighbours hold its last v_i), ``noise`` (seeded Gaussian added to y). ``saturation`` and
``quantization`` shape the command u as the controller emits it (the actuator's limits: the logged u
and the u the controller's observer uses are the shaped ones). ``switching`` replaces the graph over a
window (the laws use the active graph's neighbours and weights). ``fault`` makes a node fail (raise,
hang, or kill its process) at a step: the failure-detection tests' fault injection. ``rate`` runs an
agent's controller at another period over a window (multi-rate agents, :mod:`cosim.multirate`).

Everything here is pure (no I/O, no Zenoh): the step driver applies it the same way in every runner, so a
manipulated run gives the same log in process and distributed. Random draws are counter based -- a hash of
(scenario seed, manipulator index, wire, step, component) -- so they do not depend on the order in which
processes compute. docs/MANIPULATORS.md describes each kind.

The package: ``spec`` (the ``[[manipulators]]`` table), ``base`` (the :class:`~cosim.manipulators.base.Kind`
every kind implements, and the registry ``KINDS`` keyed by kind), one module per kind (``delay``, ``loss``
with ``dropout``, ``noise``, ``shaping`` with ``saturation`` and ``quantization``, ``switching``, ``fault``,
``rate``),
``draws`` (the keyed random draws), ``checks`` (load-time problems and run warnings), ``events`` (the log's
``manipulator`` events) and ``manipulation`` (the kinds applied to each agent's wires). A new kind is one
module with a :class:`Kind` registered under its name, and its name in ``ManipulatorSpec.kind``.
"""

from cosim.manipulators import delay, fault, loss, noise, rate, shaping, switching  # noqa: F401 - each registers its kinds
from cosim.manipulators.base import KINDS, Kind, kind_of, window_ns, window_text
from cosim.manipulators.checks import assumption1_warnings, horizon_warnings, manipulator_problems
from cosim.manipulators.draws import gaussian, uniform
from cosim.manipulators.events import describe, log_windows, target_text, windows
from cosim.manipulators.fault import Fault, InjectedFault
from cosim.manipulators.manipulation import AgentManipulation, Manipulation
from cosim.manipulators.spec import ManipulatorSpec

__all__ = ["KINDS", "AgentManipulation", "Fault", "InjectedFault", "Kind", "Manipulation", "ManipulatorSpec",
           "assumption1_warnings", "describe", "gaussian", "horizon_warnings", "kind_of", "log_windows",
           "manipulator_problems", "target_text", "uniform", "window_ns", "window_text", "windows"]

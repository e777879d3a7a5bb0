"""coopjax: differentiable simulation and gain tuning of human-robot cooperative load
manipulation (n robot arms and a person carrying one rigid load), in JAX and MJX.

The stages, one module each, in the order data flows through them:

* the world: :mod:`coopjax.scene` (MJCF scenes and their index), :mod:`coopjax.plant` (the
  MJX world step and the quantities the controller measures);
* the controller (``docs/controller.md``, cited as "spec §N"): :mod:`coopjax.load_model` (the load's
  kinematics and dynamics in RPY, spec §1-2), :mod:`coopjax.gains` (the gain pytree,
  Table I, files), :mod:`coopjax.controller` (one control tick, eqs. (1)-(14)),
  :mod:`coopjax.allocations` (the control allocations (12), one file each) and
  :mod:`coopjax.laws` (the adaptive laws (10) and their windup remedies, one file each,
  ``docs/saturation.md``), registries the user's own plug in to (:mod:`coopjax.plugins`,
  ``docs/extending.md``), and :mod:`coopjax.controllers` (the controller that runs, described
  once: its configuration, complete gains and effort scale, resolved from a gain set's name
  and the flags; the gain sets by name);
* the task: :mod:`coopjax.references` (the load reference and the workspace check),
  :mod:`coopjax.human` (the person: stiffness, following, intent);
* the closed loop: :mod:`coopjax.rollout` (the 100 Hz tick over the 1 kHz plant, one
  scenario as a `lax.scan`), :mod:`coopjax.batch` (a `Study` of many scenarios, chunk by
  chunk over every device), :mod:`coopjax.devices` (the batch mesh);
* the studies: :mod:`coopjax.experiments` (the paper's Section IV), :mod:`coopjax.montecarlo`
  (sampled people), :mod:`coopjax.metrics` (Table II, RMSEs), :mod:`coopjax.plots`,
  :mod:`coopjax.render` (offscreen frames);
* tuning: :mod:`coopjax.objective` (the per-person loss), :mod:`coopjax.margin` (the tick
  map's spectral radius), :mod:`coopjax.tuning` (the tuned variable, the programs, the
  gradient engine and its estimators, the run and its checkpoint, the CMA-ES baseline),
  :mod:`coopjax.compare` (gain sets on the same held-out people);
* speed and checks: :mod:`coopjax.bench` (throughput, gradient cost, the plant against
  MuJoCo C), :mod:`coopjax.baseline` (the controller in NumPy on MuJoCo C);
* the controller outside the simulator: :mod:`coopjax.export` (one tick as a ``jax.export``
  program), :mod:`coopjax.deploy` (loads it with jax and numpy only), :mod:`coopjax.sil`
  (software in the loop on MuJoCo C, with the tick's latency);
* :mod:`coopjax.cli`: the ``coopjax`` command.

Importing the package sets an XLA CPU flag that MJX needs (:mod:`coopjax._xla`), so import
it before JAX starts computing; `coopjax.configure` then sets the precision and the
persistent compile cache (what every ``coopjax`` command does first).  Functions are pure on immutable pytrees; callers jit and
vmap.
"""

from coopjax._start import quiet_interrupt_while_starting

quiet_interrupt_while_starting()  # the command line: a Ctrl-C during the imports ends it in one line
from coopjax._xla import set_gl_backend, set_xla_cpu_flags  # noqa: E402

set_xla_cpu_flags()
set_gl_backend()

from coopjax.devices import configure as configure  # after the flags: it imports JAX

__version__ = "0.1.0"

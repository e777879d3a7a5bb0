"""coopjax: differentiable simulation and gain tuning of human-robot cooperative load
manipulation (n robot arms and a person carrying one rigid load), in JAX and MJX.

Stages, one module each: :mod:`coopjax.scene` (MJCF scenes and their index),
:mod:`coopjax.plant` (the MJX world step and the quantities the controller measures).
"""

from coopjax._xla import set_xla_cpu_flags

set_xla_cpu_flags()

__version__ = "0.1.0"

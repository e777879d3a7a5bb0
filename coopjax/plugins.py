"""Load the user's own adaptive laws and allocations: a module that registers them
(`coopjax.laws.register`, `coopjax.allocations.register`) when imported.

``coopjax --plugin my_laws.py montecarlo --law mine ...`` (a file, or the dotted name of an
importable module; repeat the flag for more) imports it before the command's flags are
read, so the flags' choices, the gains files and the tuner know what it registers.  From
Python, import the module (or call `load`) before building a `ControllerConfig`.
"""

from __future__ import annotations

import importlib
import importlib.util
import sys
from pathlib import Path

_LOADED: dict[str, object] = {}


class PluginInterrupted(KeyboardInterrupt):
    """Ctrl-C (or a KeyboardInterrupt the plug-in raised) while a plug-in was imported."""


def load(spec: str):
    """Import the plug-in `spec` (a path to a .py file, or a module name) once and return the
    module; an error names the flag, the plug-in and what went wrong."""
    if spec in _LOADED:
        return _LOADED[spec]
    path = Path(spec)
    try:
        if spec.endswith(".py") or path.is_file():
            if not path.is_file():
                raise FileNotFoundError(f"no file {spec}")
            imported = _imported_from(path)
            if imported is not None:  # imported already (e.g. `import my_laws` in a notebook): its registrations stand
                _LOADED[spec] = imported
                return imported
            name = f"coopjax_plugin_{path.stem}"
            module_spec = importlib.util.spec_from_file_location(name, path)
            module = importlib.util.module_from_spec(module_spec)
            sys.modules[name] = module
            module_spec.loader.exec_module(module)
        else:
            module = importlib.import_module(spec)
    except Exception as err:  # the plug-in's own error, whatever it is, named with the plug-in
        sys.modules.pop(f"coopjax_plugin_{path.stem}", None)
        raise ValueError(f"--plugin {spec}: {type(err).__name__}: {err}") from err
    except SystemExit as stop:  # a plug-in registers; it does not end the command (which would then do nothing)
        sys.modules.pop(f"coopjax_plugin_{path.stem}", None)
        raise ValueError(f"--plugin {spec} called sys.exit({stop.code!r}) while it was imported: a plug-in only "
                         "registers its laws or allocations") from None
    except KeyboardInterrupt:
        sys.modules.pop(f"coopjax_plugin_{path.stem}", None)
        raise PluginInterrupted(f"--plugin {spec}: interrupted while it was imported") from None
    _LOADED[spec] = module
    return module


def _imported_from(path: Path):
    """The module of sys.modules imported from the file `path`, or None."""
    target = path.resolve()
    for module in list(sys.modules.values()):
        file = getattr(module, "__file__", None)
        if file and Path(file).resolve() == target:
            return module
    return None

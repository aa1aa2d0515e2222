"""The co-designed controller out of the library: u(x) and V(x) as a CasADi function or C code,
each checked against the library and in its closed loop (:func:`export_run` for a result folder, :func:`export_controller` for a value function)."""

from .controller import CONTROLLER_NAME, controller_function
from .exporter import FORMATS, export_controller, export_run

__all__ = ["export_run", "export_controller", "controller_function", "FORMATS", "CONTROLLER_NAME"]

"""The co-designed controller out of the library: u(x) and V(x) as a CasADi function or C code,
each checked against the library and in its closed loop (:func:`export_run`)."""

from .controller import CONTROLLER_NAME, controller_function
from .exporter import FORMATS, export_run

__all__ = ["export_run", "controller_function", "FORMATS", "CONTROLLER_NAME"]

"""iupf_client: drive the IUPF planner host from a Python simulator over iceoryx2.

The layers, in the order a sample travels:

1. :mod:`iupf_client.wire`: ctypes mirrors of the wire types (same field order, sizes and
   alignment as Rust, pinned iceoryx2 type names) and the names of every wire code;
2. :mod:`iupf_client.states`: vehicle states from plain Python values, validated;
3. :mod:`iupf_client.prefix`: the isolation prefix (``--prefix NAME`` of the host);
4. :mod:`iupf_client.client`: :class:`PlannerClient`, the iceoryx2 ports with the same
   services and QoS as planner-ipc;
5. :mod:`iupf_client.decode`: received trajectories and diagnostics as Python objects.
"""

from .client import PlannerClient, fresh_epoch, monotonic_ns
from .decode import (
    Prediction,
    ReceivedDiagnostics,
    ReceivedTrajectory,
)
from .errors import (
    InputError,
    InvalidTypeError,
    InvalidValueError,
    IpcError,
    IupfError,
    LayoutMismatchError,
    RecordingError,
)
from .prefix import global_prefix, remove_leftovers
from .states import Vehicle, build_states
from .wire import LAYOUT_VERSION, MAX_VEHICLES, STYLES

__version__ = "0.1.0"

__all__ = [
    "PlannerClient",
    "fresh_epoch",
    "monotonic_ns",
    "Prediction",
    "ReceivedDiagnostics",
    "ReceivedTrajectory",
    "InputError",
    "InvalidTypeError",
    "InvalidValueError",
    "IpcError",
    "IupfError",
    "LayoutMismatchError",
    "RecordingError",
    "global_prefix",
    "remove_leftovers",
    "Vehicle",
    "build_states",
    "LAYOUT_VERSION",
    "MAX_VEHICLES",
    "STYLES",
]

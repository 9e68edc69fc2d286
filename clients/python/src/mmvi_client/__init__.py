"""A Python client for the mmvi server: renders to numpy arrays, uploads with progress,
WebSocket sessions, scene helpers and one exception class per server error code.

>>> from mmvi_client import Client, Scene, directional_light
>>> c = Client("http://127.0.0.1:8080")
>>> frame = c.render("demo", {"lights": [directional_light(), directional_light(120, 10)]}, size=(256, 256))
>>> frame.array().shape
(256, 256, 4)
"""

from .client import Client, Job
from .errors import *  # noqa: F403
from .errors import __all__ as _errors_all
from .frame import Frame
from .scene import Scene, SceneError, camera, clip, clip_plane, directional_light, merge, point_light, transfer_function
from .session import PROTOCOL_VERSION, Session

__version__ = "0.1.0"

__all__ = [
    "Client",
    "Job",
    "Frame",
    "Session",
    "PROTOCOL_VERSION",
    "Scene",
    "SceneError",
    "camera",
    "directional_light",
    "point_light",
    "clip",
    "clip_plane",
    "transfer_function",
    "merge",
    *_errors_all,
]

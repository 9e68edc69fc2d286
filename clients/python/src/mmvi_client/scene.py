"""Scene helpers: build, check, merge, load and save the scene JSON of ``docs/scene.md``.

A scene is a plain JSON object (camera, lights, transfer functions per modality, shading,
quality); every field has a default, so ``{}`` is a valid scene. :class:`Scene` is a ``dict``
with helpers, so it goes wherever a scene dict goes (``Client.render``, ``Session.send_scene``,
``json.dumps``).

:meth:`Scene.validate` makes the server's checks (``server/src/render/scene.rs``) in the same
order and raises :class:`SceneError` with the same field path and message, so a script learns
what is wrong before it sends anything. ``str(error)`` is the form of ``mmvi render``
(``scene: camera.fov_y_deg: 200 is out of range [0, 160]``); ``error.api_message`` is the
form of ``POST /api/render``'s ``invalid`` error (``scene.camera.fov_y_deg: 200 is ...``).
"""

from __future__ import annotations

import copy
import json
import math
import os
import tempfile
import warnings
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from .errors import Invalid

__all__ = [
    "Scene",
    "SceneError",
    "camera",
    "directional_light",
    "point_light",
    "transfer_function",
    "merge",
    "MAX_LIGHTS",
    "MAX_TF_POINTS",
    "MAX_CLIP_PLANES",
    "ALLOWED_LAYERS",
    "clip",
    "clip_plane",
]

#: The most lights a scene may hold.
MAX_LIGHTS = 16
#: The most control points of one transfer function.
MAX_TF_POINTS = 256
#: Visibility layers the deferred renderer accepts.
ALLOWED_LAYERS = (7, 15, 31, 63)

_SCENE_FIELDS = ("camera", "lights", "transfer_functions", "ambient", "background", "shading", "quality", "clip")
_CAMERA_FIELDS = ("azimuth_deg", "elevation_deg", "distance", "fov_y_deg", "target")
# The most a pan target may be from the volume centre, in bounding-sphere radii.
MAX_TARGET_RADII = 10.0
_LIGHT_FIELDS = ("type", "azimuth_deg", "elevation_deg", "distance", "color", "intensity")
_SHADING_FIELDS = ("phase_g", "gradient_shading")
_CLIP_FIELDS = ("box", "planes")
_PLANE_FIELDS = ("normal", "offset")
#: The most clip planes a scene may hold.
MAX_CLIP_PLANES = 4
#: ``clip`` that clips nothing (the whole box, no plane): the server leaves it out of a scene.
NO_CLIP: dict[str, Any] = {"box": [[0.0, 0.0, 0.0], [1.0, 1.0, 1.0]], "planes": []}
_QUALITY_FIELDS = (
    "step_voxels",
    "layers",
    "entry_points",
    "light_oversampling",
    "light_classification",
    "vis_classification",
)

#: The defaults of every field (what ``{}`` means), as ``Scene::default()`` in the server.
DEFAULTS: dict[str, Any] = {
    "camera": {"azimuth_deg": 30.0, "elevation_deg": 20.0, "distance": 4.0, "fov_y_deg": 30.0, "target": [0.0, 0.0, 0.0]},
    "lights": [
        {
            "type": "directional",
            "azimuth_deg": -40.0,
            "elevation_deg": 50.0,
            "distance": 3.0,
            "color": [1.0, 1.0, 1.0],
            "intensity": 1.0,
        }
    ],
    "ambient": 0.15,
    "background": [0.0, 0.0, 0.0],
    "shading": {"phase_g": 0.0, "gradient_shading": 0.5},
    "quality": {
        "step_voxels": 0.5,
        "layers": 31,
        "entry_points": "exact",
        "light_oversampling": 1.25,
        "light_classification": "pre",
        "vis_classification": "post",
    },
}


class SceneError(Invalid, ValueError):
    """A scene the server would refuse. ``field`` is the path (``lights[1].color[2]``, or ``""``
    for the scene as a whole) and ``message`` what is wrong with it, as the server says it."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.reason = message
        super().__init__(self.api_message)

    @property
    def api_message(self) -> str:
        """The message of the server's ``invalid`` error for this scene (REST and WebSocket)."""
        return f"scene.{self.field}: {self.reason}" if self.field else f"scene: {self.reason}"

    def __str__(self) -> str:
        return f"scene: {self.field}: {self.reason}" if self.field else f"scene: {self.reason}"


def _f32(v: float | np.floating[Any]) -> np.float32:
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        return np.float32(v)


def _fmt(v: float | np.float32) -> str:
    """A number as Rust prints an ``f32`` (shortest round trip, never an exponent)."""
    x = _f32(v)
    if math.isnan(x):
        return "NaN"
    if math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return np.format_float_positional(x, trim="-")


def _type_name(v: Any) -> str:
    """The ``invalid type`` wording of serde for a JSON value."""
    if v is None:
        return "null"
    if isinstance(v, bool):
        return f"boolean `{'true' if v else 'false'}`"
    if isinstance(v, int):
        return f"integer `{v}`"
    if isinstance(v, float):
        return f"floating point `{v!r}`"
    if isinstance(v, str):
        return f"string {json.dumps(v)}"
    if isinstance(v, Mapping):
        return "map"
    if isinstance(v, (list, tuple)):
        return "sequence"
    return type(v).__name__


def _number(path: str, v: Any) -> np.float32:
    if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)):
        raise SceneError(path, f"invalid type: {_type_name(v)}, expected f32")
    return _f32(float(v))


def _object(path: str, v: Any, fields: Sequence[str], what: str) -> list[tuple[str, Any]]:
    """The members of a JSON object in the order the server reads them (its JSON maps are
    sorted by key), refusing an unknown field where the server meets it."""
    if not isinstance(v, Mapping):
        raise SceneError(path, f"invalid type: {_type_name(v)}, expected struct {what}")
    items = sorted(v.items())
    out = []
    for k, x in items:
        if k not in fields:
            if len(fields) == 1:
                expected = f"`{fields[0]}`"
            elif len(fields) == 2:
                expected = f"`{fields[0]}` or `{fields[1]}`"
            else:
                expected = "one of " + ", ".join(f"`{f}`" for f in fields)
            raise SceneError(_join(path, k), f"unknown field `{k}`, expected {expected}")
        out.append((k, x))
    return out


def _join(path: str, key: str) -> str:
    return f"{path}.{key}" if path else key


def _array(path: str, v: Any, n: int) -> list[np.float32]:
    if not isinstance(v, (list, tuple)):
        raise SceneError(path, f"invalid type: {_type_name(v)}, expected an array of length {n}")
    out = [_number(f"{path}[{i}]", x) for i, x in enumerate(v)]
    if len(out) != n:
        raise SceneError(path, f"invalid length {len(out)}, expected an array of length {n}")
    return out


def _range(field: str, v: np.float32, lo: float, hi: float) -> None:
    if not math.isfinite(v):
        raise SceneError(field, f"must be a finite number, got {_fmt(v)}")
    if v < _f32(lo) or v > _f32(hi):
        raise SceneError(field, f"{_fmt(v)} is out of range [{_fmt(lo)}, {_fmt(hi)}]")


def _open_lo(field: str, v: np.float32, lo: float, hi: float) -> None:
    _range(field, v, lo, hi)
    if v <= _f32(lo):
        raise SceneError(field, f"{_fmt(v)} must be greater than {_fmt(lo)} (and at most {_fmt(hi)})")


def _parse(scene: Any) -> dict[str, Any]:
    """Type checks (the server's deserialization) and the scene with defaults filled in."""
    out = copy.deepcopy(DEFAULTS)
    for key, value in _object("", scene, _SCENE_FIELDS, "Scene"):
        if key == "camera":
            for k, x in _object("camera", value, _CAMERA_FIELDS, "Camera"):
                if k == "target":
                    out["camera"][k] = _array("camera.target", x, 3)
                else:
                    out["camera"][k] = _number(f"camera.{k}", x)
        elif key == "lights":
            if not isinstance(value, (list, tuple)):
                raise SceneError("lights", f"invalid type: {_type_name(value)}, expected a sequence")
            lights = []
            for i, light in enumerate(value):
                p = f"lights[{i}]"
                d = copy.deepcopy(DEFAULTS["lights"][0])
                for k, x in _object(p, light, _LIGHT_FIELDS, "Light"):
                    if k == "type":
                        if x not in ("directional", "point"):
                            got = f"`{x}`" if isinstance(x, str) else _type_name(x)
                            raise SceneError(
                                f"{p}.type",
                                f"unknown variant {got}, expected `directional` or `point`"
                                if isinstance(x, str)
                                else f"invalid type: {got}, expected `directional` or `point`",
                            )
                        d[k] = x
                    elif k == "color":
                        d[k] = _array(f"{p}.color", x, 3)
                    else:
                        d[k] = _number(f"{p}.{k}", x)
                lights.append(d)
            out["lights"] = lights
        elif key == "transfer_functions":
            if value is None:
                continue
            if not isinstance(value, Mapping):
                raise SceneError(
                    "transfer_functions", f"invalid type: {_type_name(value)}, expected a map"
                )
            tfs = {}
            for name in sorted(value):  # the server keeps them in a sorted map
                p = f"transfer_functions.{name}"
                tf = value[name]
                if not isinstance(tf, Mapping):
                    raise SceneError(p, f"invalid type: {_type_name(tf)}, expected struct TransferFunction")
                for k in tf:
                    if k != "points":
                        raise SceneError(f"{p}.{k}", f"unknown field `{k}`, expected `points`")
                if "points" not in tf:
                    raise SceneError(p, "missing field `points`")
                pts = tf["points"]
                if not isinstance(pts, (list, tuple)):
                    raise SceneError(f"{p}.points", f"invalid type: {_type_name(pts)}, expected a sequence")
                tfs[name] = {"points": [_array(f"{p}.points[{j}]", q, 5) for j, q in enumerate(pts)]}
            out["transfer_functions"] = tfs
        elif key == "ambient":
            out["ambient"] = _number("ambient", value)
        elif key == "background":
            out["background"] = _array("background", value, 3)
        elif key == "shading":
            for k, x in _object("shading", value, _SHADING_FIELDS, "Shading"):
                out["shading"][k] = _number(f"shading.{k}", x)
        elif key == "quality":
            for k, x in _object("quality", value, _QUALITY_FIELDS, "Quality"):
                if k == "layers":
                    if isinstance(x, bool) or not isinstance(x, int):
                        raise SceneError("quality.layers", f"invalid type: {_type_name(x)}, expected u32")
                    if x < 0 or x > 0xFFFFFFFF:
                        raise SceneError("quality.layers", f"invalid value: integer `{x}`, expected u32")
                    out["quality"][k] = x
                elif k == "entry_points":
                    if x not in ("exact", "paper"):
                        raise SceneError(
                            "quality.entry_points",
                            f"unknown variant `{x}`, expected `exact` or `paper`"
                            if isinstance(x, str)
                            else f"invalid type: {_type_name(x)}, expected `exact` or `paper`",
                        )
                    out["quality"][k] = x
                elif k in ("light_classification", "vis_classification"):
                    if x not in ("pre", "post"):
                        raise SceneError(
                            f"quality.{k}",
                            f"unknown variant `{x}`, expected `pre` or `post`"
                            if isinstance(x, str)
                            else f"invalid type: {_type_name(x)}, expected `pre` or `post`",
                        )
                    out["quality"][k] = x
                else:
                    out["quality"][k] = _number(f"quality.{k}", x)
        elif key == "clip":
            out["clip"] = _parse_clip(value)
    return out


def _parse_clip(value: Any) -> dict[str, Any]:
    out = copy.deepcopy(NO_CLIP)
    for k, x in _object("clip", value, _CLIP_FIELDS, "Clip"):
        if k == "box":
            if not isinstance(x, (list, tuple)):
                raise SceneError("clip.box", f"invalid type: {_type_name(x)}, expected an array of length 2")
            rows = [_array(f"clip.box[{i}]", r, 3) for i, r in enumerate(x)]
            if len(rows) != 2:
                raise SceneError("clip.box", f"invalid length {len(rows)}, expected an array of length 2")
            out["box"] = rows
        else:
            if not isinstance(x, (list, tuple)):
                raise SceneError("clip.planes", f"invalid type: {_type_name(x)}, expected a sequence")
            planes = []
            for i, plane in enumerate(x):
                p = f"clip.planes[{i}]"
                got = dict(_object(p, plane, _PLANE_FIELDS, "ClipPlane"))
                d: dict[str, Any] = {}
                for f in _PLANE_FIELDS:
                    if f in got:
                        d[f] = _array(f"{p}.normal", got[f], 3) if f == "normal" else _number(f"{p}.offset", got[f])
                for f in _PLANE_FIELDS:
                    if f not in d:
                        raise SceneError(p, f"missing field `{f}`")
                planes.append(d)
            out["planes"] = planes
    return out


def _check(s: dict[str, Any]) -> None:
    """Finite numbers and ranges, in the server's order."""
    c = s["camera"]
    _range("camera.azimuth_deg", c["azimuth_deg"], -36000.0, 36000.0)
    _range("camera.elevation_deg", c["elevation_deg"], -90.0, 90.0)
    _open_lo("camera.distance", c["distance"], 0.0, 1000.0)
    _range("camera.fov_y_deg", c["fov_y_deg"], 0.0, 160.0)
    for i, t in enumerate(c["target"]):
        if not math.isfinite(t):
            raise SceneError(f"camera.target[{i}]", f"must be a finite number, got {t}")
    length = math.sqrt(sum(t * t for t in c["target"]))
    if length > MAX_TARGET_RADII:
        raise SceneError(
            "camera.target", f"{length} radii from the volume centre, at most {MAX_TARGET_RADII:g}"
        )
    if len(s["lights"]) > MAX_LIGHTS:
        raise SceneError("lights", f"{len(s['lights'])} lights, at most {MAX_LIGHTS}")
    for i, light in enumerate(s["lights"]):
        p = f"lights[{i}]"
        _range(f"{p}.azimuth_deg", light["azimuth_deg"], -36000.0, 36000.0)
        _range(f"{p}.elevation_deg", light["elevation_deg"], -90.0, 90.0)
        _open_lo(f"{p}.distance", light["distance"], 0.0, 1000.0)
        for j, v in enumerate(light["color"]):
            _range(f"{p}.color[{j}]", v, 0.0, 1.0)
        _range(f"{p}.intensity", light["intensity"], 0.0, 1000.0)
    for name, tf in (s.get("transfer_functions") or {}).items():
        f = f"transfer_functions.{name}.points"
        pts = tf["points"]
        if not pts:
            raise SceneError(f, "needs at least one point [value, r, g, b, alpha]")
        if len(pts) > MAX_TF_POINTS:
            raise SceneError(f, f"{len(pts)} points, at most {MAX_TF_POINTS}")
        prev = -math.inf
        for j, q in enumerate(pts):
            for k, v in enumerate(q):
                _range(f"{f}[{j}][{k}]", v, 0.0, 1.0)
            if q[0] < prev:
                raise SceneError(f"{f}[{j}][0]", f"values must not decrease: {_fmt(q[0])} after {_fmt(prev)}")
            prev = q[0]
    _range("ambient", s["ambient"], 0.0, 10.0)
    for j, v in enumerate(s["background"]):
        _range(f"background[{j}]", v, 0.0, 1.0)
    _range("shading.phase_g", s["shading"]["phase_g"], -0.99, 0.99)
    _range("shading.gradient_shading", s["shading"]["gradient_shading"], 0.0, 1.0)
    q = s["quality"]
    _range("quality.step_voxels", q["step_voxels"], 0.05, 16.0)
    if q["layers"] not in ALLOWED_LAYERS:
        raise SceneError("quality.layers", f"{q['layers']} is not one of [{', '.join(map(str, ALLOWED_LAYERS))}]")
    _range("quality.light_oversampling", q["light_oversampling"], 0.25, 4.0)
    _check_clip(s.get("clip", NO_CLIP))


def _check_clip(c: dict[str, Any]) -> None:
    """``Clip::validate`` (server/src/render/clip.rs), in its order."""
    for ci, corner in enumerate(c["box"]):
        for i, v in enumerate(corner):
            field = f"clip.box[{ci}][{i}]"
            if not math.isfinite(v):
                raise SceneError(field, f"must be a finite number, got {_fmt(v)}")
            if v < 0 or v > 1:
                raise SceneError(field, f"{_fmt(v)} is out of range [0, 1] (a fraction of the volume box)")
    for i, axis in enumerate("xyz"):
        lo, hi = c["box"][0][i], c["box"][1][i]
        if lo >= hi:
            raise SceneError(f"clip.box[0][{i}]", f"the box is empty along {axis}: {_fmt(lo)} is not less than {_fmt(hi)}")
    if len(c["planes"]) > MAX_CLIP_PLANES:
        raise SceneError("clip.planes", f"{len(c['planes'])} planes, at most {MAX_CLIP_PLANES}")
    for p, plane in enumerate(c["planes"]):
        for i, v in enumerate(plane["normal"]):
            if not math.isfinite(v):
                raise SceneError(f"clip.planes[{p}].normal[{i}]", f"must be a finite number, got {_fmt(v)}")
        n = [float(v) for v in plane["normal"]]
        length = float(np.float32(math.sqrt(sum(float(np.float32(v * v)) for v in n))))
        if not (length >= 1e-6 and math.isfinite(length)):
            raise SceneError(f"clip.planes[{p}].normal", "must not be the zero vector")
        d = plane["offset"]
        if not math.isfinite(d) or abs(d) > 1000:
            raise SceneError(f"clip.planes[{p}].offset", f"{_fmt(d)} must be a finite number in [-1000, 1000]")


def merge(base: Any, patch: Any) -> Any:
    """JSON merge patch (RFC 7386), as the server applies partial scenes: objects merge key by
    key, ``None`` removes a key (it goes back to its default), anything else replaces,
    arrays included (so ``lights`` is always sent whole). Neither argument is changed."""
    if not isinstance(patch, Mapping):
        return copy.deepcopy(patch)
    out = dict(base) if isinstance(base, Mapping) else {}
    for k, v in patch.items():
        if v is None:
            out.pop(k, None)
        else:
            out[k] = merge(out.get(k), v)
    return out


class Scene(dict):  # type: ignore[type-arg]
    """A scene as a ``dict`` (send it as it is), with helpers to build, check, merge and store it.

    >>> s = Scene.build(camera=camera(azimuth_deg=60), lights=[directional_light(), point_light(120, 10)])
    >>> s.validate(modalities=["CT", "MRI", "vessels", "labels"])
    >>> s.save("figure.json")
    """

    @classmethod
    def build(
        cls,
        *,
        camera: Mapping[str, Any] | None = None,
        lights: Iterable[Mapping[str, Any]] | None = None,
        transfer_functions: Mapping[str, Any] | None = None,
        ambient: float | None = None,
        background: Sequence[float] | None = None,
        shading: Mapping[str, Any] | None = None,
        quality: Mapping[str, Any] | None = None,
        clip: Mapping[str, Any] | None = None,
        validate: bool = True,
    ) -> Scene:
        """A scene of the given parts (the others left out: the server's defaults, or the
        volume's default scene when it is sent as a partial scene). A transfer function may be
        given as its list of points. Checked with :meth:`validate` unless ``validate=False``."""
        s = cls()
        if camera is not None:
            s["camera"] = dict(camera)
        if lights is not None:
            s["lights"] = [dict(light) for light in lights]
        if transfer_functions is not None:
            s["transfer_functions"] = {
                name: (dict(tf) if isinstance(tf, Mapping) else transfer_function(tf))
                for name, tf in transfer_functions.items()
            }
        if ambient is not None:
            s["ambient"] = ambient
        if background is not None:
            s["background"] = list(background)
        if shading is not None:
            s["shading"] = dict(shading)
        if quality is not None:
            s["quality"] = dict(quality)
        if clip is not None:
            s["clip"] = copy.deepcopy(dict(clip))
        if validate:
            s.validate()
        return s

    def validate(self, modalities: Sequence[str] | None = None) -> None:
        """Raises :class:`SceneError` where the server would refuse this scene as a whole
        scene. With ``modalities`` (a volume's names, e.g. from ``Client.volume``), transfer
        functions must name modalities of the volume."""
        validate(self, modalities)

    def normalized(self) -> Scene:
        """The full scene the server renders: every default filled in, numbers as ``float``."""
        out = _plain(_parse(self))
        if out.get("clip") == NO_CLIP:
            del out["clip"]  # as the server writes a scene that clips nothing
        return Scene(out)

    def merged(self, patch: Mapping[str, Any]) -> Scene:
        """This scene with a partial scene merged in (RFC 7386; see :func:`merge`)."""
        return Scene(merge(self, patch))

    def with_lights(self, *lights: Mapping[str, Any]) -> Scene:
        """A copy with ``lights`` replaced by ``lights``."""
        s = Scene(copy.deepcopy(dict(self)))
        s["lights"] = [dict(light) for light in lights]
        return s

    @classmethod
    def load(cls, path: str | os.PathLike[str]) -> Scene:
        """Reads a scene file: the viewer's *Export JSON*, ``docs/scene.json``, or one saved by
        :meth:`save`. Raises :class:`SceneError` when it is not a valid scene."""
        text = Path(path).read_text(encoding="utf-8")
        try:
            doc = json.loads(text)
        except json.JSONDecodeError as e:
            raise SceneError("", f"{path}: not JSON: {e}") from None
        if not isinstance(doc, dict):
            raise SceneError("", f"{path}: a scene is a JSON object")
        s = cls(doc)
        s.validate()
        return s

    def save(self, path: str | os.PathLike[str]) -> None:
        """Writes the scene as the viewer exports it (JSON, two-space indent, a final newline),
        all or nothing: a temporary file in the same folder, synced, then renamed."""
        write_atomic(Path(path), (json.dumps(self, indent=2) + "\n").encode())


def validate(scene: Mapping[str, Any], modalities: Sequence[str] | None = None) -> None:
    """Raises :class:`SceneError` where the server would refuse ``scene``; see
    :meth:`Scene.validate`."""
    s = _parse(scene)
    _check(s)
    if modalities is not None:
        names = list(modalities)
        for name in s.get("transfer_functions") or {}:
            if name not in names:
                listed = "[" + ", ".join(json.dumps(n) for n in names) + "]"
                raise SceneError(
                    f"transfer_functions.{name}", f"unknown modality `{name}`; the volume has {listed}"
                )


def _plain(v: Any) -> Any:
    if isinstance(v, np.floating):
        return float(v)  # the f32's exact value, as the server writes it
    if isinstance(v, dict):
        return {k: _plain(x) for k, x in v.items()}
    if isinstance(v, list):
        return [_plain(x) for x in v]
    return v


def camera(
    azimuth_deg: float = 30.0, elevation_deg: float = 20.0, distance: float = 4.0, fov_y_deg: float = 30.0
) -> dict[str, float]:
    """A camera orbiting the volume centre: direction in degrees (azimuth from +x towards +y,
    elevation towards +z), ``distance`` in bounding-sphere radii, ``fov_y_deg`` 0 =
    orthographic."""
    return {"azimuth_deg": azimuth_deg, "elevation_deg": elevation_deg, "distance": distance, "fov_y_deg": fov_y_deg}


def directional_light(
    azimuth_deg: float = -40.0,
    elevation_deg: float = 50.0,
    *,
    color: Sequence[float] = (1.0, 1.0, 1.0),
    intensity: float = 1.0,
) -> dict[str, Any]:
    """A parallel light shining from (azimuth, elevation) towards the centre; linear RGB."""
    return {
        "type": "directional",
        "azimuth_deg": azimuth_deg,
        "elevation_deg": elevation_deg,
        "color": list(color),
        "intensity": intensity,
    }


def point_light(
    azimuth_deg: float = -40.0,
    elevation_deg: float = 50.0,
    distance: float = 3.0,
    *,
    color: Sequence[float] = (1.0, 1.0, 1.0),
    intensity: float = 1.0,
) -> dict[str, Any]:
    """A point light at (azimuth, elevation, distance in radii) around the centre; ``intensity``
    is its value at the volume centre."""
    return {
        "type": "point",
        "azimuth_deg": azimuth_deg,
        "elevation_deg": elevation_deg,
        "distance": distance,
        "color": list(color),
        "intensity": intensity,
    }


def clip(
    box: Sequence[Sequence[float]] = ((0.0, 0.0, 0.0), (1.0, 1.0, 1.0)),
    planes: Iterable[Mapping[str, Any]] = (),
) -> dict[str, Any]:
    """The scene's ``clip``: a crop box ``[[x0, y0, z0], [x1, y1, z1]]`` and clip planes (see
    :func:`clip_plane`), in fractions of the volume's world box (0 = its low corner, 1 = its
    high corner). Every renderer clips view and light rays alike, so what is cut away casts no
    shadow (docs/scene.md, "Clipping")."""
    return {"box": [list(box[0]), list(box[1])], "planes": [dict(p) for p in planes]}


def clip_plane(normal: Sequence[float], offset: float = 0.0) -> dict[str, Any]:
    """A clip plane keeping the points p (in box fractions) with ``normal · (p − 0.5) ≤ offset``:
    ``clip_plane([0, 0, 1])`` keeps the lower half, ``clip_plane([0, 0, -1])`` the upper."""
    return {"normal": list(normal), "offset": offset}


def transfer_function(points: Iterable[Sequence[float]]) -> dict[str, list[list[float]]]:
    """A piecewise-linear transfer function from ``[value, r, g, b, alpha]`` points (values
    non-decreasing in [0, 1]; alpha is the opacity of one step of one reference voxel)."""
    return {"points": [[float(x) for x in p] for p in points]}


def write_atomic(path: Path, data: bytes) -> None:
    """Writes ``data`` to ``path`` all or nothing (temporary file, fsync, rename)."""
    path = Path(path)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.name}.", suffix=".tmp", dir=path.parent or ".")
    try:
        with os.fdopen(fd, "wb") as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        os.replace(tmp, path)
    except BaseException:
        try:
            os.unlink(tmp)
        except FileNotFoundError:
            pass
        raise

"""What a Spot run is told: the robot's address, credentials, the site, the skills' limits.

Credentials never live in the repository, in a record or in a log: they come from the
environment (``BKLVA_SPOT_USERNAME`` / ``BKLVA_SPOT_PASSWORD``) or from a credentials file
outside the repository (``BKLVA_SPOT_CREDENTIALS``, two lines: user name, password), and
the ``Credentials`` object never prints its password (``repr`` and ``str`` hide it).

The site is configuration, not code: a YAML file names places (poses the robot can walk to)
and fixed objects (a table, a box, a cabinet: type, pose, size), in the robot's vision
frame (``docs/spot.md`` shows one per task).
"""

from __future__ import annotations

import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import jsonschema

from bklva.errors import BklvaError
from bklva.outputs import read_bytes, read_yaml
from bklva.tasks import robot_domain

USERNAME_VAR = "BKLVA_SPOT_USERNAME"
PASSWORD_VAR = "BKLVA_SPOT_PASSWORD"
CREDENTIALS_VAR = "BKLVA_SPOT_CREDENTIALS"
CERT_VAR = "BKLVA_SPOT_CERT"  # a robot (or a test) whose certificate is not the SDK's bundled one


class SpotError(BklvaError):
    """The robot refused, could not be reached, or a safety check failed (never carries a secret)."""


@dataclass(frozen=True)
class Credentials:
    username: str
    password: str = field(repr=False)

    def __str__(self) -> str:
        return f"Credentials(username={self.username!r}, password=<hidden>)"

    __repr__ = __str__


def credentials(environ: dict | None = None) -> Credentials:
    """The robot's credentials: the environment first, then the file ``$BKLVA_SPOT_CREDENTIALS``."""
    env = os.environ if environ is None else environ
    user, password = env.get(USERNAME_VAR), env.get(PASSWORD_VAR)
    if user and password:
        return Credentials(user, password)
    path = env.get(CREDENTIALS_VAR)
    if path:
        p = Path(path).expanduser()
        _outside_repository(p)
        try:
            lines = read_bytes(p, "the credentials file", max_bytes=64 * 1024).decode("utf-8").splitlines()
        except UnicodeDecodeError as exc:
            raise SpotError(f"the credentials file is not UTF-8 text (byte {exc.start}); write the user name "
                            "and the password on two lines of UTF-8 text", path=str(p)) from None
        except SpotError:
            raise
        except BklvaError as exc:
            raise SpotError(exc.message, path=exc.path) from None
        lines = [x.strip() for x in lines if x.strip()]
        if len(lines) < 2:
            raise SpotError("the credentials file must hold two lines: the user name, then the password", path=str(p))
        return Credentials(lines[0], lines[1])
    raise SpotError(f"no robot credentials: set {USERNAME_VAR} and {PASSWORD_VAR}, or {CREDENTIALS_VAR} to a file "
                    "outside the repository holding the user name and the password on two lines")


def _outside_repository(p: Path) -> None:
    """A credentials file inside a git checkout could be committed: refuse it."""
    here = p.resolve().parent
    for d in (here, *here.parents):
        if (d / ".git").exists():
            raise SpotError(f"the credentials file is inside the git checkout {d}; keep it outside any repository",
                            path=str(p))


def split_hostname(hostname: str) -> tuple[str, int | None]:
    """``"192.168.80.3"`` -> (host, None: the SDK's port); ``"127.0.0.1:50051"`` -> (host, port)."""
    host, sep, port = hostname.strip().rpartition(":")
    if not sep:
        return hostname.strip(), None
    if not host or not port.isdigit() or not 0 < int(port) < 65536:
        raise SpotError(f"--hostname expects HOST or HOST:PORT, got {hostname!r}")
    return host, int(port)


# -- the site -----------------------------------------------------------------------------

@dataclass(frozen=True)
class Pose2:
    """A pose on the floor in the vision frame: x, y (metres), heading yaw (radians)."""

    x: float
    y: float
    yaw: float = 0.0


@dataclass(frozen=True)
class FixedObject:
    """An object that does not move: its robot-domain type and its box (bottom-face centre, size)."""

    name: str
    type: str
    position: tuple[float, float, float]
    size: tuple[float, float, float]
    description: str = ""

    @property
    def centre(self) -> tuple[float, float, float]:
        x, y, z = self.position
        return (x, y, z + self.size[2] / 2)


@dataclass(frozen=True)
class Camera:
    """A colour image source and the depth source aligned to it (None: no depth)."""

    name: str  # the frame's name in observations; "hand" is the hand camera
    color: str
    depth: str | None = None


DEFAULT_CAMERAS = (
    Camera("hand", "hand_color_image", "hand_depth_in_hand_color_frame"),
    Camera("frontleft", "frontleft_fisheye_image", "frontleft_depth_in_visual_frame"),
    Camera("frontright", "frontright_fisheye_image", "frontright_depth_in_visual_frame"),
)

# Seconds each skill may take before it is stopped and reported as timed out.
DEFAULT_LIMITS = {"walk": 30.0, "arm": 10.0, "grasp": 20.0, "gripper": 5.0, "stand": 10.0, "sit": 10.0,
                  "power": 20.0}


@dataclass(frozen=True)
class Site:
    """Named places and fixed objects of one site, the cameras to read, and the skills' limits."""

    places: dict[str, Pose2] = field(default_factory=dict)
    objects: dict[str, FixedObject] = field(default_factory=dict)
    cameras: tuple[Camera, ...] = DEFAULT_CAMERAS
    limits: dict[str, float] = field(default_factory=lambda: dict(DEFAULT_LIMITS))
    standoff: float = 0.9  # metres between the body and an object it walks up to
    start: str | None = None  # a place to walk to after standing, before the first look
    path: str | None = None
    # The frame of the poses: "start" - the body where the run starts, on the ground (x forward,
    # y left, z up), so a site is surveyed from a marked start spot; "vision" - Spot's vision frame.
    frame: str = "start"


def _numbers(value, n: int, what: str, where: str) -> tuple[float, ...]:
    if not isinstance(value, (list, tuple)) or len(value) != n:
        raise SpotError(f"{what} must be a list of {n} numbers, got {value!r}", path=where)
    try:
        out = tuple(float(v) for v in value)
    except (TypeError, ValueError, OverflowError):
        raise SpotError(f"{what} must be a list of {n} numbers, got {value!r}", path=where) from None
    if not all(math.isfinite(v) for v in out):
        raise SpotError(f"{what} must be finite numbers, got {value!r}", path=where)
    return out


SITE_MAX_BYTES = 1024 * 1024  # a site file names a few places and objects
_NUMBER = {"type": "number"}
_TRIPLE = {"type": "array", "items": _NUMBER, "minItems": 3, "maxItems": 3}
_NAME = {"type": "string", "minLength": 1, "maxLength": 200}
# The site file's schema (JSON Schema, checked with jsonschema on the loaded YAML): each wrong
# shape is one line naming its key, before any value is used.
SITE_SCHEMA = {
    "type": "object",
    "additionalProperties": False,
    "properties": {
        "places": {"type": ["object", "null"], "propertyNames": _NAME, "additionalProperties": {"oneOf": [
            _TRIPLE,
            {"type": "object", "required": ["x", "y"], "additionalProperties": False,
             "properties": {"x": _NUMBER, "y": _NUMBER, "yaw": _NUMBER}}]}},
        "objects": {"type": ["object", "null"], "propertyNames": _NAME, "additionalProperties": {
            "type": "object", "required": ["type", "position", "size"], "additionalProperties": False,
            "properties": {"type": {"type": "string"}, "position": _TRIPLE, "size": _TRIPLE,
                           "description": {"type": "string", "maxLength": 2000}}}},
        "cameras": {"type": ["array", "null"], "minItems": 1, "items": {
            "type": "object", "required": ["name", "color"], "additionalProperties": False,
            "properties": {"name": _NAME, "color": _NAME, "depth": {"type": ["string", "null"]}}}},
        "limits": {"type": ["object", "null"], "propertyNames": {"enum": sorted(DEFAULT_LIMITS)},
                   "additionalProperties": _NUMBER},
        "standoff": _NUMBER,
        "start": {"type": ["string", "null"]},
        "frame": {"enum": ["start", "vision"]},
    },
}


def check_site_schema(doc, where: str) -> None:
    """Raise ``SpotError`` (one line: the key's path and what is wrong) unless ``doc`` fits ``SITE_SCHEMA``."""
    validator = jsonschema.Draft202012Validator(SITE_SCHEMA)
    error = jsonschema.exceptions.best_match(validator.iter_errors(doc))
    if error is None:
        return
    key = "$" + "".join(f"[{p}]" if isinstance(p, int) else f".{p}" for p in error.absolute_path)
    if error.validator == "additionalProperties" and not error.absolute_path:
        message = ("unknown key(s): expected places, objects, cameras, limits, standoff, start, frame; "
                   + _short(error.message))
    elif error.validator == "oneOf" or (len(error.absolute_path) >= 2 and error.absolute_path[0] == "places"):
        key = "$" + "".join(f".{p}" for p in list(error.absolute_path)[:2])
        place = doc["places"][error.absolute_path[1]]
        message = (f"a place must be a list of 3 numbers [x, y, yaw] or a mapping {{x: ..., y: ..., yaw: ...}}, "
                   f"got {_short(repr(place))}")
    elif error.validator == "enum" and error.absolute_path:
        message = (f"{error.absolute_path[-1]} must be {' or '.join(map(str, error.validator_value))}, "
                   f"got {_short(repr(error.instance))}")
    else:
        message = _short(error.message)
    raise SpotError(f"{key}: {message}", path=where)


def _short(text: str, limit: int = 160) -> str:
    text = " ".join(str(text).split())
    return text if len(text) <= limit else text[:limit] + "..."


def load_site(path: str | Path | None) -> Site:
    """Read a site file (YAML): ``places``, ``objects``, optional ``cameras``, ``limits``, ``standoff``, ``start``, ``frame``.

    The file is read with ``bklva.outputs.read_yaml`` (at most ``SITE_MAX_BYTES``, UTF-8,
    aliases bounded) and checked against ``SITE_SCHEMA`` before any value is used.
    """
    if path is None:
        return Site()
    where = str(path)
    try:
        doc = read_yaml(path, "the site file", max_bytes=SITE_MAX_BYTES, max_nodes=100_000)
    except SpotError:
        raise
    except BklvaError as exc:
        raise SpotError(exc.message, path=exc.path, line=exc.line) from None
    doc = {} if doc is None else doc
    if not isinstance(doc, dict):
        raise SpotError(f"a site file is a mapping with places, objects, cameras, limits; got {type(doc).__name__}",
                        path=where)
    check_site_schema(doc, where)
    frame = str(doc.get("frame", "start"))
    places = {}
    for name, p in (doc.get("places") or {}).items():
        if isinstance(p, dict):
            xs = _numbers([p.get("x"), p.get("y"), p.get("yaw", 0.0)], 3, f"place {name}", where)
        else:
            xs = _numbers(p, 3, f"place {name} (x, y, yaw)", where)
        places[str(name)] = Pose2(*xs)
    domain = robot_domain()
    objects = {}
    for name, o in (doc.get("objects") or {}).items():
        typ = str(o.get("type", ""))
        if typ not in domain.types or not domain.is_subtype(typ, "immovable"):
            raise SpotError(f"object {name}: type {_short(repr(typ))} is not a fixed type of the robot domain "
                            "(surface, drawer, receptacle, scale)", path=where)
        objects[str(name)] = FixedObject(str(name), typ, _numbers(o.get("position"), 3, f"object {name} position", where),
                                         _numbers(o.get("size"), 3, f"object {name} size", where),
                                         str(o.get("description", "")))
    cameras = DEFAULT_CAMERAS
    if doc.get("cameras") is not None:
        cameras = tuple(Camera(str(c["name"]), str(c["color"]), None if c.get("depth") is None else str(c["depth"]))
                        for c in doc["cameras"])
    limits = dict(DEFAULT_LIMITS)
    for k, v in (doc.get("limits") or {}).items():
        (sec,) = _numbers([v], 1, f"limit {k}", where)
        if sec <= 0:
            raise SpotError(f"limit {k} must be a number of seconds above 0, got {v!r}", path=where)
        limits[k] = sec
    (standoff,) = _numbers([doc.get("standoff", 0.9)], 1, "standoff", where)
    start = doc.get("start")
    if start is not None and str(start) not in places:
        raise SpotError(f"start {_short(repr(start))} is not one of the places ({', '.join(places) or 'none'})",
                        path=where)
    return Site(places, objects, cameras, limits, standoff, None if start is None else str(start), where, frame)

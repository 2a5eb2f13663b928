"""A scripted pointing server: a stand-in for Molmo that answers from the simulator's segmentation.

This machine has no pointing model's weights, so tests and the detection benchmark
point through this server instead. It is a real OpenAI-compatible HTTP server on
127.0.0.1 (``POST /v1/chat/completions``, ``GET /v1/models``): it reads the prompt
``Point to every <label> in the image.`` and the attached image, and replies in Molmo's
point format (``<points x1=".." y1=".." ... alt="cup">cup</points>``, percent
coordinates). It is *not* a model: it knows where things are because the simulated
environment registers the segmentation of every view it renders (``register``, done by
``FeedingEnv`` on the environment's side of the loop, from the environment's oracle
channel), keyed by the image's pixels. Each object of the asked
label gets one point - a pixel deep inside its mask (the most eroded part, nearest the
mask's centre) - then

* ``jitter``: the point moves by an offset drawn uniformly from a disc of that radius (px);
* ``miss``: with this probability the object gets no point at all;
* ``false_points``: this many points per image at random pixels, each under a random label;
* ``bias``: with this probability an object is missed in every image, whatever the view (a
  model that does not see that one object, while ``miss`` draws afresh per image).

Draws are seeded by (``seed``, image, label), so a rerun gets the same points whatever
the order of the requests: the same image asked again gets the same points, the sticky
error of a model at temperature 0 (the per-image draws are sticky by construction). An
image it was never shown gets "There are none." ``bklva.perception.noise`` parses the one
noise specification these come from.
"""

from __future__ import annotations

import base64
import hashlib
import http.server
import io
import json
import re
import threading
from dataclasses import dataclass

import numpy as np
from PIL import Image

from bklva.errors import BklvaError
from bklva.observation import Masks
from bklva.perception.pointing import POINTING_LABELS

_PROMPT = re.compile(r"point to every (.+?) in the image", re.I)
MIN_PIXELS = 20  # an object covering fewer pixels gets no point (a model would not see it either)


@dataclass(frozen=True)
class ScriptedPointing:
    """How the scripted server errs: pixel jitter (radius), miss rate, false points per image, seed,
    and the probability ``bias`` that an object is missed in every image."""

    jitter: float = 0.0
    miss: float = 0.0
    false_points: int = 0
    seed: int = 0
    bias: float = 0.0

    def __post_init__(self) -> None:
        if not (np.isfinite(self.jitter) and self.jitter >= 0):
            raise BklvaError(f"scripted pointing: jitter must be a number of pixels >= 0, got {self.jitter}")
        if not 0.0 <= self.miss <= 1.0:
            raise BklvaError(f"scripted pointing: miss must be a probability in [0, 1], got {self.miss}")
        if self.false_points < 0:
            raise BklvaError(f"scripted pointing: false points must be >= 0, got {self.false_points}")
        if not 0.0 <= self.bias <= 1.0:
            raise BklvaError(f"scripted pointing: bias must be a probability in [0, 1], got {self.bias}")

    @classmethod
    def parse(cls, spec: str) -> ScriptedPointing:
        """``jitter=10,miss=0.1,false=1,seed=0,bias=0`` (every key optional; an empty spec is exact pointing)."""
        keys = {"jitter": float, "miss": float, "false": int, "seed": int, "bias": float}
        out: dict = {}
        for part in filter(None, (p.strip() for p in (spec or "").split(","))):
            k, eq, v = part.partition("=")
            if not eq or k.strip() not in keys:
                raise BklvaError(f"scripted pointing: {part!r} is not KEY=VALUE with KEY one of "
                                 "jitter, miss, false, seed, bias")
            try:
                out[k.strip()] = keys[k.strip()](v)
            except ValueError:
                raise BklvaError(f"scripted pointing: {k.strip()}={v!r} is not a number") from None
        return cls(out.get("jitter", 0.0), out.get("miss", 0.0), out.get("false", 0), out.get("seed", 0),
                   out.get("bias", 0.0))


def _key(rgb: np.ndarray) -> str:
    a = np.ascontiguousarray(np.asarray(rgb, dtype=np.uint8))
    return hashlib.sha256(a.tobytes() + str(a.shape).encode()).hexdigest()


class ScriptedPointingServer:
    """``ScriptedPointingServer(ScriptedPointing(...))``: ``.base_url``, ``.register(frame, types)``, ``.close()``."""

    def __init__(self, config: ScriptedPointing | None = None, *, labels: dict[str, str] | None = None):
        self.config = config or ScriptedPointing()
        self.labels = dict(labels or POINTING_LABELS)  # world type -> the label a prompt asks for
        self._frames: dict[str, tuple[np.ndarray, tuple[str, ...], dict[str, str]]] = {}
        self._lock = threading.Lock()
        self.requests = 0
        server = self

        class Handler(http.server.BaseHTTPRequestHandler):
            protocol_version = "HTTP/1.1"

            def _send(self, status: int, doc: dict) -> None:
                body = json.dumps(doc).encode()
                self.send_response(status)
                self.send_header("Content-Type", "application/json")
                self.send_header("Content-Length", str(len(body)))
                self.end_headers()
                self.wfile.write(body)

            def do_GET(self) -> None:
                self._send(200, {"object": "list", "data": [{"id": "scripted-pointing", "object": "model"}]})

            def do_POST(self) -> None:
                n = int(self.headers.get("Content-Length") or 0)
                try:
                    req = json.loads(self.rfile.read(n) or b"{}")
                    text = server.answer(req.get("messages") or [])
                except (ValueError, TypeError, KeyError, AttributeError) as exc:
                    self._send(400, {"error": {"message": f"bad request: {exc}", "type": "invalid_request_error"}})
                    return
                self._send(200, {
                    "id": "chatcmpl-scripted", "object": "chat.completion", "created": 0, "model": "scripted-pointing",
                    "choices": [{"index": 0, "message": {"role": "assistant", "content": text}, "finish_reason": "stop"}],
                    "usage": {"prompt_tokens": 0, "completion_tokens": 0, "total_tokens": 0}})

            def log_message(self, *args) -> None:
                pass

        self._httpd = http.server.ThreadingHTTPServer(("127.0.0.1", 0), Handler)
        self._httpd.daemon_threads = True
        self._thread = threading.Thread(target=self._httpd.serve_forever, daemon=True)
        self._thread.start()
        self.base_url = f"http://127.0.0.1:{self._httpd.server_address[1]}/v1"

    def close(self) -> None:
        self._httpd.shutdown()
        self._httpd.server_close()

    def __enter__(self):
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- what the environment tells it ------------------------------------------------------

    def register(self, frame, types: dict[str, str], masks: Masks | None = None) -> None:
        """Remember the segmentation of a frame, keyed by its pixels (``frame.rgb``); ``types``: object
        name -> world type. ``masks``: the view's segmentation (default: the frame's own, for a
        ``bklva.envs.render.RenderedView``)."""
        seg, labels = (frame.segmentation, frame.labels) if masks is None else (masks.segmentation, masks.labels)
        with self._lock:
            self._frames[_key(frame.rgb)] = (np.asarray(seg), tuple(labels), dict(types))
            if len(self._frames) > 4096:
                self._frames.pop(next(iter(self._frames)))

    # -- answering ------------------------------------------------------------------------

    def answer(self, messages: list) -> str:
        self.requests += 1
        text, image = "", None
        for m in messages:
            content = m.get("content")
            parts = content if isinstance(content, list) else [{"type": "text", "text": content or ""}]
            for p in parts:
                if p.get("type") == "text":
                    text += p.get("text", "")
                elif p.get("type") == "image_url":
                    image = p["image_url"]["url"]
        m = _PROMPT.search(text)
        if m is None or image is None:
            return "I can only point: ask 'Point to every ... in the image.' with an image."
        label = m.group(1).strip().lower()
        rgb = np.asarray(Image.open(io.BytesIO(base64.b64decode(image.split(",", 1)[1]))).convert("RGB"))
        key = _key(rgb)
        with self._lock:
            entry = self._frames.get(key)
        if entry is None:
            return "There are none."
        seg, labels, types = entry
        h, w = seg.shape
        cfg = self.config
        points = []
        wanted = [i for i, n in enumerate(labels) if n and self.labels.get(types.get(n, "")) == label]
        seed = int(key[:12], 16)
        for i in wanted:
            rng = np.random.default_rng([cfg.seed, seed, i, sum(map(ord, label))])
            rows, cols = np.nonzero(seg == i)
            if rows.size < MIN_PIXELS:
                continue
            if cfg.miss and rng.random() < cfg.miss:
                continue
            if cfg.bias and _unit(cfg.seed, "bias", labels[i]) < cfg.bias:
                continue  # this object is missed in every image (drawn once per object, not per image)
            v, u = _interior(seg == i, rows, cols)
            if cfg.jitter:
                a, r = rng.uniform(0, 2 * np.pi), cfg.jitter * np.sqrt(rng.random())
                u, v = u + r * np.cos(a), v + r * np.sin(a)
            points.append((min(max(u, 0.0), w - 1.0), min(max(v, 0.0), h - 1.0)))
        if cfg.false_points:
            rng = np.random.default_rng([cfg.seed, seed, 10**6])
            kinds = sorted(set(self.labels.values()))
            for _ in range(cfg.false_points):
                lab = kinds[int(rng.integers(len(kinds)))]
                u, v = float(rng.uniform(0, w - 1)), float(rng.uniform(0, h - 1))
                if lab == label:
                    points.append((u, v))
        if not points:
            return "There are none."
        pct = [(100.0 * u / (w - 1), 100.0 * v / (h - 1)) for u, v in points]
        if len(pct) == 1:
            return f'<point x="{pct[0][0]:.1f}" y="{pct[0][1]:.1f}" alt="{label}">{label}</point>'
        attrs = " ".join(f'x{k}="{x:.1f}" y{k}="{y:.1f}"' for k, (x, y) in enumerate(pct, 1))
        return f'<points {attrs} alt="{label}">{label}</points>'


def _unit(*parts) -> float:
    """A uniform draw in [0, 1) that is a function of ``parts`` only (the same object, the same draw)."""
    h = hashlib.sha256("\x1f".join(map(str, parts)).encode()).digest()
    return int.from_bytes(h[:8], "big") / 2.0 ** 64


def _interior(mask: np.ndarray, rows: np.ndarray, cols: np.ndarray) -> tuple[float, float]:
    """A pixel deep inside the mask (as a pointing model points at an object, not at its edge): the
    pixel nearest the centre among those that survive the most 4-neighbour erosions."""
    core = mask
    while True:
        shrunk = core.copy()
        shrunk[1:, :] &= core[:-1, :]
        shrunk[:-1, :] &= core[1:, :]
        shrunk[:, 1:] &= core[:, :-1]
        shrunk[:, :-1] &= core[:, 1:]
        shrunk[0, :] = shrunk[-1, :] = False
        shrunk[:, 0] = shrunk[:, -1] = False
        if not shrunk.any():
            break
        core = shrunk
    r, c = np.nonzero(core)
    r0, c0 = np.median(rows), np.median(cols)
    j = int(np.argmin((r - r0) ** 2 + (c - c0) ** 2))
    return float(r[j]), float(c[j])


class FeedingEnv:
    """The environment side of the scripted server: registers the segmentation of every view an environment renders.

    Wraps ``RobotEnv`` or ``RiseEnv`` (an environment with an oracle channel); each observation's
    frames are registered with the channel's masks of the same camera. Everything else passes
    through; the agent sees only ``reset`` and ``step``'s observations (and ``resolve``), as before.
    """

    def __init__(self, env, server: ScriptedPointingServer):
        self._env = env
        self._server = server

    def __getattr__(self, name):
        return getattr(self._env, name)

    def _types(self) -> dict[str, str]:
        world = getattr(self._env, "world", None)
        if world is not None:
            return world.types
        return dict(self._env.dataset.types)

    def _feed(self, obs):
        view = self._env.oracle_channel().view
        masks = {m.camera: m for m in view.masks} if view is not None else {}
        types = self._types()
        for frame in obs.cameras:
            if frame.name in masks:
                self._server.register(frame, types, masks[frame.name])
        return obs

    def reset(self, *, seed=None):
        return self._feed(self._env.reset(seed=seed))

    def step(self, action):
        obs, info = self._env.step(action)
        return self._feed(obs), info

    def resolve(self, referents):
        return self._env.resolve(referents)

    def oracle_channel(self):
        return self._env.oracle_channel()

"""Object pointing in Molmo's format, masks, and localisation in the world frame.

Molmo answers "point to ..." with ``<point x="61.5" y="40.2" alt="cup">cup</point>`` or
``<points x1=".." y1=".." x2=".." y2=".." alt="cups">cups</points>``, coordinates in
percent of the image width and height. ``parse_points`` reads both. A pointer asks an
OpenAI-compatible endpoint that serves Molmo (vLLM does) or, with the ``molmo`` extra,
runs it in-process through Hugging Face ``transformers``. A mask comes from SAM (the
``sam`` extra) or, without it, from a stated fallback: the pixels around the point whose
depth lies within 3 cm of the point's. Depth back-projection through the camera's
intrinsics and pose puts the object in the global frame, for the agent's data
association.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from bklva.envs.base import CameraFrame, Observation
from bklva.errors import BklvaError, ModelError
from bklva.models.types import ChatModel
from bklva.perception.base import Detection
from bklva.perception.geometry import mask_position

_ATTR = re.compile(r'(\w+)\s*=\s*"([^"]*)"')
_TAG = re.compile(r"<(points?)\b([^>]*)>(.*?)</\1>", re.S | re.I)


@dataclass(frozen=True)
class Point:
    label: str
    u: float  # pixel column
    v: float  # pixel row


def parse_points(text: str, width: int, height: int) -> list[Point]:
    """Every point in a Molmo reply, in pixels; malformed tags are skipped, never raised on."""
    out = []
    for tag, attrs, inner in _TAG.findall(text or ""):
        a = {k.lower(): v for k, v in _ATTR.findall(attrs)}
        label = (inner.strip() or a.get("alt", "")).strip()
        pairs = []
        if tag.lower() == "point":
            pairs.append((a.get("x"), a.get("y")))
        else:
            k = 1
            while f"x{k}" in a and f"y{k}" in a:
                pairs.append((a[f"x{k}"], a[f"y{k}"]))
                k += 1
        for x, y in pairs:
            try:
                px, py = float(x), float(y)
            except (TypeError, ValueError):
                continue
            if 0.0 <= px <= 100.0 and 0.0 <= py <= 100.0:
                out.append(Point(label, px / 100.0 * (width - 1), py / 100.0 * (height - 1)))
    return out


def depth_window_mask(frame: CameraFrame, u: float, v: float, radius: int = 12, tolerance: float = 0.03) -> np.ndarray:
    """Fallback mask without SAM: pixels near the point at about the point's depth."""
    h, w = frame.depth.shape
    r0, c0 = int(round(v)), int(round(u))
    mask = np.zeros((h, w), dtype=bool)
    if not (0 <= r0 < h and 0 <= c0 < w):
        return mask
    d0 = frame.depth[r0, c0]
    rs, cs = slice(max(0, r0 - radius), min(h, r0 + radius + 1)), slice(max(0, c0 - radius), min(w, c0 + radius + 1))
    mask[rs, cs] = np.abs(frame.depth[rs, cs] - d0) <= tolerance
    return mask


class SamMasker:
    """Masks from SAM through ``transformers`` (optional extra ``sam``; weights must be on disk)."""

    def __init__(self, model_path: str):
        try:
            import torch  # noqa: F401
            from transformers import SamModel, SamProcessor
        except ImportError:
            raise BklvaError("SAM needs the 'sam' extra: pip install 'bklva[sam]'") from None
        self.processor = SamProcessor.from_pretrained(model_path, local_files_only=True)
        self.model = SamModel.from_pretrained(model_path, local_files_only=True)

    def __call__(self, frame: CameraFrame, u: float, v: float) -> np.ndarray:
        import torch

        inputs = self.processor(frame.rgb, input_points=[[[u, v]]], return_tensors="pt")
        with torch.no_grad():
            out = self.model(**inputs)
        masks = self.processor.image_processor.post_process_masks(
            out.pred_masks, inputs["original_sizes"], inputs["reshaped_input_sizes"])
        best = int(out.iou_scores[0, 0].argmax())
        return masks[0][0, best].numpy().astype(bool)


class MolmoPointer:
    """Detections by pointing: one question per object kind and camera, to a Molmo endpoint."""

    def __init__(self, model: ChatModel, kinds: dict[str, str], *, masker=None, camera: str | None = None):
        self.model = model
        self.kinds = kinds  # object type -> what to point at, e.g. {"cup": "cup"}
        self.masker = masker or depth_window_mask
        self.camera = camera  # only this camera; None: every camera

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        from bklva.perception.vlm import image_data_url

        out: list[Detection] = []
        for frame in observation.cameras:
            if self.camera is not None and frame.name != self.camera:
                continue
            url = image_data_url(frame.rgb)
            h, w = frame.depth.shape
            for typ, label in sorted(self.kinds.items()):
                messages = [{"role": "user", "content": [
                    {"type": "text", "text": f"Point to every {label} in the image."},
                    {"type": "image_url", "image_url": {"url": url}}]}]
                try:
                    reply = self.model.chat(messages, temperature=0.0, max_tokens=256).text
                except ModelError:
                    continue
                for k, p in enumerate(parse_points(reply, w, h), 1):
                    pos = mask_position(frame, self.masker(frame, p.u, p.v))
                    out.append(Detection(f"{typ}@{frame.name}{k}", typ, label,
                                         None if pos is None else tuple(round(float(x), 3) for x in pos)))
        return tuple(out)


class TransformersMolmo:
    """Molmo in-process through ``transformers`` (optional extra ``molmo``), as a ChatModel.

    Weights are read from ``model_path`` on disk only (``local_files_only``): nothing is
    downloaded at run time. Only what ``MolmoPointer`` sends is supported: one user turn
    with a text part and one image.
    """

    def __init__(self, model_path: str, *, max_new_tokens: int = 200):
        try:
            import torch  # noqa: F401
            from transformers import AutoModelForCausalLM, AutoProcessor
        except ImportError:
            raise BklvaError("in-process Molmo needs the 'molmo' extra: pip install 'bklva[molmo]'") from None
        from bklva.models.types import Accounting

        self.processor = AutoProcessor.from_pretrained(model_path, trust_remote_code=True, local_files_only=True)
        self.model = AutoModelForCausalLM.from_pretrained(model_path, trust_remote_code=True, local_files_only=True)
        self.max_new_tokens = max_new_tokens
        self.accounting = Accounting()

    def chat(self, messages, *, temperature=None, max_tokens=None, json_schema=None, sample=0):
        import base64
        import io
        import time

        from PIL import Image
        from transformers import GenerationConfig

        from bklva.models.types import ChatResult

        parts = messages[-1]["content"]
        text = next(p["text"] for p in parts if p["type"] == "text")
        url = next(p["image_url"]["url"] for p in parts if p["type"] == "image_url")
        image = Image.open(io.BytesIO(base64.b64decode(url.split(",", 1)[1]))).convert("RGB")
        start = time.perf_counter()
        inputs = self.processor.process(images=[image], text=text)
        inputs = {k: v.unsqueeze(0) for k, v in inputs.items()}
        out = self.model.generate_from_batch(
            inputs, GenerationConfig(max_new_tokens=max_tokens or self.max_new_tokens, stop_strings="<|endoftext|>"),
            tokenizer=self.processor.tokenizer)
        n_in = inputs["input_ids"].size(1)
        reply = self.processor.tokenizer.decode(out[0, n_in:], skip_special_tokens=True)
        r = ChatResult(reply, False, n_in, int(out.size(1) - n_in), time.perf_counter() - start)
        self.accounting.add(r)
        return r

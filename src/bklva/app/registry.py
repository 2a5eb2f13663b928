"""What bklva runs with, by name: perceivers, detectors, models and methods, built from plain values.

``bklva run``, ``bklva eval``, the benchmarks and library users build them here, so that one
set of options means the same thing everywhere:

- ``ModelOptions``: an OpenAI-compatible model server (``build_model``);
- ``Perception``: which perceiver (``oracle``, ``vlm``) and where its objects come from
  (``detector``: the simulator's masks, or a pointing model: a server, Molmo in-process,
  or bklva's scripted pointing server); ``build_perception`` makes the perceiver and the
  scripted server (if any) that the episode's environment must show its frames;
- ``METHODS``: the bklva agent with either perceiver, and the baselines (``build_policy``).
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from bklva.baselines.policies import CaptionLLM, LabelLLM, RandomPolicy, VLMEndToEnd
from bklva.errors import BklvaError
from bklva.limits import check_fields
from bklva.models.client import OpenAIChat
from bklva.envs.pointing_server import ScriptedPointing, ScriptedPointingServer
from bklva.belief.objects import ExistenceModel
from bklva.models.types import ModelConfig
from bklva.perception.oracle import MaskDetector, NoiseModel, OraclePerceiver
from bklva.perception.pointing import PointingDetector, SamMasker, TransformersMolmo
from bklva.perception.vlm import VLMConfig, VLMPerceiver

PERCEIVERS = ("oracle", "vlm")
DETECTORS = ("model", "oracle")

AGENT_METHODS = ("bklva", "bklva-vlm")  # the bklva agent, with the oracle and with the VLM perceiver
ORACLE_METHODS = ("bklva", "random")
MODEL_METHODS = ("bklva-vlm", "vlm-e2e", "caption-llm", "label-llm")
METHODS = ORACLE_METHODS + MODEL_METHODS
METHOD_TITLES = {
    "random": "Random", "vlm-e2e": "VLM End-to-End", "caption-llm": "VLM (Captioning) + LLM",
    "label-llm": "VLM (Labeling) + LLM", "bklva": "bklva (oracle perceiver)", "bklva-vlm": "bklva (VLM perceiver)",
}


@dataclass(frozen=True)
class ModelOptions:
    """An OpenAI-compatible model: its name, server (None: ``$OPENAI_BASE_URL``), timeout and cache."""

    model: str | None = None
    base_url: str | None = None
    timeout: float = 60.0
    cache_dir: str | None = None

    def __post_init__(self) -> None:
        check_fields(self, {"timeout": "model_timeout"})


@dataclass(frozen=True)
class Perception:
    """How the agent perceives: the perceiver, where its objects come from, how the VLM is asked.

    ``detector`` None is the perceiver's default: the pointing model with ``vlm`` (or with any
    pointing option), the simulator's masks with ``oracle``. The pointing model is, first found:
    Molmo in-process (``pointer_path``), bklva's scripted pointing server (``scripted_pointing``,
    ``jitter=PX,miss=P,false=N,seed=S``), a server (``pointer_url`` / ``pointer_model``, defaults
    the model's), else the VLM itself. ``sam_path`` masks each point with SAM.
    """

    perceiver: str = "oracle"
    detector: str | None = None
    pointer_url: str | None = None
    pointer_model: str | None = None
    pointer_path: str | None = None
    sam_path: str | None = None
    scripted_pointing: str | None = None
    samples: int = 3
    send_images: bool = True
    render: bool = True

    @property
    def pointing(self) -> bool:
        """Whether a pointing option is given."""
        return bool(self.scripted_pointing is not None or self.pointer_url or self.pointer_path or self.pointer_model)

    @property
    def detector_kind(self) -> str:
        return self.detector or ("model" if self.perceiver == "vlm" or self.pointing else "oracle")


def check_perception(p: Perception) -> None:
    """Raise a BklvaError for options that do not go together (before anything is built)."""
    if p.perceiver not in PERCEIVERS:
        raise BklvaError(f"unknown perceiver {p.perceiver!r}; perceivers: {', '.join(PERCEIVERS)}")
    if p.detector is not None and p.detector not in DETECTORS:
        raise BklvaError(f"unknown detector {p.detector!r}; detectors: {', '.join(DETECTORS)}")
    if p.detector_kind == "oracle":
        if p.scripted_pointing is not None or p.pointer_url or p.pointer_path or p.sam_path:
            raise BklvaError("--detector oracle takes objects from the simulator's masks: "
                             "drop --scripted-pointing / --pointer-url / --pointer-path / --sam-path")
    elif not p.render:
        raise BklvaError("the model detector points at images: drop --no-render (or use --detector oracle)")
    if p.scripted_pointing is not None and not p.pointer_path:
        ScriptedPointing.parse(p.scripted_pointing)  # a bad spec is an error before any episode


def build_model(options: ModelOptions, name: str | None = None) -> OpenAIChat:
    """The OpenAI-compatible client of ``options`` (for model ``name``, default ``options.model``)."""
    name = name or options.model
    if not name:
        raise BklvaError("this needs a model: --model NAME (and --base-url URL for a local server)")
    return OpenAIChat(ModelConfig(model=name, base_url=options.base_url, timeout=options.timeout,
                                  cache_dir=options.cache_dir))


def build_detector(p: Perception, models: ModelOptions, model=None):
    """``(detector, scripted server)``: the detector ``p`` asks for (None: the perceiver's own, the
    simulator's masks) and the scripted pointing server it points through (None if it does not).

    ``model`` is the VLM, which points itself when no other pointing model is named."""
    check_perception(p)
    if p.detector_kind == "oracle":
        return (MaskDetector() if p.perceiver == "vlm" else None), None
    server = None
    if p.pointer_path:
        pointer = TransformersMolmo(p.pointer_path)
    elif p.scripted_pointing is not None:
        server = ScriptedPointingServer(ScriptedPointing.parse(p.scripted_pointing))
        pointer = OpenAIChat(ModelConfig(model="scripted-pointing", base_url=server.base_url, api_key="none",
                                         timeout=models.timeout), use_cache=False)
    elif p.pointer_url or p.pointer_model:
        pointer = OpenAIChat(ModelConfig(model=p.pointer_model or models.model or "molmo",
                                         base_url=p.pointer_url or models.base_url, timeout=models.timeout))
    elif model is not None:
        pointer = model
    else:
        raise BklvaError("the model detector needs a pointing model: --pointer-url URL [--pointer-model NAME], "
                         "--pointer-path DIR, or --scripted-pointing SPEC")
    masker = SamMasker(p.sam_path) if p.sam_path else None
    detector = PointingDetector(pointer, masker=masker)
    if server is not None:  # the scripted server states its rates: the agent weighs its points by them
        detector.existence = ExistenceModel.for_pointing(server.config.miss, server.config.false_points)
    return detector, server


def build_perceiver(p: Perception, model, detector, noise: NoiseModel):
    """The perceiver of ``p``: a VLM perceiver asking ``model``, or the oracle with ``noise``;
    None where the episode's default (the oracle with the simulator's masks) is it."""
    if p.perceiver == "vlm":
        return VLMPerceiver(model, config=VLMConfig(samples=p.samples, send_images=p.send_images), detector=detector)
    if detector is not None:
        return OraclePerceiver(noise, detector=detector)
    return None


def build_perception(p: Perception, models: ModelOptions, noise: NoiseModel, model=None):
    """``(perceiver, scripted server)`` for an episode: ``build_detector`` then ``build_perceiver``.

    With ``perceiver="vlm"`` and no ``model`` given, the model of ``models`` is built. Hand the
    server (if any) to ``run_task(pointing_server=...)`` and close it after the episode."""
    check_perception(p)
    if p.perceiver == "vlm" and model is None:
        model = build_model(models)
    detector, server = build_detector(p, models, model)
    return build_perceiver(p, model, detector, noise), server


def agent_perception(method: str, p: Perception) -> Perception:
    """``p`` for one of the bklva agent's methods: ``bklva`` perceives with the oracle, ``bklva-vlm`` with the VLM."""
    if method not in AGENT_METHODS:
        raise BklvaError(f"method {method!r} is not the bklva agent's ({', '.join(AGENT_METHODS)})")
    return replace(p, perceiver="vlm" if method == "bklva-vlm" else "oracle")


def build_policy(method: str, spec, vlm=None, llm=None, *, send_images: bool = True):
    """A baseline policy of ``METHODS`` (not the bklva agent) for task ``spec``, asking ``vlm`` (and ``llm``)."""
    if method == "random":
        return RandomPolicy()
    kw = {"send_images": send_images}
    if method == "vlm-e2e":
        return VLMEndToEnd(vlm, spec.goal_text, spec.goal_pddl, **kw)
    if method == "caption-llm":
        return CaptionLLM(vlm, llm, spec.goal_text, spec.goal_pddl, **kw)
    if method == "label-llm":
        return LabelLLM(vlm, llm, spec.goal_text, spec.goal_pddl, samples=1, **kw)
    raise BklvaError(f"method {method!r} is not a baseline policy")

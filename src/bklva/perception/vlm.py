"""A vision-language model as the perceiver: batched predicate questions over the step's images.

One request per step asks every (predicate, objects) question over
the objects in view, with all of the step's camera images attached as base64 data
URLs, in the prompt of the paper's appendix. Answers are numbered lines ending in
``[Yes]`` or ``[No]`` with a one-line explanation. Parsing never raises: a reply with
the wrong number of lines or an unreadable line is asked again (a bounded number of
times), and what is still unreadable is unknown. ``samples`` replies are drawn and
each question's answer is the majority; a tie is unknown. Each answer carries how much
it should move the belief: the vote fraction under a Jeffreys prior (``vote_probability``),
so one sample is not certainty and unanimous samples are stronger than split ones. Token
log-probabilities of the Yes/No answer, where the server returns them (``logprobs`` /
``top_logprobs`` of the OpenAI API), give the model's own probability instead; the record
says which weighed each reply. The samples cost as few requests as the server allows: the
greedy reply alone where its token log-probabilities weigh every answer, else the others as
``n`` choices of one more request, else one request each; the record says which was used.
"""

from __future__ import annotations

import base64
import inspect
import io
import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from bklva.errors import ModelError
from bklva.models.types import Accounting, ChatModel
from bklva.observation import Observation
from bklva.pddl.model import Atom
from bklva.perception.base import Answer, Detection, DetectsWith
from bklva.perception.images import image_data_url  # noqa: F401  (re-exported: the baselines use it)
from bklva.perception.pointing import PointingDetector
from bklva.tasks import robot_domain
from bklva.tasks.predicates import PREDICATES

PROMPT_HEAD = """Your goal is to answer questions related to object relationships in the
given image(s) from the cameras of a robot. Each question is independent
while all questions rely on the same set of images at a certain moment.

We will use the following predicate-style descriptions to ask questions:
    Inside(object1, container)
    Blocking(object1, object2)
    On(object, surface)

You should respond 'Yes' or 'No' but never 'Unknown'.

Here are VLM predicates we have, note that they are defined
over typed variables. Example: (<predicate-name> <obj1-variable>:<obj1-type> ...)

VLM Predicates (separated by line or newline character):
{vlm_predicates}

Examples (separated by line or newline character):
Do these predicates hold in the following images?
1. Inside(apple:object, bowl:container)
2. On(apple:object, table:surface)
3. Blocking(apple:object, orange:object)

Answer with explanation and Yes/No for each question. Keep each explanation
and answer in a single line, with no empty lines between responses:
1. I can see the apple is clearly contained within the bowl's interior. [Yes]
2. The apple appears to be floating above the table, not making contact. [No]
3. The apple is positioned directly in front of the orange, preventing access. [Yes]

Actual questions (separated by line or newline character):
Do these predicates hold in the following images?
{question}

Answer with explanation and Yes/No for each question. Keep each explanation and
answer in a single line, with no empty lines between responses:"""

_LINE = re.compile(r"^\s*(\d+)\s*[.):]\s*(.*?)\s*\[\s*(yes|no)\s*\]\s*\.?\s*$", re.I)

# Display names of the domain's (lowercase) predicates, as the appendix writes them.
DISPLAY = {
    "on": "On", "inside": "Inside", "blocking": "Blocking", "notblocked": "NotBlocked",
    "notinsideanycontainer": "NotInsideAnyContainer", "inhandviewfromtop": "InHandViewFromTop",
    "containerempty": "ContainerEmpty",
}


@dataclass(frozen=True)
class VLMConfig:
    samples: int = 3  # the reference implementation's majority of three
    temperature: float = 0.7  # for samples beyond the first; the first is greedy
    max_tokens: int = 1024
    parse_retries: int = 2
    send_images: bool = True  # False for text-only models (the answers are then guesses)
    max_questions: int = 60  # per request; more are split into several requests
    logprobs: bool = True  # ask for the answer tokens' log-probabilities (servers without them: votes)


def question_text(atom: Atom, types: dict[str, str]) -> str:
    name = DISPLAY.get(atom.pred, atom.pred)
    return f"{name}(" + ", ".join(f"{a}:{types.get(a, 'object')}" for a in atom.args) + ")"


def parse_answers(text: str, n: int) -> tuple[list[tuple[bool | None, str]], bool]:
    """Per question (value, explanation) and whether the reply had exactly ``n`` numbered answers."""
    found: dict[int, tuple[bool, str]] = {}
    count = 0
    for line in (text or "").splitlines():
        if not line.strip():
            continue
        m = _LINE.match(line)
        if not m:
            continue
        count += 1
        k = int(m.group(1))
        if 1 <= k <= n and k not in found:
            found[k] = (m.group(3).lower() == "yes", m.group(2).strip())
    out = [found.get(k, (None, "no readable answer")) for k in range(1, n + 1)]
    return out, count == n and len(found) == n


# A Jeffreys prior, Beta(1/2, 1/2), on how often the model says Yes about this question:
# 1 of 1 is P = 0.75, 3 of 3 is 0.875 - agreement raises confidence, but never to certainty,
# since samples of one model on the same images are not independent looks at the world.
VOTE_PRIOR = 0.5


def answer_probabilities(text: str, logprobs, n: int) -> dict[int, float]:
    """P(Yes) per answer number from the log-probabilities of the token that says Yes or No.

    ``logprobs`` is ``ChatResult.logprobs``: per output token (token, logprob, alternatives).
    The token covering the first letter of each answer's ``[Yes]`` / ``[No]`` is found by its
    position in the reply, and the probability mass of the Yes-like and No-like tokens among it
    and its alternatives is normalised. An answer whose token cannot be found (the tokens do not
    spell the reply, no Yes/No alternative) is left out; without log-probabilities the result
    is empty. Never raises.
    """
    if not logprobs or not text:
        return {}
    try:
        spans, pos = [], 0
        for tok, lp, top in logprobs:
            spans.append((pos, pos + len(tok), tok, lp, top))
            pos += len(tok)
        if "".join(t for _, _, t, _, _ in spans) != text:
            return {}
        out: dict[int, float] = {}
        offset = 0
        for line in text.splitlines(keepends=True):
            m = _LINE.match(line.rstrip("\r\n"))
            if m:
                k = int(m.group(1))
                at = offset + m.start(3)
                for start, end, tok, lp, top in spans:
                    if start <= at < end:
                        yes = no = 0.0
                        for alt, alp in {tok: lp, **dict(top)}.items():
                            w = alt.strip().lstrip("[").lower()
                            if not w or not math.isfinite(alp):
                                continue
                            if w.startswith("yes") or "yes".startswith(w):
                                yes += math.exp(alp)
                            elif w.startswith("no") or "no".startswith(w):
                                no += math.exp(alp)
                        if yes + no > 0 and 1 <= k <= n and k not in out:
                            out[k] = yes / (yes + no)
                        break
            offset += len(line)
        return out
    except (TypeError, ValueError):
        return {}


def vote_probability(yes: int, no: int) -> float | None:
    """P(atom true) from ``yes`` and ``no`` votes of the samples, with the Jeffreys prior; None without votes."""
    n = yes + no
    if n == 0:
        return None
    return (yes + VOTE_PRIOR) / (n + 2 * VOTE_PRIOR)


def _no_reply(state: dict) -> None:
    """Raise where the server gave no reply at all (down, refusing, hanging): that is not an
    unknown answer but a failed perceiver. The agent ends the episode on it ("stuck: model
    error: ...") instead of planning on a belief it never got."""
    if state["failed"] is not None and not state["replied"]:
        raise ModelError(state["failed"].message)


class VLMPerceiver(DetectsWith):
    """Predicate answers from a VLM; detections from a pointer.

    ``detector`` defaults to a ``PointingDetector`` over the same model (Molmo's point
    format); give another model's detector to point with a different endpoint, or
    ``MaskDetector()`` for the simulator's masks (an ablation, ``--detector oracle``).
    """

    def __init__(self, model: ChatModel, *, types: dict[str, str] | None = None, prompts: dict[str, str] | None = None,
                 config: VLMConfig | None = None, detector=None):
        self.model = model
        self.config = config or VLMConfig()
        self.prompts = prompts or {n: p.prompt for n, p in PREDICATES.items() if p.prompt}
        self.types = dict(types or {})
        if detector is None:
            detector = PointingDetector(model)
        self.detector = detector
        self.log: list[dict] = []  # per request: questions, replies, parse results (for the episode record)
        # Asked about the same observation again (the agent does, before giving up), the model must
        # be sampled afresh, not answered from the cache: later rounds use later sample indices.
        self._last_obs: int | None = None
        self._round = 0
        # Whether to ask for the samples as n choices of one request: a model whose chat takes n
        # (bklva's client does), until a server sends fewer choices than asked.
        try:
            self._n_ok = "n" in inspect.signature(model.chat).parameters
        except (TypeError, ValueError):
            self._n_ok = False

    # Nobody measured this model's error rate: the agent assumes 0.1 unless told (--assume-wrong);
    # each answer's own vote probability is clipped to [q, 1 - q].
    default_assumed_wrong = 0.1

    @property
    def accounting(self) -> Accounting:
        return self.model.accounting

    def detect(self, observation: Observation) -> tuple[Detection, ...]:
        found = self.detector.detect(observation)
        for d in found:
            if d.name:
                self.types[d.name] = d.type
        return found

    def named(self, types: dict[str, str]) -> None:
        """The agent's names for the objects it found, with their types (for the questions' text)."""
        self.types.update(types)

    def _predicate_lines(self, atoms: Sequence[Atom]) -> str:
        domain = robot_domain()
        lines = []
        for pred in sorted({a.pred for a in atoms}):
            argtypes = domain.predicates.get(pred, ())
            sig = ", ".join(f"?{chr(97 + i)}:{t}" for i, t in enumerate(argtypes))
            lines.append(f"{DISPLAY.get(pred, pred)}({sig}): {self.prompts.get(pred, '')}")
        return "\n".join(lines)

    def evaluate(self, observation: Observation, questions: Sequence[Atom]) -> tuple[Answer, ...]:
        questions = list(questions)
        if not questions:
            return ()
        images = [image_data_url(c.rgb) for c in observation.cameras] if self.config.send_images else []
        self._round = self._round + 1 if self._last_obs == id(observation) else 0
        self._last_obs = id(observation)
        results: list[Answer] = []
        step = self.config.max_questions
        for start in range(0, len(questions), step):
            results.extend(self._evaluate_batch(questions[start:start + step], images))
        return tuple(results)

    def _evaluate_batch(self, batch: list[Atom], images: list[str]) -> list[Answer]:
        """The batch's answers from as few requests as the server allows (recorded in ``log``):

        one greedy request with token log-probabilities, where they weigh every answer it gave;
        else that reply's vote and the other ``samples - 1`` as ``n`` choices of one request, where
        the server sends them; else one request per sample, as a server without either needs."""
        qtext = "\n".join(f"{i}. {question_text(a, self.types)}" for i, a in enumerate(batch, 1))
        prompt = PROMPT_HEAD.format(vlm_predicates=self._predicate_lines(batch), question=qtext)
        content: list[dict] = [{"type": "text", "text": prompt}]
        content += [{"type": "image_url", "image_url": {"url": url}} for url in images]
        messages = [{"role": "user", "content": content if images else prompt}]
        votes: list[list[tuple[bool, str]]] = [[] for _ in batch]
        token_p: list[list[float]] = [[] for _ in batch]  # P(Yes) from the answer tokens' log-probabilities
        state = {"failed": None, "replied": False}
        k = self.config.samples
        first = self._sample(messages, batch, 0, state)
        if first is not None:
            self._count(first, votes, token_p)
        _no_reply(state)
        covered = first is not None and first[2] and len(first[1]) == len(batch)
        todo = list(range(1, k)) if not covered else []
        if todo and self._n_ok:
            got = self._sample_many(messages, batch, todo, state)
            for parsed in got:
                self._count(parsed, votes, token_p)
            todo = todo[len(got):] if got else []  # a failed request is not sent again k - 1 times
        for sample in todo:
            parsed = self._sample(messages, batch, sample, state)
            if parsed is not None:
                self._count(parsed, votes, token_p)
            _no_reply(state)
        out = []
        for atom, vs, tp in zip(batch, votes, token_p):
            yes = [w for v, w in vs if v]
            no = [w for v, w in vs if not v]
            # The model's own probability where the server gave it (the mean over samples),
            # else the vote fraction under the prior.
            p = sum(tp) / len(tp) if tp else vote_probability(len(yes), len(no))
            if len(yes) > len(no):
                out.append(Answer(atom, True, yes[0], p_true=p))
            elif len(no) > len(yes):
                out.append(Answer(atom, False, no[0], p_true=p))
            else:
                why = "no readable answer" if not vs else f"tie: {len(yes)} yes, {len(no)} no"
                out.append(Answer(atom, None, why))
        return out

    def _cache_sample(self, sample: int, attempt: int) -> int:
        per_round = self.config.samples * (self.config.parse_retries + 1)
        return self._round * per_round + sample * (self.config.parse_retries + 1) + attempt

    def _sample(self, messages: list[dict], batch: list[Atom], sample: int, state: dict):
        """One sample as its own request (asked again while its reply is incomplete):
        ``(answers, token probabilities, complete)``, or None where no reply came."""
        greedy = sample == 0 and self._round == 0
        parsed = None
        for attempt in range(self.config.parse_retries + 1):
            extra = {"logprobs": True} if self.config.logprobs else {}
            try:
                r = self.model.chat(messages, temperature=0.0 if greedy else self.config.temperature,
                                    max_tokens=self.config.max_tokens, sample=self._cache_sample(sample, attempt),
                                    **extra)
            except ModelError as exc:
                self.log.append({"questions": len(batch), "sample": sample, "error": exc.message})
                state["failed"] = exc
                return None
            state["replied"] = True
            parsed = self._read(r.text, getattr(r, "logprobs", None), r.cached, batch, sample, attempt,
                                "greedy, a request of its own" if greedy else "a request of its own")
            if parsed[2]:
                break
        return parsed

    def _sample_many(self, messages: list[dict], batch: list[Atom], samples: list[int], state: dict) -> list:
        """``samples`` as the ``n`` choices of one request; fewer where the server sent fewer (then
        this perceiver stops asking it for ``n``). Empty where the request failed."""
        try:
            r = self.model.chat(messages, temperature=self.config.temperature, max_tokens=self.config.max_tokens,
                                sample=self._cache_sample(samples[0], 0), n=len(samples))
        except ModelError as exc:
            self.log.append({"questions": len(batch), "samples": len(samples), "error": exc.message})
            state["failed"] = exc
            return []
        state["replied"] = True
        choices = [(c.text, c.logprobs) for c in getattr(r, "choices", ())] or [(r.text, getattr(r, "logprobs", None))]
        if len(choices) < len(samples):
            self._n_ok = False  # a server that ignores n: one request per sample from now on
        how = f"one of n={len(samples)} choices of one request (the server sent {len(choices)})"
        return [self._read(text, lp, r.cached, batch, s, 0, how) for s, (text, lp) in zip(samples, choices)]

    def _read(self, text: str, logprobs, cached: bool, batch: list[Atom], sample: int, attempt: int, request: str):
        """A reply's ``(answers, token probabilities, complete)``, recorded with how it was asked for."""
        answers, complete = parse_answers(text, len(batch))
        probs = answer_probabilities(text, logprobs, len(batch))
        self.log.append({"questions": len(batch), "sample": sample, "attempt": attempt, "complete": complete,
                         "cached": cached, "request": request, "reply": text[:4000],
                         "weights": "token log-probabilities" if probs else "votes (the server gave no "
                                    "log-probabilities)" if self.config.logprobs else "votes"})
        return answers, probs, complete

    @staticmethod
    def _count(parsed, votes: list, token_p: list) -> None:
        answers, probs, _ = parsed
        for i, (value, why) in enumerate(answers):
            if value is not None:
                votes[i].append((value, why))
                if i + 1 in probs:
                    token_p[i].append(probs[i + 1])


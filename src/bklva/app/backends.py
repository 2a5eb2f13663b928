"""Where the calls of a sweep run: a local process pool, or Ray tasks on a cluster.

A backend maps one picklable function over a list of argument tuples and yields each
call's outcome as it ends, in whatever order the calls end. The caller (the evaluation
driver, the CLG benchmark) does all the writing: workers only compute.

``LocalBackend(workers, attempts=3, timeout=3600)``
    a process pool; ``workers == 1`` (or a single call) runs in the process itself.
    Workers die with the driver, even when it is SIGKILLed. A call whose worker died or that
    ran past ``timeout`` runs again, up to ``attempts`` runs, as on Ray.
``RayBackend(address=None, workers=None, attempts=3, timeout=3600, shared_out=False)``
    each call is a Ray task needing one CPU. With no ``address`` a local Ray with
    ``workers`` CPUs is started, and stopped again at the end (unless ``$RAY_ADDRESS`` names
    a cluster, as Ray reads it); with one (``"auto"``,
    ``"HOST:6379"``, ``"ray://HOST:10001"``) the calls run on that cluster, at most
    ``workers`` at a time (default: every CPU it has). A call whose worker raised or was
    lost (a crashed process, a dead node) or that ran past ``timeout`` seconds is run again,
    up to ``attempts`` runs in all; then it is yielded as a :class:`Failed` with the reason.
    Nothing waits without a bound: the driver polls, and a call past its time is cancelled
    (its worker killed).

Both take ``rate_per_minute``: one rate limit for the foundation-model requests of every
worker (``bklva.models.ratelimit``; a Ray actor on Ray, shared memory locally).
"""

from __future__ import annotations

import ctypes
import logging
import multiprocessing
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator, Sequence
from concurrent.futures import FIRST_COMPLETED, ProcessPoolExecutor, wait
from concurrent.futures.process import BrokenProcessPool
from dataclasses import dataclass

from bklva.errors import BklvaError, did_you_mean
from bklva.models.client import set_rate_limiter
from bklva.models.ratelimit import RateLimiter, RateSchedule, SharedRateLimiter, check_rate
from bklva.models.secrets import redact_text, redact_url

BACKENDS = ("local", "ray")
DEFAULT_ATTEMPTS = 3
DEFAULT_TIMEOUT = 3600.0  # seconds per call (an episode), queueing on the cluster included
POLL_SECONDS = 0.5
CANCEL_GRACE = 60.0  # seconds a cancelled call may take to report back before it counts as ended


@dataclass(frozen=True)
class Failed:
    """A call that did not return after every attempt: why (the last failure) and how often it ran."""

    reason: str
    attempts: int


@dataclass(frozen=True)
class Retry:
    """Passed to ``on_retry``: call ``index`` failed its ``attempt``-th run for ``reason`` and runs again."""

    index: int
    attempt: int
    reason: str


def _settle(ended: list[tuple], queue: list[tuple], attempts: int, on_retry) -> Iterator[tuple[int, object]]:
    """Yield what ended: a value, or after the last attempt a Failed; queue the rest to run again.

    ``ended`` holds ``(index, attempt, value, reason)``, ``reason`` None for a call that returned."""
    for i, attempt, value, reason in ended:
        if reason is None:
            yield i, value
        elif attempt < attempts:
            if on_retry is not None:
                on_retry(Retry(i, attempt, reason))
            queue.append((i, attempt + 1))
        else:
            yield i, Failed(f"{reason} (attempt {attempt} of {attempts})", attempt)


def _install_limiter(limiter) -> None:
    set_rate_limiter(limiter)


# -- the local process pool ---------------------------------------------------------------


def _watch_parent(parent: int) -> None:
    while True:
        if os.getppid() != parent:
            os._exit(1)
        time.sleep(0.5)


def _worker_init(parent: int, limiter=None) -> None:
    """Make a worker die with the driver that started it, even when that is SIGKILLed.

    Linux delivers SIGKILL to the worker the moment its parent dies (PR_SET_PDEATHSIG);
    elsewhere a thread notices within half a second that the parent is gone. Ctrl-C is the
    parent's to handle: it stops the pool itself.
    """
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    if sys.platform.startswith("linux"):
        try:
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)  # 1 = PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent:  # the parent died before the call above took effect
        os._exit(1)
    threading.Thread(target=_watch_parent, args=(parent,), daemon=True, name="bklva-parent-watch").start()
    if limiter is not None:
        _install_limiter(limiter)


def _kill_pool(pool: ProcessPoolExecutor) -> None:
    """Stop every worker of ``pool`` now (SIGKILL) and drop what it still holds."""
    for p in list((getattr(pool, "_processes", None) or {}).values()):
        p.kill()
    pool.shutdown(wait=False, cancel_futures=True)


class LocalBackend:
    """Worker processes on this machine; with more than one, a call whose worker died or that ran past
    ``timeout`` runs again, up to ``attempts`` runs (as on Ray). A pool cannot tell which of its calls
    killed a worker: every call running at that moment is charged a run. A call past its time is
    stopped by restarting the pool; the others running beside it run again uncharged."""

    name = "local"

    def __init__(self, workers: int = 2, *, attempts: int = DEFAULT_ATTEMPTS, timeout: float | None = DEFAULT_TIMEOUT,
                 mp_context=None):
        if not isinstance(workers, int) or isinstance(workers, bool) or workers < 1:
            raise BklvaError(f"--workers must be a whole number of at least 1, got {workers!r}")
        _check_attempts_and_timeout(attempts, timeout)
        self.workers = workers
        self.attempts = attempts
        self.timeout = timeout
        self.mp_context = mp_context

    def describe(self) -> str:
        return f"local, {self.workers} worker process(es)"

    def __enter__(self) -> LocalBackend:
        return self

    def __exit__(self, *exc) -> None:
        pass

    def map(self, fn: Callable, calls: Sequence[tuple], *, rate_per_minute: float | None = None,
            on_retry: Callable[[Retry], None] | None = None) -> Iterator[tuple[int, object]]:
        """``(index, fn(*calls[index]))`` as each call ends, or ``(index, Failed(...))`` after
        ``attempts`` failed runs. With one worker (or one call) the calls run in this process,
        one after the other, and nothing can be retried or stopped."""
        if self.workers == 1 or len(calls) <= 1:
            previous = None
            if rate_per_minute is not None:
                previous = set_rate_limiter(RateLimiter(rate_per_minute))
            try:
                for i, args in enumerate(calls):
                    yield i, fn(*args)
            finally:
                if rate_per_minute is not None:
                    _install_limiter(previous)
            return

        ctx = self.mp_context or multiprocessing.get_context()
        limiter = SharedRateLimiter(rate_per_minute, ctx) if rate_per_minute is not None else None
        slots = min(self.workers, len(calls))

        def new_pool() -> ProcessPoolExecutor:
            return ProcessPoolExecutor(max_workers=slots, mp_context=ctx, initializer=_worker_init,
                                       initargs=(os.getpid(), limiter))

        pool = new_pool()
        queue = [(i, 1) for i in reversed(range(len(calls)))]  # (index, attempt), next last
        pending: dict = {}  # future -> (index, attempt, submitted at)
        try:
            while queue or pending:
                while queue and len(pending) < slots:  # no more than it runs: submitted = started
                    i, attempt = queue.pop()
                    pending[pool.submit(fn, *calls[i])] = (i, attempt, time.monotonic())
                ready, _ = wait(list(pending), timeout=POLL_SECONDS, return_when=FIRST_COMPLETED)
                ended = []  # (index, attempt, value, reason or None)
                broken = False
                for fut in ready:
                    i, attempt, _started = pending.pop(fut)
                    try:
                        ended.append((i, attempt, fut.result(), None))
                    except BrokenProcessPool:
                        broken = True
                        ended.append((i, attempt, None, "a worker process was lost while it ran (the pool broke)"))
                    except Exception as exc:  # the call's result could not come back (pickling, say)
                        ended.append((i, attempt, None, f"the worker raised {type(exc).__name__}: {exc}"))
                now = time.monotonic()
                late = [f for f, (_, _, started) in pending.items()
                        if self.timeout is not None and now - started > self.timeout]
                if broken or late:
                    _kill_pool(pool)
                    for fut, (i, attempt, _started) in list(pending.items()):
                        del pending[fut]
                        if fut in late:
                            ended.append((i, attempt, None, f"timed out after {self.timeout:g} s"))
                        elif broken:
                            ended.append((i, attempt, None, "a worker process was lost while it ran (the pool broke)"))
                        else:
                            queue.append((i, attempt))  # stopped only because the pool restarted: not charged
                    pool = new_pool()
                yield from _settle(ended, queue, self.attempts, on_retry)
        except BaseException:
            # Ctrl-C or a caller that stopped early: stop what still runs.
            _kill_pool(pool)
            raise
        pool.shutdown(wait=True)


def _check_attempts_and_timeout(attempts, timeout) -> None:
    if not isinstance(attempts, int) or isinstance(attempts, bool) or attempts < 1:
        raise BklvaError(f"--attempts must be a whole number of at least 1, got {attempts!r}")
    if timeout is not None and not (isinstance(timeout, (int, float)) and 0 < timeout < float("inf")):
        raise BklvaError(f"--episode-timeout must be a finite number of seconds above 0, got {timeout!r}")


# -- Ray --------------------------------------------------------------------------------


def import_ray():
    try:
        import ray
    except ImportError:
        raise BklvaError("--backend ray needs Ray: pip install 'bklva[ray]'") from None
    return ray


def _ray_call(fn, args, limiter):
    """What runs as the Ray task: ``fn(*args)``, its model requests paced by the cluster's limiter."""
    if limiter is not None:
        _install_limiter(_ActorLimiter(limiter))
    try:
        return fn(*args)
    finally:
        if limiter is not None:
            _install_limiter(None)


class _ActorLimiter:
    """The worker's side of the limiter actor: one round trip books a slot."""

    def __init__(self, handle):
        self.handle = handle

    def reserve(self) -> float:
        import ray

        return float(ray.get(self.handle.reserve.remote(), timeout=60))


class _RateActor:
    """The one booking of request slots for the whole cluster, on the actor's own clock."""

    def __init__(self, per_minute: float):
        self.schedule = RateSchedule(per_minute)

    def reserve(self) -> float:
        return self.schedule.reserve(time.monotonic())


def _failure_reason(ray, exc: BaseException) -> str:
    """Why an attempt failed, in one line (a Ray error's own text can run to a page of traceback)."""
    ex = ray.exceptions
    if isinstance(exc, ex.RayTaskError):
        cause = getattr(exc, "cause", None)
        if cause is not None and not isinstance(cause, ex.RayTaskError):
            return f"the worker raised {type(cause).__name__}: {str(cause).splitlines()[0] if str(cause) else ''}".rstrip(": ")
        return f"the worker raised: {str(exc).strip().splitlines()[-1][:300]}"
    lost = tuple(getattr(ex, n) for n in ("WorkerCrashedError", "NodeDiedError", "LocalRayletDiedError",
                                         "ObjectLostError", "OwnerDiedError", "RayActorError") if hasattr(ex, n))
    first = (str(exc).strip().splitlines() or [""])[0][:300]
    if isinstance(exc, lost):
        return f"the worker was lost ({type(exc).__name__}: {first})".replace(": )", ")")
    return f"{type(exc).__name__}: {first}".rstrip(": ")


# An HTTP/2 client's connection preface and an empty SETTINGS frame: what a gRPC client sends first.
_H2_PREFACE = b"PRI * HTTP/2.0\r\n\r\nSM\r\n\r\n" + b"\x00\x00\x00\x04\x00\x00\x00\x00\x00"


def _probe(address: str, timeout: float = 10.0) -> None:
    """Fail within ``timeout`` seconds unless a gRPC server (Ray's GCS, or its client server for
    ``ray://``) answers at ``HOST:PORT``. Ray itself keeps trying for minutes where nothing
    listens, and waits with no bound on a listener that accepts and never answers or answers junk.

    A gRPC server answers a client's HTTP/2 preface with a SETTINGS frame (a 9-byte frame header
    of type 4 on stream 0) at once; nothing else that listens on a port does.
    """
    shown = redact_url(address)
    rest = address.split("://", 1)[1] if "://" in address else address
    host, sep, port = rest.rstrip("/").rpartition(":")
    host = host.rpartition("@")[2]
    if not sep or not port.isdigit():
        return  # "auto", or a form Ray resolves itself
    hint = "is `ray start --head` running there?"
    head = b""
    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as conn:
            if os.environ.get("RAY_USE_TLS", "0").lower() in ("1", "true"):
                return  # a TLS cluster answers a TLS handshake, not a bare preface: Ray checks it
            conn.settimeout(timeout)
            conn.sendall(_H2_PREFACE)
            end = time.monotonic() + timeout
            while len(head) < 9:
                conn.settimeout(max(0.001, end - time.monotonic()))
                chunk = conn.recv(9 - len(head))
                if not chunk:
                    break
                head += chunk
    except TimeoutError:
        if not head:
            raise BklvaError(f"the Ray cluster at {shown} accepted a connection but did not answer within "
                             f"{timeout:g} s ({hint})") from None
    except OSError as exc:
        why = exc.strerror or type(exc).__name__
        raise BklvaError(f"cannot reach the Ray cluster at {shown}: {why} ({hint})") from None
    if len(head) < 9 or head[3] != 4 or head[5:9] != b"\x00\x00\x00\x00":
        what = "closed the connection" if not head else f"answered {head[:9]!r}"
        raise BklvaError(f"what listens at {shown} is not a Ray cluster: it {what} where Ray's gRPC "
                         f"would answer ({hint})")


# Ray's own fate-sharing (a parent-death signal on the processes ray.init starts) does not reach
# the agents its raylet starts: with Ray 2.61, a SIGKILLed driver leaves ray::DashboardAgent and
# ray::RuntimeEnvAgent running for good (they hang reporting to the dead GCS, deaf to SIGTERM).
# So a local Ray gets a reaper beside it: a small process that reads the (pid, start time) of
# every process under the driver from a pipe, and when the pipe ends without "done" - the driver
# died, however - kills those still running (the start time guards against a reused pid). Linux's
# /proc gives the process tree; elsewhere Ray's own fate-sharing is all there is.
_REAPER = r"""
import os, signal, sys
signal.signal(signal.SIGINT, signal.SIG_IGN)
procs = {}
for line in sys.stdin:
    if line.strip() == "done":
        sys.exit(0)
    pid, start = line.split()
    procs[int(pid)] = start
for pid, start in procs.items():
    try:
        with open(f"/proc/{pid}/stat") as f:
            if f.read().rsplit(")", 1)[1].split()[19] == start:
                os.kill(pid, signal.SIGKILL)
    except (OSError, IndexError, ValueError):
        pass
"""


def _descendants(root: int) -> dict[int, str]:
    """Every process under ``root``, by pid, with its start time (from Linux's /proc)."""
    children: dict[int, list[int]] = {}
    starts: dict[int, str] = {}
    for entry in os.scandir("/proc"):
        if not entry.name.isdigit():
            continue
        try:
            with open(f"/proc/{entry.name}/stat") as f:
                fields = f.read().rsplit(")", 1)[1].split()
        except (OSError, IndexError):
            continue
        pid = int(entry.name)
        children.setdefault(int(fields[1]), []).append(pid)
        starts[pid] = fields[19]
    out, todo = {}, list(children.get(root, ()))
    while todo:
        pid = todo.pop()
        if pid not in out and pid in starts:
            out[pid] = starts[pid]
            todo.extend(children.get(pid, ()))
    return out


class _Reaper:
    """Kills the processes of the Ray this driver started if the driver dies without stopping it."""

    def __init__(self):
        self.proc = None
        self.sent: set[int] = set()
        self.last = 0.0
        if not (sys.platform.startswith("linux") and os.path.isdir("/proc")):
            return
        try:
            self.proc = subprocess.Popen([sys.executable, "-c", _REAPER], stdin=subprocess.PIPE,
                                         stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
                                         start_new_session=True, text=True)
        except OSError:
            self.proc = None

    def update(self, every: float = 0.0) -> None:
        """Tell the reaper about processes started since the last update (at most once per ``every`` s)."""
        now = time.monotonic()
        if self.proc is None or now - self.last < every:
            return
        self.last = now
        new = {pid: start for pid, start in _descendants(os.getpid()).items()
               if pid not in self.sent and pid != self.proc.pid}
        if not new:
            return
        try:
            self.proc.stdin.write("".join(f"{pid} {start}\n" for pid, start in new.items()))
            self.proc.stdin.flush()
            self.sent.update(new)
        except OSError:
            pass

    def done(self, kill: bool = False) -> None:
        """Ray was stopped as it should be: the reaper ends without killing anything (``kill``: it
        kills what it knows of, as when the driver dies)."""
        if self.proc is None:
            return
        try:
            if kill:
                self.update()
            else:
                self.proc.stdin.write("done\n")
            self.proc.stdin.close()
            self.proc.wait(timeout=30)
        except (OSError, subprocess.TimeoutExpired):
            self.proc.kill()
            self.proc.wait()
        self.proc = None


class RayBackend:
    name = "ray"

    def __init__(self, address: str | None = None, *, workers: int | None = None, attempts: int = DEFAULT_ATTEMPTS,
                 timeout: float | None = DEFAULT_TIMEOUT, shared_out: bool = False, object_store_mb: int | None = None,
                 init_kwargs: dict | None = None):
        if workers is not None and (not isinstance(workers, int) or isinstance(workers, bool) or workers < 1):
            raise BklvaError(f"--workers must be a whole number of at least 1, got {workers!r}")
        _check_attempts_and_timeout(attempts, timeout)
        if address is not None and not str(address).strip():
            raise BklvaError("--ray-address is empty; leave it out to start a local Ray")
        # As Ray itself does: $RAY_ADDRESS names the cluster when no address is given.
        self.address = address if address is not None else (os.environ.get("RAY_ADDRESS", "").strip() or None)
        self.workers = workers
        self.attempts = attempts
        self.timeout = timeout
        self.shared_out = shared_out  # the driver's output folder is on every node, at the same path
        self.object_store_mb = object_store_mb
        self.init_kwargs = dict(init_kwargs or {})
        self._started = False
        self._depth = 0  # entered this many times: only the outermost exit stops the Ray it started
        self._ray = None
        self._reaper: _Reaper | None = None  # beside a local Ray this backend started
        self._leftover: list[tuple] = []  # (task refs, limiter) an interrupted map left to the shutdown
        self.slots = None
        self.startup_seconds = None  # how long starting (or reaching) Ray took

    def describe(self) -> str:
        where = f"the cluster at {redact_url(self.address)}" if self.address else "a local Ray"
        return f"ray, {where}, {self.slots or self.workers or '?'} episode(s) at a time"

    def __enter__(self) -> RayBackend:
        ray = import_ray()
        self._ray = ray
        self._depth += 1
        if self._depth > 1:
            return self
        try:
            self._start(ray)
        except BaseException:
            self._depth = 1
            self.close()
            raise
        return self

    def _start(self, ray) -> None:
        t0 = time.perf_counter()
        if not ray.is_initialized():
            kw = {"include_dashboard": False, "log_to_driver": False, "logging_level": logging.ERROR,
                  "configure_logging": True, **self.init_kwargs}
            if self.address is None:
                kw["num_cpus"] = self.workers or 2
                if self.object_store_mb is not None:
                    kw["object_store_memory"] = int(self.object_store_mb) * 1024 * 1024
            else:
                kw.pop("include_dashboard")
                _probe(self.address)
            if self.address is None:
                self._reaper = _Reaper()
            try:
                ray.init(address=self.address, **kw)
            except (ConnectionError, RuntimeError, ValueError, TimeoutError) as exc:
                where = f"the Ray cluster at {redact_url(self.address)}" if self.address else "a local Ray"
                msg = redact_text((str(exc).strip().splitlines() or [type(exc).__name__])[0][:300])
                raise BklvaError(f"cannot start or reach {where}: {msg}") from None
            finally:
                if self._reaper is not None:
                    self._reaper.update()
            self._started = True
        cpus = int(ray.cluster_resources().get("CPU", 0))
        if cpus < 1:
            raise BklvaError("the Ray cluster has no CPUs to run episodes on")
        self.slots = min(self.workers, cpus) if self.workers else cpus
        self.startup_seconds = time.perf_counter() - t0

    def __exit__(self, *exc) -> None:
        self.close()

    def close(self) -> None:
        self._depth = max(0, self._depth - 1)
        if self._depth == 0 and self._started and self._ray is not None:
            self._ray.shutdown()  # ends the tasks left in self._leftover too
            self._started = False
            self._leftover.clear()
        if self._depth == 0 and self._reaper is not None:
            reaper, self._reaper = self._reaper, None
            # Still up (an init that failed half-way): the reaper stops what it started.
            reaper.done(kill=self._ray is not None and self._ray.is_initialized())

    def map(self, fn: Callable, calls: Sequence[tuple], *, rate_per_minute: float | None = None,
            on_retry: Callable[[Retry], None] | None = None) -> Iterator[tuple[int, object]]:
        """``(index, fn(*calls[index]))`` as each call ends, or ``(index, Failed(...))`` after
        ``attempts`` failed runs. At most ``slots`` calls are submitted at once, so a call's
        time limit counts its run, not its wait behind the others."""
        if self._ray is None:
            raise RuntimeError("use RayBackend as a context manager: with RayBackend(...) as b: b.map(...)")
        ray = self._ray
        while self._leftover:  # what an interrupted map left running on this Ray
            self._stop(*self._leftover.pop())
        limiter = None
        if rate_per_minute is not None:
            limiter = ray.remote(num_cpus=0)(_RateActor).remote(check_rate(rate_per_minute))
        task = ray.remote(num_cpus=1, max_retries=0)(_ray_call)
        fn_ref = ray.put(fn)
        queue = [(i, 1) for i in range(len(calls))]  # (index, attempt), next first
        queue.reverse()
        pending: dict = {}  # ref -> (index, attempt, submitted at)
        cancelled: dict = {}  # ref -> why we cancelled it
        try:
            while queue or pending:
                while queue and len(pending) < self.slots:
                    i, attempt = queue.pop()
                    ref = task.remote(fn_ref, calls[i], limiter)
                    pending[ref] = (i, attempt, time.monotonic())
                ready, _ = ray.wait(list(pending), num_returns=1, timeout=POLL_SECONDS)
                if self._reaper is not None:
                    self._reaper.update(every=5.0)  # workers Ray started since
                ended = []  # (index, attempt, value, reason or None)
                for ref in ready:
                    i, attempt, _started = pending.pop(ref)
                    why = cancelled.pop(ref, None)
                    try:
                        ended.append((i, attempt, ray.get(ref, timeout=60), None))
                    except Exception as exc:
                        ended.append((i, attempt, None, why[0] if why else _failure_reason(ray, exc)))
                now = time.monotonic()
                for ref, (i, attempt, started) in list(pending.items()):
                    if ref in cancelled:
                        if now - cancelled[ref][1] > CANCEL_GRACE:  # its worker never reported back: give up on it
                            del pending[ref]
                            ended.append((i, attempt, None, cancelled.pop(ref)[0]))
                    elif self.timeout is not None and now - started > self.timeout:
                        cancelled[ref] = (f"timed out after {self.timeout:g} s", now)
                        ray.cancel(ref, force=True)
                yield from _settle(ended, queue, self.attempts, on_retry)
        except BaseException:
            # Ctrl-C, SIGTERM, an error, or a caller that stopped early (a closed generator, also
            # what a Ctrl-C in the caller's loop body leads to): what still runs must stop. Ray
            # 2.61 can abort the whole driver (a failed RAY_CHECK, "Tried to complete task that
            # was not pending") when ray.cancel meets a task whose reply is on its way back. A Ray
            # this backend started or connected to is shut down when the ``with`` ends, and Ray
            # ends every task and actor of a job whose driver disconnected: nothing is cancelled
            # here, and a caller that maps again first has them cancelled then. A Ray someone
            # else connected to stays up: its tasks are cancelled now.
            if self._started:
                self._leftover.append((list(pending), limiter))
            else:
                self._stop(pending, limiter)
            raise
        self._stop(pending, limiter)

    def _stop(self, pending, limiter) -> None:
        """Cancel the calls still running (their workers killed) and the limiter actor."""
        ray = self._ray
        for ref in pending:
            try:
                ray.cancel(ref, force=True)
            except Exception:  # already finished, its worker already gone, or Ray already shut down
                pass
        if limiter is not None:
            try:
                ray.kill(limiter)
            except Exception:
                pass


def make_backend(name: str, *, workers: int | None = None, address: str | None = None,
                 attempts: int = DEFAULT_ATTEMPTS, timeout: float | None = DEFAULT_TIMEOUT, shared_out: bool = False):
    """The backend a command line names: ``local`` or ``ray``."""
    if name == "local":
        if address is not None:
            raise BklvaError("--ray-address needs --backend ray")
        return LocalBackend(workers or 2, attempts=attempts, timeout=timeout)
    if name == "ray":
        import_ray()
        return RayBackend(address, workers=workers, attempts=attempts, timeout=timeout, shared_out=shared_out)

    raise BklvaError(f"unknown backend {name!r}{did_you_mean(name, BACKENDS)}; backends: {', '.join(BACKENDS)}")

"""Where a study's images are rendered: in this process, or on Dask distributed workers.

A study is cut into :class:`Task` s, each a set of stimuli that share their without-tear
images (one face and expression at its times, with each of its tear sets): the two images of a
pair are always rendered in one task, so in one process with one configuration (variant, Dr.Jit
threads, CPU), recorded with every image (:func:`render_config`). :func:`iter_task` renders a
task's images with the process's :class:`render.live.SceneKeeper` (one loaded scene brought to
each image in place) and yields them as they are made; the caller writes them (the one writer,
:mod:`cli.jobs`).

:class:`DaskPool` runs tasks on Dask distributed: ``--workers N`` starts a ``LocalCluster`` of
N spawned worker processes (one task thread each; Dr.Jit's thread count set so that the workers
share the cores without oversubscribing them), ``--scheduler tcp://HOST:PORT`` connects to a
running cluster (dask-jobqueue's SLURM and PBS clusters among them). A worker plugin
(:class:`FxgenWorkerPlugin`) sets the Mitsuba variant and thread count in each worker as it
starts; workers are long-lived and keep their faces and scene. A worker that dies is retried by
the scheduler (its ``distributed.scheduler.allowed-failures``, :data:`ALLOWED_FAILURES` in a
local cluster); an exception in a stimulus is caught where it happens and reported with the
stimulus, and the other stimuli go on.

Bits. Mitsuba gives the same bits for the same scene, seed and configuration, and the film sums
that depended on thread timing are settled (:mod:`render.film`), so a study's images are the
same to the bit whichever way it ran, as long as each image's configuration is the same. Where
the thread count differs, the few pixels whose samples two of drjit's blocks share (spp not a
power of two) can differ in their last bits: such images pass ``fxgen diff --stat``.
"""

from __future__ import annotations

import logging
import os
import platform
import re
import time as _time
from dataclasses import dataclass, field
from functools import lru_cache
from pathlib import Path

from fxgen.errors import InputError

__all__ = ["ALLOWED_FAILURES", "CONNECT_TIMEOUT_S", "DaskPool", "FxgenWorkerPlugin", "Part",
           "Task", "iter_task", "local_threads", "make_tasks", "probe_scheduler", "render_config",
           "render_task"]

log = logging.getLogger(__name__)

#: Seconds to wait for a ``--scheduler`` to answer.
CONNECT_TIMEOUT_S = 5
#: Times a task may be on a worker that died before it is given up (a local cluster's
#: ``distributed.scheduler.allowed-failures``; a running cluster uses its own setting).
ALLOWED_FAILURES = 3
#: Fault injection for the tests: a worker that finds this variable set to a path that does not
#: exist creates the file and dies in the middle of its task (once per path).
KILL_ONCE_ENV = "FXGEN_TEST_KILL_WORKER_ONCE"
#: What ``--scheduler`` takes.
ADDRESS = re.compile(r"^(tcp|tls|ws|wss|inproc)://[^\s/:]+(:\d{1,5})?/?$")


@dataclass(frozen=True)
class Job:
    """One stimulus of a task: its index in the study, the resolved stimulus, its levels."""

    index: int
    stimulus: object
    levels: dict | None = None


@dataclass(frozen=True)
class Task:
    """Stimuli rendered together, in one process: those sharing without-tear images."""

    number: int
    jobs: tuple
    variant: str | None = None
    scenes: str = "inplace"

    @property
    def key(self) -> str:
        ids = "-".join(j.stimulus.id[:8] for j in self.jobs)
        return f"fxgen-{self.number}-{ids}"[:120]

    def images(self) -> int:
        """How many distinct images the task renders."""
        ids = set()
        for j in self.jobs:
            for t in j.stimulus.times:
                ids.add(j.stimulus.image_id(t, False))
                ids.add(j.stimulus.image_id(t, True))
        return len(ids)


@dataclass
class Part:
    """What :func:`iter_task` yields: every without-tear image of the task first
    (``index`` None), then each stimulus's with-tear images, or its error."""

    index: int | None
    images: dict  # image id -> render.pair.Image
    error: str | None = None
    bad_input: bool = False  # the error is an InputError (a bad spec, a tear through the skin)
    config: dict = field(default_factory=dict)
    stages: dict = field(default_factory=dict)
    loads: int = 0
    updates: int = 0


def make_tasks(items, *, variant=None, scenes="inplace", by_face: bool = False) -> list[Task]:
    """The tasks of ``items`` (study stimuli in order): stimuli joined by a shared without-tear
    image (union-find), or with ``by_face`` every stimulus of one face in one task (what a
    single process renders best: one scene per layout serves them all)."""
    from fxgen.spec import stable_hash

    parent = list(range(len(items)))

    def find(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    owner: dict = {}
    for k, item in enumerate(items):
        stim = item.stimulus
        keys = ([stable_hash(stim.full["face"])] if by_face
                else [stim.image_id(t, False) for t in stim.times])
        for key in keys:
            if key in owner:
                parent[find(k)] = find(owner[key])
            else:
                owner[key] = k
    groups: dict = {}
    for k in range(len(items)):
        groups.setdefault(find(k), []).append(k)
    tasks = []
    for n, ks in enumerate(sorted(groups.values(), key=lambda g: g[0])):
        jobs = tuple(Job(items[k].index, items[k].stimulus, items[k].levels) for k in ks)
        tasks.append(Task(n, jobs, variant, scenes))
    return tasks


# -- rendering (in whichever process runs the task) ---------------------------------------------

@lru_cache(maxsize=1)
def cpu_name() -> str:
    """The CPU's model name (its instruction set decides the code LLVM makes)."""
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or platform.machine()


def render_config() -> dict:
    """What an image's bits depend on besides its scene: the variant, Dr.Jit's thread count,
    the CPU and the versions."""
    import drjit as dr
    import mitsuba as mi

    return {"variant": mi.variant(), "threads": int(dr.thread_count()), "cpu": cpu_name(),
            "mitsuba": mi.__version__, "drjit": dr.__version__}


class _State:
    """A process's renderer state, kept from task to task: the faces and the live scene."""

    keeper = None
    faces = None


def _process_state(scenes: str):
    from cli.jobs import FaceCache
    from render.live import SceneKeeper

    if _State.keeper is None or _State.keeper.mode != scenes:
        _State.keeper = SceneKeeper(scenes)
        _State.faces = FaceCache()
    return _State.keeper, _State.faces


def _tear_set(job: Job) -> tuple:
    return tuple(t.label for t in job.stimulus.tears)


def _unless_ctrl_c(err: BaseException) -> None:
    """Re-raise ``err`` if Ctrl-C caused it (a KeyboardInterrupt inside ``mi.render`` comes
    back as a RuntimeError): an interrupted study stops, it does not report the stimulus it was
    rendering as failed."""
    from cli.jobs import interrupted_by_user

    if interrupted_by_user(err):
        raise err


def _error_text(err: BaseException) -> tuple[str, bool]:
    """A caught exception as (its message, whether it is bad input)."""
    if isinstance(err, InputError):
        return str(err), True
    return f"{type(err).__name__}: {err}", False


def iter_task(task: Task, *, keeper=None, faces=None, stages=None):
    """Render ``task``'s images; yield :class:`Part` s as they are made.

    ``keeper`` / ``faces`` (default: this process's, kept across tasks) and ``stages`` (a
    :class:`render.live.Stages`; default a fresh one, reported in each part) as in
    :func:`cli.jobs.run_study`. An exception while rendering a stimulus is caught and
    reported as its part's ``error``; the other stimuli go on.
    """
    from fxgen.frames import FrameSource
    from render.live import Stages
    from render.pair import Renderer

    if keeper is None:
        keeper, faces = _process_state(task.scenes)
    if stages is None:  # this task's own, the keeper's render stages included
        stages = keeper.stages = Stages()
    config = render_config()
    loads, updates = keeper.loads, keeper.updates

    def part(index, images, error=None):
        nonlocal loads, updates
        text, bad = (None, False) if error is None else error
        p = Part(index, images, text, bad, config, stages.as_dict(), keeper.loads - loads,
                 keeper.updates - updates)
        loads, updates = keeper.loads, keeper.updates
        return p

    works, errors = {}, {}
    for job in task.jobs:
        try:
            with stages.timer("face"):
                face = faces.get(job.stimulus)
            with stages.timer("frame"):
                source = FrameSource.for_stimulus(job.stimulus, face)
            works[job.index] = (Renderer(job.stimulus, variant=task.variant), source)
        except Exception as err:  # reported with the stimulus; the others go on
            _unless_ctrl_c(err)
            errors[job.index] = _error_text(err)
    without: dict = {}
    failed: dict = {}  # without-tear image id -> error
    for job in task.jobs:
        if job.index not in works:
            continue
        renderer, source = works[job.index]
        for t in job.stimulus.times:
            image_id = job.stimulus.image_id(t, False)
            if image_id in without or image_id in failed:
                continue
            try:
                with stages.timer("frame"):
                    frame = source.at(t, tears=False)
                without[image_id] = keeper.image(renderer, frame, with_tear=False)
            except Exception as err:
                _unless_ctrl_c(err)
                failed[image_id] = _error_text(err)
    yield part(None, without)
    _maybe_die()
    for job in sorted(task.jobs, key=_tear_set):
        stim = job.stimulus
        if job.index in errors:
            yield part(job.index, {}, errors[job.index])
            continue
        missing = [failed[i] for t in stim.times if (i := stim.image_id(t, False)) in failed]
        if missing:
            yield part(job.index, {}, missing[0])
            continue
        renderer, source = works[job.index]
        images = {}
        try:
            for t in stim.times:
                with stages.timer("frame"):
                    frame = source.at(t)
                with stages.timer("check"):
                    frame.check_tears()
                images[stim.image_id(t, True)] = keeper.image(renderer, frame, with_tear=True)
        except Exception as err:
            _unless_ctrl_c(err)
            yield part(job.index, {}, _error_text(err))
            continue
        yield part(job.index, images)


def render_task(task: Task) -> list:
    """:func:`iter_task`'s parts as a list (what a Dask worker returns)."""
    return list(iter_task(task))


def _maybe_die() -> None:
    path = os.environ.get(KILL_ONCE_ENV)
    if path and not os.path.exists(path):
        Path(path).write_text(str(os.getpid()))
        os._exit(17)


# -- Dask ---------------------------------------------------------------------------------------

def local_threads(workers: int) -> int:
    """Dr.Jit threads for each of ``workers`` local worker processes: the cores shared out."""
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, int(cores or 1) // int(workers))


try:
    from distributed.diagnostics.plugin import WorkerPlugin as _WorkerPlugin
except ImportError:  # dask is optional until a study asks for workers
    _WorkerPlugin = object


class FxgenWorkerPlugin(_WorkerPlugin):
    """Set up each worker as it starts: the Mitsuba variant and Dr.Jit's thread count.

    ``threads`` None: the CPUs this worker may use (``sched_getaffinity``: a SLURM or PBS job's
    own) shared among the workers on its host.
    """

    name = "fxgen"

    def __init__(self, variant: str | None, threads: int | None = None,
                 workers_per_host: dict | None = None):
        self.variant = variant
        self.threads = threads
        self.workers_per_host = dict(workers_per_host or {})

    def setup(self, worker):
        import drjit as dr

        from render.variants import use_variant

        threads = self.threads
        if threads is None:
            host = worker.address.rsplit(":", 1)[0]
            threads = local_threads(self.workers_per_host.get(host, 1))
        dr.set_thread_count(int(threads))
        use_variant(self.variant or "auto")


#: The most bytes a Dask scheduler's opening handshake may announce (it is a few hundred).
HANDSHAKE_MAX_BYTES = 1 << 20


def probe_scheduler(address: str, timeout: float = CONNECT_TIMEOUT_S) -> None:
    """:class:`InputError` unless something at ``tcp://HOST:PORT`` opens as a Dask scheduler
    does, within ``timeout`` seconds: on a new connection it sends its handshake first, a
    message framed by its length as an 8-byte little-endian count (distributed's TCP comm).
    Dask's client waits for ever on a server that sends nothing (a web server waiting for its
    request), and reads a text banner's first bytes as a length of exabytes; this check
    refuses both. Other schemes (tls, ws, inproc) are left to the client."""
    import socket
    import struct
    import time as _time

    scheme, _, rest = address.partition("://")
    if scheme != "tcp":
        return
    host, _, port = rest.rstrip("/").rpartition(":")
    if not host:
        host, port = rest.rstrip("/"), "8786"
    deadline = _time.monotonic() + timeout

    def receive(sock, n: int) -> bytes:
        data = b""
        while len(data) < n:
            left = deadline - _time.monotonic()
            if left <= 0:
                raise TimeoutError
            sock.settimeout(left)
            chunk = sock.recv(n - len(data))
            if not chunk:
                raise ConnectionError("the server closed the connection")
            data += chunk
        return data

    try:
        with socket.create_connection((host.strip("[]"), int(port)), timeout=timeout) as sock:
            (size,) = struct.unpack("<Q", receive(sock, 8))
            if not 0 < size <= HANDSHAKE_MAX_BYTES:
                raise ValueError(f"its first bytes announce a message of {size} bytes")
            receive(sock, size)
    except TimeoutError:
        raise InputError(f"--scheduler {address}: the server there sent no Dask handshake within "
                         f"{timeout:g} s (expected a Dask scheduler, e.g. from `dask scheduler`)") from None
    except ValueError as err:
        raise InputError(f"--scheduler {address}: the server there does not speak Dask's "
                         f"protocol ({err})") from None
    except OSError as err:
        raise InputError(f"--scheduler {address}: no Dask scheduler answered within {timeout:g} s "
                         f"({err})") from None


class DaskPool:
    """Tasks on Dask distributed: a local cluster of ``workers`` processes, or the running
    cluster at ``scheduler``."""

    def __init__(self, *, workers: int | None = None, scheduler: str | None = None,
                 variant: str | None = None):
        try:
            import dask
            from distributed import Client, LocalCluster
        except ImportError:
            raise InputError("--workers/--scheduler need Dask distributed: pip install "
                             "'distributed'") from None
        self.cluster = None
        if scheduler is not None:
            if not ADDRESS.match(scheduler):
                raise InputError(f"--scheduler {scheduler!r}: expected a Dask scheduler address "
                                 "such as tcp://HOST:8786")
            probe_scheduler(scheduler)
            try:
                self.client = Client(scheduler, timeout=f"{CONNECT_TIMEOUT_S}s")
            except (OSError, TimeoutError) as err:
                raise InputError(f"--scheduler {scheduler}: no Dask scheduler answered within "
                                 f"{CONNECT_TIMEOUT_S} s ({err})") from None
            except Exception as err:  # what a peer that is not Dask makes the client raise
                raise InputError(f"--scheduler {scheduler}: the server there does not speak "
                                 f"Dask's protocol ({type(err).__name__}: {err})") from None
            per_host: dict = {}
            for addr in self.client.scheduler_info(n_workers=-1)["workers"]:
                host = addr.rsplit(":", 1)[0]
                per_host[host] = per_host.get(host, 0) + 1
            plugin = FxgenWorkerPlugin(variant, None, per_host)
            self.where = scheduler
        else:
            if workers is None or int(workers) < 1:
                raise InputError(f"--workers {workers}: expected at least 1 worker process")
            with dask.config.set({"distributed.scheduler.allowed-failures": ALLOWED_FAILURES,
                                  "distributed.worker.multiprocessing-method": "spawn"}):
                self.cluster = LocalCluster(n_workers=int(workers), threads_per_worker=1,
                                            processes=True, dashboard_address=None,
                                            silence_logs=logging.ERROR)
            self.client = Client(self.cluster)
            plugin = FxgenWorkerPlugin(variant, local_threads(int(workers)))
            self.where = f"{workers} local worker process{'es' if int(workers) > 1 else ''}"
        self.client.register_plugin(plugin)

    def run(self, tasks):
        """Submit every task; yield (task, parts or None, error or None) as each finishes."""
        from distributed import as_completed

        futures = {self.client.submit(render_task, t, key=t.key, pure=False): t for t in tasks}
        try:
            for fut in as_completed(list(futures)):
                task = futures[fut]
                try:
                    yield task, fut.result(), None
                except Exception as err:  # KilledWorker: died ALLOWED_FAILURES + 1 times
                    yield task, None, _error_text(err)[0]
        finally:
            for fut in futures:
                fut.cancel()

    def close(self) -> None:
        start = _time.perf_counter()
        try:
            self.client.close()
        finally:
            if self.cluster is not None:
                self.cluster.close()
        log.info("Dask closed in %.1f s", _time.perf_counter() - start)

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False

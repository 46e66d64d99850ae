"""How many CPU threads the body model's work runs on, chosen for the situation in one place.

Every parallel region of the body model (torch's intra-op threads, OpenMP underneath) ends in a
barrier: its threads wait for each other. When another process keeps one core busy, a thread of ours
shares that core and every region waits for it; measured with ``latenthuman bench track`` on a
2-core machine, tracking ran at 11.6 frames/s on two threads alone, 3.1 beside one busy core, and 7.7
on one thread beside it. So the rule (:func:`choose`) is:

- the cores this process may use: its CPU affinity, capped by a container's CPU quota (cgroup v2
  ``cpu.max`` or v1 ``cpu.cfs_quota_us``);
- minus the cores other processes keep busy, measured from ``/proc/stat`` over a short sample
  (minus this process's own time, so a re-check during our own work is not fooled by it);
- minus ``reserve`` cores left to the host application (inside Blender's UI: one for Blender's
  viewport, drivers and other add-ons);
- at least one thread. An explicit count (``--threads N``, the add-on's *CPU Threads*) overrides it.

:func:`running_on` applies a count to torch and, through threadpoolctl, to numpy's and scipy's BLAS
and OpenMP pools for the length of a ``with`` block, and restores the previous counts. Long work
(tracking, training) re-checks the load every few seconds through :meth:`Threads.recheck`, so that a
render started beside a track slows it by a quarter instead of two thirds. Where ``/proc`` is missing
(macOS, Windows) the load is the 1-minute load average when the OS has one, else taken as zero.
"""

from __future__ import annotations

import os
import threading
import time
from contextlib import contextmanager
from dataclasses import dataclass

#: seconds of /proc/stat sampled when no recent sample exists (the first choice of a process)
SAMPLE_S = 0.25
#: a core counts as taken when other processes keep at least this fraction of it busy
BUSY_FRACTION = 0.5
#: an interval since the previous sample longer than this is stale: a fresh sample is taken
MAX_INTERVAL_S = 30.0


def parse_threads(value: str | int | None) -> int:
    """``--threads`` as the CLI takes it: ``auto`` (or 0, None) -> 0, else a positive count."""
    if value is None or str(value).strip().lower() in ("auto", "0", ""):
        return 0
    try:
        n = int(value)
    except ValueError:
        raise ValueError(f"--threads takes a number of threads or 'auto', not {value!r}") from None
    if n < 0:
        raise ValueError(f"--threads takes a positive number or 'auto', not {n}")
    return n


def _affinity_cpus() -> list[int] | None:
    try:
        return sorted(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return None


def cgroup_quota(root: str = "/sys/fs/cgroup") -> float | None:
    """The container's CPU quota in cores (cgroup v2 ``cpu.max``, v1 ``cpu.cfs_quota_us`` /
    ``cpu.cfs_period_us``), None when unlimited or not in a cgroup."""
    try:
        with open(os.path.join(root, "cpu.max")) as f:
            quota, period = f.read().split()[:2]
        return None if quota == "max" else int(quota) / int(period)
    except (OSError, ValueError):
        pass
    try:
        with open(os.path.join(root, "cpu", "cpu.cfs_quota_us")) as f:
            quota_us = int(f.read())
        with open(os.path.join(root, "cpu", "cpu.cfs_period_us")) as f:
            period_us = int(f.read())
        return None if quota_us <= 0 else quota_us / period_us
    except (OSError, ValueError):
        return None


def usable_cores() -> int:
    """Cores this process may run on: affinity, capped by the cgroup quota (rounded up)."""
    cpus = _affinity_cpus()
    n = len(cpus) if cpus else (os.cpu_count() or 1)
    quota = cgroup_quota()
    if quota is not None:
        n = min(n, max(1, int(quota + 0.999)))
    return max(1, n)


def _read_proc(cpus: list[int] | None) -> tuple[float, float] | None:
    """(busy ticks of the given CPUs (all when None), this process's own ticks) or None."""
    try:
        with open("/proc/stat") as f:
            lines = f.read().splitlines()
        with open("/proc/self/stat") as f:
            own_fields = f.read().rsplit(")", 1)[1].split()
    except OSError:
        return None
    wanted = None if cpus is None else {f"cpu{c}" for c in cpus}
    busy = 0.0
    for line in lines:
        name, *vals = line.split()
        if not name.startswith("cpu") or name == "cpu" or (wanted is not None and name not in wanted):
            continue
        v = [float(x) for x in vals[:8]]  # user nice system idle iowait irq softirq steal
        busy += v[0] + v[1] + v[2] + v[5] + v[6] + v[7]  # a hypervisor's steal is a core taken, too
    own = float(own_fields[11]) + float(own_fields[12])  # utime, stime (fields 14, 15 of stat(5))
    return busy, own


def cpu_times() -> tuple[float, float] | None:
    """(busy ticks, stolen ticks) of the whole machine so far (/proc/stat's first line), None without /proc."""
    try:
        with open("/proc/stat") as f:
            v = [float(x) for x in f.readline().split()[1:9]]
    except (OSError, ValueError):
        return None
    return v[0] + v[1] + v[2] + v[5] + v[6], v[7]


def stolen_share(before: tuple[float, float] | None, after: tuple[float, float] | None) -> float | None:
    """The share of the CPU time between two :func:`cpu_times` that a hypervisor gave to other guests while this
    machine wanted it (steal): on a shared VM what makes the same benchmark run up to twice as long."""
    if before is None or after is None:
        return None
    busy, steal = after[0] - before[0], after[1] - before[1]
    return steal / (busy + steal) if busy + steal > 0 else 0.0


class LoadSampler:
    """Cores kept busy by *other* processes, from the difference of two ``/proc`` snapshots: the
    first call waits :data:`SAMPLE_S`; later calls use the time since the previous one (re-checks
    during long work cost nothing)."""

    def __init__(self) -> None:
        self._cpus = _affinity_cpus()
        self._last: tuple[float, tuple[float, float]] | None = None
        self._hz = float(os.sysconf("SC_CLK_TCK")) if hasattr(os, "sysconf") else 100.0

    def _snapshot(self):
        snap = _read_proc(self._cpus)
        return None if snap is None else (time.monotonic(), snap)

    def busy_others(self) -> float:
        now = self._snapshot()
        if now is None:
            try:
                return max(0.0, os.getloadavg()[0])
            except (AttributeError, OSError):
                return 0.0
        if self._last is None or not 0.1 <= now[0] - self._last[0] <= MAX_INTERVAL_S:
            self._last = now  # no usable interval since the last sample: take a fresh one
            time.sleep(SAMPLE_S)
            now = self._snapshot()
        (t0, (busy0, own0)), (t1, (busy1, own1)) = self._last, now
        self._last = now
        ticks = (t1 - t0) * self._hz
        return max(0.0, ((busy1 - busy0) - (own1 - own0)) / max(ticks, 1e-9))


_sampler: LoadSampler | None = None


def _shared_sampler() -> LoadSampler:
    global _sampler
    if _sampler is None:
        _sampler = LoadSampler()
    return _sampler


@dataclass
class ThreadChoice:
    threads: int
    cores: int  #: usable cores (affinity, cgroup quota)
    busy: float  #: cores other processes kept busy when it was chosen
    reserve: int  #: cores left to the host application
    explicit: bool  #: the count was given, not chosen

    def describe(self) -> str:
        s = f"{self.threads} thread{'s' if self.threads != 1 else ''}"
        if self.explicit:
            return f"{s} (set)"
        extra = f", {self.reserve} left to the application" if self.reserve else ""
        return f"{s} (auto: {self.cores} cores, {self.busy:.1f} busy with other work{extra})"


def choose(requested: int = 0, reserve: int = 0, sampler: LoadSampler | None = None) -> ThreadChoice:
    """The thread count for work starting now (see the module's rule); ``requested`` > 0 wins."""
    cores = usable_cores()
    if requested > 0:
        return ThreadChoice(requested, cores, 0.0, reserve, True)
    busy = (sampler or _shared_sampler()).busy_others()
    taken = int(busy + (1.0 - BUSY_FRACTION))
    return ThreadChoice(max(1, min(cores, cores - taken - reserve)), cores, busy, reserve, False)


def set_threads(n: int) -> None:
    """Set torch's intra-op threads and numpy's/scipy's BLAS and OpenMP pools to ``n`` (process-wide
    for the pools; torch's count is also what threads started later inherit)."""
    torch = _torch()
    if torch is not None and torch.get_num_threads() != n:
        torch.set_num_threads(n)
    try:
        from threadpoolctl import threadpool_limits
    except ImportError:  # optional: without it the BLAS pools keep their own count
        return
    threadpool_limits(n)


class Threads:
    """The count a piece of work runs on; :meth:`recheck` re-chooses an automatic count when the
    load changed (at most every ``every_s`` seconds)."""

    def __init__(self, choice: ThreadChoice, every_s: float = 3.0) -> None:
        self.choice, self.every_s = choice, every_s
        self._checked = time.monotonic()
        self.changes = 0

    @property
    def threads(self) -> int:
        return self.choice.threads

    def recheck(self) -> int:
        if self.choice.explicit or time.monotonic() - self._checked < self.every_s:
            return self.choice.threads
        self._checked = time.monotonic()
        new = choose(0, self.choice.reserve)
        if new.threads != self.choice.threads:
            set_threads(new.threads)
            self.changes += 1
        self.choice = new
        return new.threads


def _torch():
    """torch, or None where it is not installed (the add-on's dependency installer runs work, too)."""
    try:
        import torch
    except ImportError:
        return None
    return torch


_active = threading.local()


def current() -> Threads | None:
    """The :class:`Threads` of the innermost :func:`running_on` block of the calling thread."""
    return getattr(_active, "threads", None)


@contextmanager
def running_on(requested: int = 0, reserve: int = 0):
    """``with running_on(cfg.threads) as th:`` the work inside runs on ``requested`` threads, or (0)
    on the enclosing block's count, or on a freshly chosen one (:func:`choose`); torch and, through
    threadpoolctl, the BLAS and OpenMP pools. The previous counts come back afterwards. Yields
    :class:`Threads`. Entry points (the CLI's commands, the add-on's workers) open one block around
    the whole job, so the core functions inside inherit it."""
    outer = current()
    if requested <= 0 and outer is not None:
        yield outer
        return
    torch = _torch()
    before = torch.get_num_threads() if torch is not None else None
    th = Threads(choose(requested, reserve))
    try:
        from threadpoolctl import threadpool_limits

        pools = threadpool_limits(th.threads)  # restores the pools' counts on exit
    except ImportError:
        pools = None
    if torch is not None and torch.get_num_threads() != th.threads:
        torch.set_num_threads(th.threads)
    _active.threads = th
    try:
        yield th
    finally:
        _active.threads = outer
        if torch is not None and torch.get_num_threads() != before:
            torch.set_num_threads(before)
        if pools is not None:
            pools.restore_original_limits()

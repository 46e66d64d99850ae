"""core.threads: the CPU thread count chosen for the situation (usable cores, other programs' load,
a core left to the host application) and applied to torch and the BLAS pools."""

import subprocess
import sys
import threading
import time

import pytest
import torch
from latenthuman.core import threads


class FakeSampler:
    def __init__(self, busy: float) -> None:
        self.busy = busy

    def busy_others(self) -> float:
        return self.busy


@pytest.fixture
def two_cores(monkeypatch):
    monkeypatch.setattr(threads, "usable_cores", lambda: 2)


def test_parse_threads_takes_auto_or_a_positive_count():
    assert threads.parse_threads("auto") == 0 and threads.parse_threads(None) == 0
    assert threads.parse_threads("3") == 3 and threads.parse_threads(2) == 2
    for bad in ("-1", "many", "1.5"):
        with pytest.raises(ValueError, match="threads"):
            threads.parse_threads(bad)


def test_cgroup_quota_reads_v2_and_v1_limits(tmp_path):
    v2 = tmp_path / "v2"
    v2.mkdir()
    (v2 / "cpu.max").write_text("max 100000\n")
    assert threads.cgroup_quota(str(v2)) is None
    (v2 / "cpu.max").write_text("150000 100000\n")
    assert threads.cgroup_quota(str(v2)) == pytest.approx(1.5)
    v1 = tmp_path / "v1" / "cpu"
    v1.mkdir(parents=True)
    (v1 / "cpu.cfs_quota_us").write_text("200000\n")
    (v1 / "cpu.cfs_period_us").write_text("100000\n")
    assert threads.cgroup_quota(str(tmp_path / "v1")) == pytest.approx(2.0)
    (v1 / "cpu.cfs_quota_us").write_text("-1\n")
    assert threads.cgroup_quota(str(tmp_path / "v1")) is None
    assert threads.cgroup_quota(str(tmp_path / "nothing")) is None


def test_the_rule_leaves_busy_cores_and_the_applications_core(two_cores):
    assert threads.choose(0, 0, FakeSampler(0.0)).threads == 2
    assert threads.choose(0, 0, FakeSampler(0.3)).threads == 2  # a light background task keeps both
    busy = threads.choose(0, 0, FakeSampler(1.1))
    assert busy.threads == 1 and "1.1 busy" in busy.describe()
    assert threads.choose(0, 0, FakeSampler(5.0)).threads == 1  # never fewer than one
    ui = threads.choose(0, 1, FakeSampler(0.0))
    assert ui.threads == 1 and "left to the application" in ui.describe()
    explicit = threads.choose(3, 1, FakeSampler(2.0))
    assert explicit.threads == 3 and explicit.explicit and explicit.describe() == "3 threads (set)"


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="/proc is Linux's")
def test_the_sampler_sees_another_process_but_not_its_own_work():
    sampler = threads.LoadSampler()
    sampler.busy_others()
    time.sleep(0.5)
    idle = sampler.busy_others()  # what other programs already keep busy (CI: ~0)
    if idle > 0.4:
        pytest.skip(f"other programs keep {idle:.1f} cores busy: the sampler cannot be told apart from them now")
    stop = threading.Event()

    def spin() -> None:  # this process's own work must not count as another program's load
        while not stop.is_set():
            pass

    own = threading.Thread(target=spin)
    own.start()
    try:
        sampler.busy_others()
        time.sleep(0.5)
        assert sampler.busy_others() < idle + 0.5
    finally:
        stop.set()
        own.join()
    other = subprocess.Popen([sys.executable, "-c", "while True: pass"])
    try:
        time.sleep(0.3)
        sampler.busy_others()
        time.sleep(0.6)
        assert sampler.busy_others() > idle + 0.6
    finally:
        other.kill()
        other.wait()


def test_running_on_applies_the_count_restores_it_and_nests():
    threadpoolctl = pytest.importorskip("threadpoolctl")
    before = torch.get_num_threads()
    with threads.running_on(1) as th:
        assert th.threads == 1 and torch.get_num_threads() == 1
        assert all(p["num_threads"] == 1 for p in threadpoolctl.threadpool_info())
        with threads.running_on(0) as inner:  # a core function inside inherits the entry point's count
            assert inner is th and torch.get_num_threads() == 1
        with threads.running_on(2) as explicit:  # an explicit count wins, and comes back afterwards
            assert explicit.threads == 2 and torch.get_num_threads() == 2
        assert torch.get_num_threads() == 1 and threads.current() is th
    assert torch.get_num_threads() == before and threads.current() is None


def test_long_work_rechecks_the_load(two_cores, monkeypatch):
    fake = FakeSampler(0.0)
    monkeypatch.setattr(threads, "_shared_sampler", lambda: fake)
    before = torch.get_num_threads()
    try:
        with threads.running_on(0) as th:
            th.every_s = 0.0
            assert th.threads == 2 and torch.get_num_threads() == 2
            fake.busy = 1.2  # a render starts beside the work
            assert th.recheck() == 1 and torch.get_num_threads() == 1 and th.changes == 1
            fake.busy = 0.0
            assert th.recheck() == 2 and torch.get_num_threads() == 2
        with threads.running_on(2) as fixed:
            fixed.every_s = 0.0
            fake.busy = 1.2
            assert fixed.recheck() == 2 and torch.get_num_threads() == 2  # an explicit count stays
    finally:
        torch.set_num_threads(before)


def test_the_cli_takes_threads_and_a_benchmark_load():
    from latenthuman.cli import build_parser

    p = build_parser()
    assert p.parse_args(["fit", "scan.ply", "--out", "o.npz", "--threads", "auto"]).threads == 0
    args = p.parse_args(["bench", "track", "--threads", "1", "--load", "1"])
    assert args.threads == 1 and args.load == 1 and args.print_threads
    with pytest.raises(SystemExit):
        p.parse_args(["bench", "extract", "--threads", "lots"])


def test_a_benchmark_load_is_running_when_the_count_is_chosen(two_cores):
    """``--load 1``: the busy process starts before the thread count is chosen, so auto sees it."""
    from argparse import Namespace

    from latenthuman.cli.bench import busy_cores

    with busy_cores(Namespace(load=1)):
        time.sleep(0.3)
        chosen = threads.choose(0, 0, threads.LoadSampler())
    assert chosen.threads == 1, chosen.describe()

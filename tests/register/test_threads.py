"""Registration the same every run: Open3D on one thread, pairs on threads of our own."""

import threading
import time

import open3d as o3d
import pytest

from scanalign.register.cloud import ScanCloud
from scanalign.register.icp import refine_icp
from scanalign.register.options import IcpOptions
from scanalign.register.threads import deterministic_open3d, map_in_threads
from tests.register.scenes import cached_turntable, gt_T_1_from_0, perturbed


class TestDeterministicOpen3d:
    def test_one_thread_inside_and_the_count_restored_after(self):
        before = o3d.utility.get_max_threads()
        with deterministic_open3d():
            assert o3d.utility.get_max_threads() == 1
        assert o3d.utility.get_max_threads() == before

    def test_restored_after_an_error(self):
        before = o3d.utility.get_max_threads()
        with pytest.raises(RuntimeError), deterministic_open3d():
            raise RuntimeError("boom")
        assert o3d.utility.get_max_threads() == before

    def test_icp_sliding_from_a_wrong_start_ends_the_same_every_run(self):
        # 40 degrees off, ICP slides far: on Open3D's threads this ends a little
        # differently every run (10 of 10 runs differed when this test was written).
        view0, view1 = cached_turntable(2, 60)
        source = ScanCloud.from_view(view0)
        target = ScanCloud.from_view(view1, source.size)
        start = perturbed(gt_T_1_from_0(view0, view1), view0, 40.0, shift=0.05 * source.size)

        def run(_):
            return refine_icp(source, target, start, IcpOptions()).T_1_from_0.tobytes()

        with deterministic_open3d():
            assert len(set(map_in_threads(run, range(6)))) == 1


class TestMapInThreads:
    def test_results_in_the_items_order(self):
        def slow_for_small(x):
            time.sleep(0.02 * (5 - x))
            return x * x
        assert list(map_in_threads(slow_for_small, range(5))) == [0, 1, 4, 9, 16]

    def test_runs_on_several_threads_at_once(self):
        running, peak, lock = [0], [0], threading.Lock()

        def work(_):
            with lock:
                running[0] += 1
                peak[0] = max(peak[0], running[0])
            time.sleep(0.05)
            with lock:
                running[0] -= 1
        list(map_in_threads(work, range(4), workers=2))
        assert peak[0] == 2

    def test_one_worker_runs_in_the_callers_thread(self):
        caller = threading.get_ident()
        assert set(map_in_threads(lambda _: threading.get_ident(), range(3), workers=1)) == {caller}

    def test_an_error_is_raised_at_its_turn(self):
        def fail_on_two(x):
            if x == 2:
                raise ValueError("two")
            return x
        results = map_in_threads(fail_on_two, range(4))
        assert [next(results), next(results)] == [0, 1]
        with pytest.raises(ValueError, match="two"):
            next(results)

    def test_stopping_early_cancels_the_items_not_started(self):
        started = []

        def work(x):
            started.append(x)
            time.sleep(0.05)
            return x
        results = map_in_threads(work, range(20), workers=2)
        assert next(results) == 0
        results.close()
        assert len(started) < 20

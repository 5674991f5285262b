"""Every kernel runs clean under Oclgrind's out-of-bounds, data-race and uninitialised-value checks, on
the shapes the runtime's graphs use (scaled to Oclgrind's 32 KB local memory)."""
import pytest

from cellsim.cost.counter import harness_job, oclgrind_problems, run_worker
from cellsim.kernels.registry import FUNCTIONS

SHAPES = [
    ("stream", {"nbytes": 64 << 10, "chunk": 8192}),
    ("stream", {"nbytes": 48 << 10, "chunk": 4096, "buffers": 3, "spes": 3}),
    ("read", {"nbytes": 64 << 10, "chunk": 8192, "work_items": 4}),
    ("gather", {"rows": 512, "per_task": 64}),
    ("exchange", {"pairs": 2, "nbytes": 8192}),
    ("sgemm", {"n": 64, "kb": 32}),
]


@pytest.mark.parametrize("builder,kwargs", SHAPES, ids=[f"{b}-{i}" for i, (b, _) in enumerate(SHAPES)])
def test_graph_runs_clean_under_oclgrind(oclgrind, builder, kwargs):
    res, _, log = run_worker({"type": "graph", "builder": builder, "kwargs": kwargs, "work_items": 4},
                             checks=True)
    assert res["exact"], f"{builder} result differs from numpy under Oclgrind"
    assert "Oclgrind" in res["device"]
    found = oclgrind_problems(log)
    assert not found, "\n\n".join(found[:5])


def test_a_real_fault_is_reported(oclgrind):
    """The check is not vacuous: an out-of-bounds local-store read is caught (the harness reading past its
    local buffer)."""
    spec = FUNCTIONS[("stream", 0)]
    ls_bytes, src, dst, n, arg = spec.layout(1024)
    job = harness_job(spec, (1024,))
    job["runs"] = [[ls_bytes, src, dst + 512, n, arg]]   # dst runs 512 B past the local buffer
    _, _, log = run_worker(job, checks=True)
    assert any("Invalid" in b for b in oclgrind_problems(log))


def test_cost_harnesses_run_clean_under_oclgrind(oclgrind):
    """Each registered compute function, as counted by `cellsim calibrate`, is clean too."""
    for (kernel, fn), spec in sorted(FUNCTIONS.items()):
        _, _, log = run_worker(harness_job(spec, spec.sizes[:1]), checks=True)
        found = oclgrind_problems(log)
        assert not found, f"{kernel}.{spec.name}: " + "\n\n".join(found[:5])


def test_tree_kernels_run_clean_under_oclgrind(oclgrind):
    """kernels/treedist.cl (the tree builder's host kernels) equals numpy and is clean under the checks."""
    res, _, log = run_worker({"type": "treedist"}, checks=True)
    assert res["exact"] and "Oclgrind" in res["device"]
    assert not oclgrind_problems(log)

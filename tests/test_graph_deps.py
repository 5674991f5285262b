"""Dependencies come from what every task declares: no declared cycle counts in the apps, no task without
declarations, and each consumer after the step that produces its input."""
from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from cellsim.errors import GraphError
from cellsim.graph import HostCall, TaskGraph

APPS = Path(__file__).resolve().parents[1] / "apps"


def test_no_declared_cycle_counts_in_the_apps():
    """Every PPE and SPE step of an app is a counted kernel: no ``cost=`` and no ``Cost(...)`` in apps/."""
    found = []
    for path in APPS.rglob("*.py"):
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call):
                name = getattr(node.func, "id", getattr(node.func, "attr", ""))
                if name == "Cost" or any(k.arg == "cost" for k in node.keywords):
                    found.append(f"{path.relative_to(APPS)}:{node.lineno}")
    assert not found, f"declared costs in the apps: {found}"


def _app_graphs(m):
    from cellsim.apps.face.makeup import makeup_graph, makeup_layers
    from cellsim.apps.face.pose import timing_graph
    from cellsim.apps.face.timing import prep_graph
    from cellsim.apps.gesture.cascade import load_cascade
    from cellsim.apps.gesture.detect import build_graph
    from cellsim.apps.mocap import timing as mt
    from test_face import _posed
    mesh, cam, R, t, frame, P = _posed()
    out = [mt.bgsub_graph(m)[0], mt.features_graph(m, 48), mt.prior_graph(m, 2000, 32)[0],
           mt.level_graph(m, "level2", np.arange(0, 400, 3), 48, 2000, 900), mt.leaves_graph(m, 300, 2000),
           build_graph(m, [load_cascade("haarcascade_frontalface_default")], None, (320, 240))[0],
           prep_graph(m, 640, 480), timing_graph(m, [300, 280], 3, 12, 500, visibility=(3211, 6300, 1700)),
           makeup_graph(m, None, P, mesh, cam, makeup_layers("glam"))[0]]
    return out


def test_every_app_graph_declares_its_reads_and_writes(cell):
    for g in _app_graphs(cell):
        g.check()
        for t in g.tasks:
            if not t.is_spe:
                assert t.calls and not t.cost, f"{g.name}: PPE step {t.name!r} is not a kernel"


def test_the_raster_tasks_wait_for_the_projection_and_binning(cell):
    g = _app_graphs(cell)[-1]
    pb = g["project and bin"].index
    raster = [t for t in g.tasks if t.is_spe]
    assert raster and all(pb in g.ancestors(t.index) for t in raster)


def test_a_step_that_declares_no_output_is_refused(cell):
    g = TaskGraph(cell, "bad")
    src = g.region("src", nbytes=4096)
    g.ppe_step("reduce", None, reads=[src], calls=[HostCall("stream", 0, 4096, 8192)])
    with pytest.raises(GraphError, match="writes nothing"):
        g.check()
    g2 = TaskGraph(cell, "bad2")
    g2.ppe_step("floating", None, calls=[HostCall("stream", 0, 4096, 8192)])
    with pytest.raises(GraphError, match="no reads and no writes"):
        g2.check()


def test_a_consumer_declared_before_its_producer_does_not_wait_for_it(cell):
    """Order is program order: a reader added before the writer reads the old data (and the writer waits
    for it); added after, it waits for the writer."""
    g = TaskGraph(cell, "order")
    a = g.region("a", nbytes=4096)
    b = g.region("b", nbytes=4096)
    g.ppe_step("early reader", None, reads=[a], writes=[b], calls=[HostCall("stream", 0, 4096, 8192)])
    g.ppe_step("writer", None, writes=[a], calls=[HostCall("stream", 0, 4096, 4096)])
    g.ppe_step("late reader", None, reads=[a], writes=[b], calls=[HostCall("stream", 0, 4096, 8192)])
    early, w, late = g["early reader"].index, g["writer"].index, g["late reader"].index
    assert early in g.ancestors(w) and w in g.ancestors(late) and w not in g.ancestors(early)


@pytest.mark.parametrize("pad", [0, 40])
@pytest.mark.parametrize("case", ["get", "list element", "put", "list past the end", "no reads",
                                  "pipeline gather", "pipeline put"])
def test_a_transfer_outside_the_declared_regions_is_refused(cell, case, pad):
    """A plan may move only bytes its task declares (the dependencies come from the declarations): a get,
    one list element among many, a put, a list element running past its region's end, or a transfer
    among a pipeline's arrays (``DmaPlan.pipeline``, checked from its arrays) are refused, naming the
    command; spans inside overlapping declared regions are accepted. ``pad``: that many declared gets
    first, so that a long plan is checked from arrays and a short one command by command."""
    g = TaskGraph(cell, "undeclared")
    a, b, out = g.region("a", nbytes=8192), g.region("b", nbytes=4096), g.region("out", nbytes=4096)
    p = g.plan("t")
    buf, lst = p.ls.alloc("buf", 8192), p.ls.alloc("list", 8 * 64, align=8)
    reads, writes = [a.slice(0, 4096), a.slice(2048, 4096)], [out]     # overlapping: 0..6144 of a
    for k in range(pad):
        p.get(buf, a, 16, 5, buf_off=16 * k, src_off=16 * k)
    if pad:
        p.wait(5)
    if case == "get":
        p.get(buf, b, 128, 1)
    elif case == "list element":
        p.getl(buf, lst, [(a, 16 * i, 16) for i in range(40)] + [(a, 6144, 16)], 1)
    elif case == "put":
        p.get(buf, a, 128, 1)
        p.wait(1)
        p.put(buf, b, 128, 2)
    elif case == "list past the end":
        p.getl(buf, lst, [(a, 0, 16), (a, 6144 - 32, 48)], 1)
    elif case.startswith("pipeline"):
        import numpy as np
        from cellsim.plan import Gather, Scatter
        bufs = [buf, p.ls.alloc("buf1", 8192)]
        lists = [lst, p.ls.alloc("list1", 8 * 64, align=8)]
        item = np.repeat(np.arange(4), 3)
        offs = 16 * np.arange(12) + (6144 if case == "pipeline gather" else 0) * (np.arange(12) == 7)
        dst = 64 * np.arange(4) + (4096 if case == "pipeline put" else 0) * (np.arange(4) == 2)
        p.pipeline(bufs, lists, Gather((a,), item, np.zeros(12, np.int64), offs, np.full(12, 16)),
                   [[] for _ in range(4)], Scatter(b if case == "pipeline put" else out, tuple(bufs), np.arange(4),
                                                   np.arange(4) % 2, np.zeros(4, np.int64), dst % 4096,
                                                   np.full(4, 16)))
        if case == "pipeline put":
            writes = [b.slice(0, 128)]
    else:
        p.get(buf, a, 128, 1)
        reads = []
    p.wait_all()
    with pytest.raises(GraphError, match=r"task 't': (get|put|getl)l? '\w+' moves ea 0x[0-9a-f]+\+\d+, outside every region"):
        g.spe_task("t", "stream", p, reads=reads, writes=writes)
    ok = TaskGraph(cell, "declared")
    a = ok.region("a", nbytes=8192)
    q = ok.plan("t")
    buf, lst = q.ls.alloc("buf", 8192), q.ls.alloc("list", 8 * 64, align=8)
    q.getl(buf, lst, [(a, 16 * i, 16) for i in range(40)] + [(a, 6144 - 48, 48)], 1)
    q.wait_all()
    ok.spe_task("t", "stream", q, reads=[a.slice(0, 4096), a.slice(2048, 4096)], writes=[a.slice(0, 16)])


@pytest.mark.parametrize("short", [True, False])
def test_spe_tasks_refuses_the_first_task_that_moves_an_undeclared_byte(cell, short):
    """``spe_tasks`` checks several tasks' plans in one pass: it names the first task, in order, whose plan
    moves a byte outside its regions, that task's gets before its puts (as ``spe_task`` one at a time
    would), adds none of them when one is refused, and adds them all, with their dependencies, when every
    transfer is declared. ``short``: plans of a few commands (checked one by one) or long ones (from
    arrays)."""
    def build(bad):
        g = TaskGraph(cell, "batch")
        a, b, out = g.region("a", nbytes=8192), g.region("b", nbytes=4096), g.region("out", nbytes=4096)
        specs = []
        for s in range(4):
            p = g.plan(f"t{s}")
            buf = p.ls.alloc("buf", 4096)
            for k in range(2 if short else 40):
                p.get(buf, a, 16, 1, buf_off=16 * k, src_off=16 * k + 1024 * s)
            if bad.get(s) == "get":
                p.get(buf, b, 16, 1, buf_off=2048)
            p.wait(1)
            p.put(buf, out, 16, 2, dst_off=16 * s)
            if bad.get(s) == "put":
                p.put(buf, b, 16, 2, buf_off=16)
            p.wait_all()
            specs.append(dict(name=f"t{s}", kernel="stream", plan=p, reads=[a.slice(1024 * s, 1024)],
                              writes=[out.slice(16 * s, 16)]))
        return g, specs

    for bad, named in [({2: "get", 3: "get"}, "t2': get"), ({1: "put", 2: "get"}, "t1': put"),
                       ({3: "put"}, "t3': put"), ({0: "get", 3: "get"}, "t0': get")]:
        g, specs = build(bad)
        with pytest.raises(GraphError, match=named + r" '\w+' moves ea 0x[0-9a-f]+\+16, outside every region"):
            g.spe_tasks(specs)
        assert len(g) == 0
    g, specs = build({})
    tasks = g.spe_tasks(specs)
    assert [t.name for t in tasks] == ["t0", "t1", "t2", "t3"] and [t.index for t in tasks] == [0, 1, 2, 3]
    assert all(t.deps == () for t in tasks)                   # disjoint slices: no task waits for another

import pytest
from hypothesis import example, given, settings, strategies as st

from cellsim.errors import (DmaAlignmentError, DmaListError, DmaRangeError, DmaSizeError, DmaTagError,
                            LocalStoreOverflow, PlanError)
from cellsim.graph import TaskGraph
from cellsim.plan import DmaPlan, LocalStore, Op, check_transfer, parts_bytes, stream_plan


@pytest.fixture
def g(cell):
    return TaskGraph(cell, "t")


def test_rule_errors_name_task_buffer_value_and_limit(g):
    """Each MFC rule has its own exception whose message names the task, the buffer and the limit."""
    r = g.region("r", nbytes=1 << 20)
    p = g.plan("task7")
    b = p.ls.alloc("inbuf", 32768)
    with pytest.raises(DmaSizeError, match=r"task 'task7'.*'inbuf'.*20000 B exceeds the MFC limit of 16384"):
        p.get(b, r, 20000, 0)
    with pytest.raises(DmaSizeError, match="multiple of 16"):
        p.get(b, r, 24, 0)
    with pytest.raises(DmaAlignmentError, match="16-byte aligned"):
        p.get(b, r, 32, 0, src_off=8)
    with pytest.raises(DmaAlignmentError, match="naturally aligned"):
        p.get(b, r, 4, 0, buf_off=2, src_off=2)
    with pytest.raises(DmaAlignmentError, match="low 4 address bits"):
        p.get(b, r, 4, 0, buf_off=4, src_off=8)
    with pytest.raises(DmaTagError, match="tag 32 outside 0..31"):
        p.get(b, r, 128, 32)
    with pytest.raises(DmaRangeError, match="outside main-memory region 'r'"):
        p.get(b, r, 128, 0, src_off=(1 << 20) - 64)
    with pytest.raises(DmaRangeError, match="outside local-store buffer 'inbuf'"):
        p.get(b, r, 128, 0, buf_off=32768 - 64)


def test_small_transfers_follow_the_natural_alignment_rule(g):
    r = g.region("r", nbytes=4096)
    p = g.plan("t")
    b = p.ls.alloc("b", 256)
    for size in (1, 2, 4, 8):
        p.get(b, r, size, 0, buf_off=16 + size, src_off=32 + size)
    assert p.stats.commands == 4


def test_local_store_overflow_names_the_buffer_and_shortfall(cell):
    ls = LocalStore(cell, "big")
    ls.alloc("a", 128 << 10)
    with pytest.raises(LocalStoreOverflow) as e:
        ls.alloc("b", 100 << 10)
    msg = str(e.value)
    assert "task 'big'" in msg and "'b'" in msg and "262144" in msg and "32768 B reserved" in msg
    assert "short by" in msg
    # the figures add up, alignment padding included
    ls = LocalStore(cell, "pad")
    ls.alloc("a", 100)
    with pytest.raises(LocalStoreOverflow, match=r"32768 B reserved \+ 100 B of buffers already placed \+ "
                                                 r"229376 B \+ 28 B of alignment padding = 262272 B > local "
                                                 r"store 262144 B \(short by 128 B\)"):
        ls.alloc("b", 229376)


def test_a_slot_holds_each_items_parts_aligned_and_refuses_a_part_past_its_end(g):
    """``Buffer.parts`` lays one item's buffers in a slot ``parts_bytes`` sized for the largest item: two
    items whose biggest parts differ fit a slot smaller than their parts' maxima summed."""
    a, b = (100, 3000, 200), (2900, 100, 260)
    size = max(parts_bytes(a, 128), parts_bytes(b, 128))
    assert size == 128 * 25 + 200 < 2900 + 3000 + 260
    slot = g.plan("t").ls.alloc("slot", size)
    for sizes in (a, b):
        parts = slot.parts(("x", "y", "z"), sizes, 128)
        assert [p.size for p in parts] == list(sizes) and all(p.offset % 128 == 0 for p in parts)
        assert all(p.offset + p.size <= q.offset for p, q in zip(parts, parts[1:]))
        assert parts[-1].offset + parts[-1].size <= slot.offset + slot.size
    with pytest.raises(PlanError, match=r"buffer 'slot': part 'z' \(400 B at 3200\) does not fit its 3400 B"):
        slot.parts(("x", "y", "z"), (100, 3000, 400), 128)


def test_lists_check_length_and_each_element(g, cell):
    r = g.region("r", nbytes=1 << 20)
    p = g.plan("l")
    b = p.ls.alloc("rows", 64 << 10)
    lst = p.ls.alloc("list", 8 * 2049, align=8)
    with pytest.raises(DmaListError, match="list of 2049 elements; the MFC takes 1..2048"):
        p.getl(b, lst, [(r, 0, 16)] * 2049, 0)
    with pytest.raises(DmaAlignmentError, match="element 1"):
        p.getl(b, lst, [(r, 0, 128), (r, 136, 128)], 0)
    p.getl(b, lst, [(r, 0, 128), (r, 4096, 256)], 0)
    assert p.steps[-1].elements == ((r.ea, 128), (r.ea + 4096, 256))


def test_hazards_are_refused(g):
    """Computing on a buffer whose get has not been waited on, or refilling a buffer mid-put, is refused."""
    r = g.region("r", nbytes=4096)
    p = g.plan("h")
    b = p.ls.alloc("b", 1024)
    p.get(b, r, 1024, 3)
    with pytest.raises(PlanError, match="wait on tag 3 first"):
        p.compute(0, b, b, 1024)
    p.wait(3)
    p.compute(0, b, b, 1024)
    p.put(b, r, 1024, 4)
    with pytest.raises(PlanError, match="still in flight"):
        p.get(b, r, 1024, 5)
    with pytest.raises(PlanError, match="still in flight on tags"):
        p.finish()


def test_plans_need_a_cell_machine(pc):
    with pytest.raises(PlanError, match="Build the graph for cell-be"):
        DmaPlan(pc, "x")


def test_stream_plan_double_buffers(g):
    """A streaming plan overlaps the get of chunk i+1 with the compute of chunk i."""
    src, dst = g.region("a", nbytes=64 << 10), g.region("b", nbytes=64 << 10)
    p = stream_plan(g.plan("s"), src, dst, 16384, fn=0)
    ops = [s.op for s in p.steps]
    first_compute = ops.index(Op.COMPUTE)
    assert ops[:first_compute].count(Op.GET) == 2
    assert p.stats.bytes_in == p.stats.bytes_out == 64 << 10
    assert len(p.ls.buffers) == 2


def _legal(size, ls, ea):
    if size in (1, 2, 4, 8):
        return ls % size == 0 and ea % size == 0 and (ls & 15) == (ea & 15)
    return 16 <= size <= 16384 and size % 16 == 0 and ls % 16 == 0 and ea % 16 == 0


@settings(max_examples=400, deadline=None)
@given(size=st.one_of(st.sampled_from([1, 2, 4, 8, 16, 128, 16384, 16400]), st.integers(0, 20000)),
       ls=st.integers(0, 1 << 17), ea=st.integers(0, 1 << 24))
def test_transfer_rule_matches_the_mfc_definition(cell, size, ls, ea):
    """Property: check_transfer accepts exactly the transfers the MFC rules allow."""
    try:
        check_transfer("t", size, ls, ea, cell)
        ok = True
    except (DmaSizeError, DmaAlignmentError):
        ok = False
    assert ok == _legal(size, ls, ea)


@settings(max_examples=200, deadline=None)
@given(sizes=st.lists(st.integers(1, 96 << 10), min_size=1, max_size=8))
def test_local_store_budget_property(cell, sizes):
    """Property: buffers are placed 128-aligned, never overlap, and overflow exactly when they cannot fit."""
    ls = LocalStore(cell, "p")
    top = cell.spe.reserved_bytes
    placed = []
    for i, s in enumerate(sizes):
        base = -(-top // 128) * 128
        if base + s > cell.spe.local_store_bytes:
            with pytest.raises(LocalStoreOverflow):
                ls.alloc(f"b{i}", s)
            break
        b = ls.alloc(f"b{i}", s)
        assert b.offset == base and b.offset % 128 == 0
        placed.append(b)
        top = base + s
    for a, b in zip(placed, placed[1:]):
        assert a.offset + a.size <= b.offset
    assert ls.used <= cell.spe.local_store_bytes


def _pipeline(g, items, way):
    """Work through ``double_buffered`` (getl, compute, put per command: ``way`` "calls") or ``pipeline``
    (arrays): ``items`` is a list of (gathered element sizes, put sizes)."""
    import numpy as np
    from cellsim.plan import Gather, Scatter
    src, dst = g.region("src", nbytes=1 << 20), g.region("dst", nbytes=1 << 20)
    p = g.plan("t")
    bufs = [p.ls.alloc(f"in{k}", 8192) for k in range(2)]
    lists = [p.ls.alloc(f"list{k}", 8 * 64, align=8) for k in range(2)]
    outs = [p.ls.alloc(f"out{k}", 4096) for k in range(2)]
    els = [[(4096 * i + 64 * e, sz) for e, sz in enumerate(sizes)] for i, (sizes, _) in enumerate(items)]
    computes = [[dict(fn=0, src=bufs[i % 2], dst=outs[i % 2], size=sum(s), dst_size=sum(q) or 16, units=i,
                      arg=i, name="work")] for i, (s, q) in enumerate(items)]
    if way == "calls":
        def fetch(i):
            p.getl(bufs[i % 2], lists[i % 2], [(src, off, sz) for off, sz in els[i]], 1 + i % 2)

        def step(i):
            p.compute(**computes[i][0])
            o = 0
            for j, q in enumerate(items[i][1]):
                p.put(outs[i % 2], dst, q, 3 + i % 2, buf_off=o, dst_off=8192 * i + 256 * j)
                o += q
        p.double_buffered(len(items), fetch, step)
    else:
        it = np.array([i for i, e in enumerate(els) for _ in e], np.int64)
        gather = Gather((src,), it, np.zeros(len(it), np.int64), [off for e in els for off, _ in e],
                        [sz for e in els for _, sz in e])
        si = np.array([i for i, (_, q) in enumerate(items) for _ in q], np.int64)
        so = [o for _, q in items for o in np.cumsum([0, *q])[:-1]]
        sd = [8192 * i + 256 * j for i, (_, q) in enumerate(items) for j in range(len(q))]
        p.pipeline(bufs, lists, gather, computes,
                   Scatter(dst, tuple(outs), si, si % 2, so, sd, [x for _, q in items for x in q]))
    p.wait_all()
    return p


_QUADWORDS = st.lists(st.tuples(st.lists(st.sampled_from([16, 32, 48, 64]), min_size=1, max_size=12),
                                st.lists(st.sampled_from([16, 32, 128]), max_size=5)), min_size=1, max_size=7)
_ANY = st.lists(st.tuples(st.lists(st.sampled_from([16, 32, 48, 64, 1, 2, 4, 8]), min_size=1, max_size=12),
                          st.lists(st.sampled_from([16, 32, 128, 1, 2, 4, 8]), max_size=5)), min_size=1, max_size=7)


@settings(max_examples=60, deadline=None)
@given(st.one_of(_QUADWORDS, _ANY))
@example([([32, 16], [16])] * 5)                 # computes that repeat their buffer ranges (made directly)
def test_a_pipeline_from_arrays_is_the_same_plan_as_its_commands_one_by_one(cell, items):
    """``DmaPlan.pipeline`` gives the steps, statistics and in-flight state that ``double_buffered`` with
    ``getl``, ``compute`` and ``put`` give, small transfers (checked one by one) included, and the same
    refusal where a command breaks a rule."""
    out = []
    for way in ("calls", "arrays"):
        try:
            out.append(_pipeline(TaskGraph(cell, way), items, way))
        except (DmaSizeError, DmaAlignmentError, DmaRangeError, DmaListError) as e:
            out.append(type(e))
    a, b = out
    if isinstance(a, type) or isinstance(b, type):
        assert a == b
    else:
        assert a.steps == b.steps and a.stats == b.stats and a._inflight == b._inflight


def test_a_pipeline_refuses_shared_buffers_and_busy_tags(g):
    import numpy as np
    from cellsim.plan import Gather, Scatter
    src = g.region("src", nbytes=1 << 16)
    p = g.plan("t")
    b0, b1, l0 = p.ls.alloc("b0", 4096), p.ls.alloc("b1", 4096), p.ls.alloc("l0", 512, align=8)
    one = np.zeros(1, np.int64)
    gather, scatter = Gather((src,), one, one, one, one + 16), Scatter(src, (b0,), one[:0], one[:0], one[:0], one[:0], one[:0])
    with pytest.raises(PlanError, match="must not overlap"):
        p.pipeline([b0, b1], [l0, l0], gather, [[]], scatter)
    l1 = p.ls.alloc("l1", 512, align=8)
    p.get(b0, src, 16, 3, buf_off=2048)
    with pytest.raises(PlanError, match="in flight"):
        p.pipeline([b0, b1], [l0, l1], gather, [[]], scatter)
    p.wait(3)
    p.get(p.ls.alloc("other", 64), src, 16, 4)
    with pytest.raises(PlanError, match=r"tags \[4\] still have commands in flight"):
        p.pipeline([b0, b1], [l0, l1], gather, [[]], scatter)


def test_a_pipelines_list_elements_read_as_the_pairs_getl_makes():
    """``pipeline``'s lists keep their elements as arrays (``Pairs``): equal and hashed as the tuple of
    (ea, size) pairs ``getl`` makes, iterated as pairs of ints, and the same after a pickle."""
    import pickle
    import numpy as np
    from cellsim.plan import Pairs
    t = ((4096, 64), (8192, 16))
    p = Pairs(np.array(t, np.int64))
    assert p == t and t == p and hash(p) == hash(t) and list(p) == list(t) and len(p) == 2 and p[1] == (8192, 16)
    assert all(type(x) is int for pair in p for x in pair)
    q = pickle.loads(pickle.dumps(p))
    assert q == p and q == t and not Pairs(np.zeros((0, 2), np.int64))


def _many(cell, per_plan, together):
    """``per_plan``: each plan's items (as ``_pipeline``'s); built by one ``pipelines`` call over all the plans
    (``together``) or by ``pipeline`` on each. Returns the plans."""
    import numpy as np
    from cellsim.plan import Computes, Gather, Scatter, pipelines
    g = TaskGraph(cell, "many")
    src, dst = g.region("src", nbytes=1 << 20), g.region("dst", nbytes=1 << 20)
    plans, bufs, lists, outs = [], [], [], []
    for k, items in enumerate(per_plan):
        p = g.plan(f"t{k}")
        p.ls.alloc("pad", 128 * (k + 1))           # the plans' buffers at different offsets
        bufs.append(tuple(p.ls.alloc(f"in{j}", 8192) for j in range(2)))
        lists.append(tuple(p.ls.alloc(f"list{j}", 8 * 64, align=8) for j in range(2)))
        outs.append(tuple(p.ls.alloc(f"out{j}", 4096) for j in range(2)))
        plans.append(p)
    cols = {k: [] for k in ("it", "off", "sz", "si", "sb", "so", "sd", "ss", "ci", "cb", "csz", "cdsz", "cu")}
    base = 0
    for k, items in enumerate(per_plan):
        for i, (sizes, puts) in enumerate(items):
            cols["it"] += [base + i] * len(sizes)
            cols["off"] += [4096 * (i + 8 * k) + 64 * e for e in range(len(sizes))]
            cols["sz"] += sizes
            cols["si"] += [base + i] * len(puts)
            cols["sb"] += [i % 2] * len(puts)
            cols["so"] += [int(o) for o in np.cumsum([0, *puts])[:-1]]
            cols["sd"] += [8192 * (i + 8 * k) + 256 * j for j in range(len(puts))]
            cols["ss"] += puts
            cols["ci"].append(base + i)
            cols["cb"].append(i % 2)
            cols["csz"].append(sum(sizes))
            cols["cdsz"].append(sum(puts) or 16)
            cols["cu"].append(i)
        base += len(items)
    a = {k: np.array(v, np.int64) for k, v in cols.items()}
    gather = Gather((src,), a["it"], np.zeros(len(a["it"]), np.int64), a["off"], a["sz"])
    scatter = Scatter(dst, outs, a["si"], a["sb"], a["so"], a["sd"], a["ss"])
    computes = Computes(base, tuple((*i_, *o_) for i_, o_ in zip(bufs, outs)), a["ci"], 0, a["cb"], 2 + a["cb"],
                        a["csz"], dst_size=a["cdsz"], units=a["cu"], arg=a["cu"], names=("work",))
    counts = [len(items) for items in per_plan]
    if together:
        pipelines(plans, counts, bufs, lists, gather, computes, scatter)
    else:
        first = np.cumsum(counts) - counts
        for k, p in enumerate(plans):
            lo, hi = int(first[k]), int(first[k] + counts[k])

            def part(x, col):
                m = (col >= lo) & (col < hi)
                return x[m], m
            gi, gm = part(a["it"], a["it"])
            si, sm = part(a["si"], a["si"])
            ci, cm = part(a["ci"], a["ci"])
            p.pipeline(bufs[k], lists[k], Gather((src,), gi - lo, np.zeros(len(gi), np.int64), a["off"][gm], a["sz"][gm]),
                       Computes(counts[k], (*bufs[k], *outs[k]), ci - lo, 0, a["cb"][cm], 2 + a["cb"][cm], a["csz"][cm],
                                dst_size=a["cdsz"][cm], units=a["cu"][cm], arg=a["cu"][cm], names=("work",)),
                       Scatter(dst, outs[k], si - lo, a["sb"][sm], a["so"][sm], a["sd"][sm], a["ss"][sm]))
    for p in plans:
        p.wait_all()
    return plans


@settings(max_examples=40, deadline=None)
@given(st.lists(_QUADWORDS, min_size=1, max_size=4))
def test_pipelines_over_many_plans_give_each_plan_what_pipeline_gives_it_alone(cell, per_plan):
    """``pipelines`` lays out every plan's items in one pass: each plan gets the steps, statistics, in-flight
    state, declared-transfer arrays and encoded records that ``pipeline`` gives it alone; and a plan's records
    encoded from the arrays equal those encoded from its ``Step`` tuples (the models' form)."""
    import numpy as np
    from types import SimpleNamespace
    from cellsim.runtime.executor import encode_plan
    one, many = _many(cell, per_plan, False), _many(cell, per_plan, True)
    for a, b in zip(one, many):
        enc = encode_plan(SimpleNamespace(plan=b), 5)
        assert b._blocks                              # still arrays
        assert a.steps == b.steps and a.stats == b.stats and a._inflight == b._inflight
        assert not b._blocks                          # made into steps when read
        for x, y in zip(a.piped, b.piped):
            assert x[:2] == y[:2] and all(np.array_equal(u, v) for q, r in zip(x[2:], y[2:]) for u, v in zip(q, r))
        again = encode_plan(SimpleNamespace(plan=b), 5)    # now from the Step tuples
        assert all(np.array_equal(u, v) for u, v in zip(enc, again))


def test_a_pipeline_refuses_a_compute_on_the_buffer_the_next_item_fills(g):
    """A compute of item i that writes the buffer item i + 1's list is filling is refused by ``pipeline`` as by
    ``double_buffered`` with ``compute``, naming the same step and the list's tag; so is a put from it."""
    import numpy as np
    from cellsim.plan import Gather, Scatter
    src, dst = g.region("src", nbytes=1 << 16), g.region("dst", nbytes=1 << 16)
    msgs = []
    for way in ("calls", "arrays", "put"):
        p = g.plan(f"t{way}")
        bufs = [p.ls.alloc(f"in{k}", 1024) for k in range(2)]
        lists = [p.ls.alloc(f"list{k}", 64, align=8) for k in range(2)]
        out = p.ls.alloc("out", 1024)
        wrong = [dict(fn=0, src=bufs[i % 2], dst=bufs[(i + 1) % 2], size=64, name="work") for i in range(3)]
        if way == "calls":
            with pytest.raises(PlanError) as e:
                p.double_buffered(3, lambda i: p.getl(bufs[i % 2], lists[i % 2], [(src, 64 * i, 64)], 1 + i % 2),
                                  lambda i: p.compute(**wrong[i]))
        else:
            it = np.arange(3)
            gather = Gather((src,), it, np.zeros(3, np.int64), 64 * it, np.full(3, 64))
            if way == "arrays":
                computes, sb = [[w] for w in wrong], (out,)
                scatter = Scatter(dst, sb, it[:0], it[:0], it[:0], it[:0], it[:0])
            else:                                 # each item put from the buffer the next one fills
                computes = [[dict(fn=0, src=bufs[i % 2], dst=bufs[i % 2], size=64)] for i in range(3)]
                scatter = Scatter(dst, tuple(bufs), it, (it + 1) % 2, np.zeros(3, np.int64), 64 * it, np.full(3, 64))
            with pytest.raises(PlanError) as e:
                p.pipeline(bufs, lists, gather, computes, scatter)
        msgs.append(str(e.value))
    assert "(step 3)" in msgs[0] and "in flight in getl 'in1' (tag 2)" in msgs[0]
    assert msgs[1] == msgs[0].replace("'tcalls'", "'tarrays'")
    assert "put 'in1' (step 4)" in msgs[2] and "in flight in getl 'in1' (tag 2)" in msgs[2]


def _piped_plan(cell, offsets):
    """One plan of 6 items by ``pipelines``, each item's list three elements (128, 48 and 32 B) read from
    ``offsets`` [18] of a source region, each item's 96 bytes put back. Returns (graph, plan, src, dst)."""
    import numpy as np
    from cellsim.plan import Computes, Gather, Scatter, pipelines
    g = TaskGraph(cell, "moved")
    src, dst = g.region("src", nbytes=1 << 16), g.region("dst", nbytes=1 << 12)
    p = g.plan("t0")
    bufs = tuple(p.ls.alloc(f"in{j}", 256) for j in range(2))
    lists = tuple(p.ls.alloc(f"list{j}", 8 * 4, align=8) for j in range(2))
    outs = tuple(p.ls.alloc(f"out{j}", 128) for j in range(2))
    it = np.repeat(np.arange(6), 3)
    gather = Gather((src,), it, np.zeros(18, np.int64), np.asarray(offsets, np.int64), np.tile([128, 48, 32], 6))
    computes = Computes(6, ((*bufs, *outs),), np.arange(6), 0, np.arange(6) % 2, 2 + np.arange(6) % 2, 96,
                        dst_size=96, units=1, names=("work",))
    scatter = Scatter(dst, (outs,), np.arange(6), np.arange(6) % 2, np.zeros(6, np.int64), 96 * np.arange(6),
                      np.full(6, 96, np.int64))
    pipelines([p], [6], [bufs], [lists], gather, computes, scatter)
    p.wait_all()
    return g, p, src, dst


def test_a_readdressed_plan_is_the_plan_built_at_its_addresses(cell):
    """``DmaPlan.readdressed`` (the matcher's plans each frame): a plan built by ``pipelines`` at some
    addresses, re-addressed to others, has the steps, statistics (its 128-byte alignment count taken
    again) and declared-transfer arrays of the plan built at those others, and the original is unchanged;
    addresses that break a rule or leave main memory are refused, naming the task and the element."""
    import numpy as np
    a = np.arange(18) * 256                               # all 128-byte aligned
    b = np.arange(18) * 272 + 16                          # quadword aligned, not 128
    _, pa, src, _ = _piped_plan(cell, a)
    _, pb, _, _ = _piped_plan(cell, b)
    moved = pa.readdressed(src.ea + b)
    assert moved.stats == pb.stats and moved.stats.misaligned128 > pa.stats.misaligned128
    assert all(np.array_equal(u, v) for u, v in zip(moved.piped[0][2], pb.piped[0][2]))
    assert moved.steps == pb.steps
    assert pa._blocks and pa.piped[0][2][0][0] == src.ea     # the original untouched
    with pytest.raises(DmaAlignmentError, match=r"task 't0'.*readdressed list element 4.*16-byte aligned"):
        pa.readdressed(src.ea + b + np.where(np.arange(18) == 4, 8, 0))
    with pytest.raises(DmaRangeError, match=r"task 't0'.*readdressed list element 17.*outside main memory"):
        pa.readdressed(src.ea + b + np.where(np.arange(18) == 17, cell.memory.bytes, 0))
    with pytest.raises(PlanError, match="17 addresses for 18 list elements"):
        pa.readdressed(b[:17])

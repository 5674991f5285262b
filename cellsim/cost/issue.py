"""Issue models: instruction histograms (from the counter) to cycles, one model per processor.

An instruction is keyed ``(opcode, lanes, lane_bytes, address_space)``. ``classify`` maps it to a class
(the table below); each model maps classes to its pipes and gives the cycles of a whole histogram as the
throughput bound of its busiest resource. Constants cite ``docs/REFERENCES.md``.

What costs nothing, on every model, and why:
* ``phi``, ``bitcast``: SSA and type artefacts, no machine instruction;
* ``sext``/``zext``/``trunc`` of scalars: the 64-bit address arithmetic of the counting host; the SPU's
  local-store addresses are 32-bit and x86-64 zero-extends 32-bit results implicitly;
* ``getelementptr`` up to the number of loads and stores: folded into the SPU's d-form/x-form and the
  x86's base+index addressing; any excess is an integer add;
* work-item builtins (``get_local_id``...) and ``barrier``: an SPU runs one work-item, they are constants.
Latency: the counter follows every dependency chain of the SPU's latencies (``SpuIssue.LATENCY``) through
the executed instructions and reports the longest (the ``@critical`` pseudo-instruction); the SPU model
takes the larger of that and its pipes' throughput. Branches: an SPU compiler hints each branch site one
way; the counter reports, per site, how often it went the minority way (``branch.miss``: the mispredicts
of the best static hint), and each pays the SPU's mispredict penalty. The same counting run follows the
K8's latencies (``@critical.k8``: an out-of-order core takes the larger of that chain and its pipes'
throughput) and runs the PPU's in-order dual-issue pipeline (``@inorder.ppu``, ``@issue.ppu``). Both have
dynamic branch predictors, charged the static-best mispredicts (``branch.miss``) at their own penalties.
"""
from __future__ import annotations

import re
from collections import Counter
from dataclasses import dataclass, field

from ..errors import CellsimError

INT = {"add", "sub", "and", "or", "xor", "icmp", "select"}
SHIFT = {"shl", "lshr", "ashr"}
FP = {"fadd", "fsub", "fmul", "fneg", "fcmp"}
FPCONV = {"sitofp", "uitofp", "fptosi", "fptoui", "fpext", "fptrunc"}
SHUFFLE = {"shufflevector", "extractelement", "insertelement"}
CONVERT = {"sext", "zext", "trunc"}
FREE = {"phi", "bitcast", "unreachable", "ptrtoint", "inttoptr", "freeze"}
BRANCH = {"br", "switch", "ret"}
FREE_CALLS = {"get_local_id", "get_local_size", "get_group_id", "get_num_groups", "get_global_id",
              "get_global_size", "barrier", "mem_fence",
              "llvm.lifetime"}     # a private array's lifetime markers: no instruction
FMA_CALLS = {"mad", "fma", "llvm.fmuladd", "llvm.fma"}
# builtins that are short instruction sequences: [(class, instructions)] per 128-bit register, as an SPU
# compiler expands them (the same sequences are charged on the PPE and K8 models)
EXPANSIONS = {
    "add_sat": [("int", 3)], "sub_sat": [("int", 3)],      # add, compare, select: no saturating add on an SPU
    "max": [("int", 2)], "min": [("int", 2)],              # compare, select
    "fmax": [("fp", 1), ("int", 1)], "fmin": [("fp", 1), ("int", 1)],   # fcgt, selb
    "fabs": [("int", 1)],                                  # and with the sign mask
    "floor": [("fpconv", 2), ("fp", 1), ("int", 1)],       # to int and back, compare, select
    "ceil": [("fpconv", 2), ("fp", 1), ("int", 1)],
    "clamp": [("int", 4)],
    "popcount": [("shift", 1)],                            # SPU cntb: ones per byte (even pipe, byte op)
    "abs_diff": [("int", 1)],                              # SPU absdb
    # exp and log as SIMD-math-library style sequences (range reduction, degree-6 polynomial, exponent
    # insert): instruction counts of the algorithm, not a cited figure
    "exp": [("fp", 8), ("fpconv", 1), ("int", 2)],
    "log": [("fp", 9), ("fpconv", 1), ("int", 2)],
    "select": [("int", 1)],                                # selb
    "any": [("shuffle", 1), ("int", 1)],                   # gb (gather the lanes' sign bits), compare
    # sqrt: the SPU's reciprocal-square-root estimate (frsqest, fi), one Newton-Raphson step and x * r:
    # an instruction-count estimate of the sequence, like exp and log
    "sqrt": [("fp", 3), ("fma", 4)],
    "rint": [("fpconv", 2)],                               # to int (round to nearest) and back
    # sin and cos as the same style of sequence as exp (reduction by pi/2, degree-7 polynomial, quadrant
    # select): instruction-count estimates of the algorithm
    "sin": [("fp", 10), ("fpconv", 1), ("int", 3)],
    "cos": [("fp", 10), ("fpconv", 1), ("int", 3)],
    # atan2 and asin as Cephes-style sequences (atan2: the ratio of the smaller to the larger magnitude,
    # a rational approximation in its square, the octant and quadrant fixed up by compares and selects;
    # asin: the same approximation after a square root for large arguments): instruction-count estimates
    # of the algorithm, like sin and cos (only the PPE's HAIRPLACE, host.cl fn 26, calls them, once a frame)
    "atan2": [("fdiv", 2), ("fma", 10), ("fp", 4), ("int", 5)],
    "asin": [("fdiv", 1), ("fma", 10), ("fp", 6), ("int", 3)],
}
LLVM_MINMAX = {"llvm.smax", "llvm.smin", "llvm.umax", "llvm.umin"}
# where the K8 differs: SSE2 has no population count (POPCNT came with K10): the shift-and-mask sequence
K8_EXPANSIONS = {**EXPANSIONS, "popcount": [("int", 9)],
                 "abs_diff": [("int", 3)]}   # psubusb twice and por


class UnknownInstruction(CellsimError):
    """The counter saw an instruction no issue model maps; say how it should cost before using it."""


def builtin_name(op: str) -> str | None:
    """``call _Z3madDv4_fS_S_`` -> ``mad``; ``call llvm.fmuladd.v4f32`` -> ``llvm.fmuladd``."""
    if not op.startswith("call "):
        return None
    f = op[5:]
    m = re.match(r"_Z(\d+)", f)
    if m:
        n = int(m.group(1))
        start = m.end()
        return f[start:start + n]
    if f.startswith("llvm."):
        return ".".join(f.split(".")[:2])
    return f


def classify(key) -> str:
    op, lanes, nbytes, space = key
    if op.startswith("@"):          # the processors' latency figures, carried as pseudo-instructions
        return "free"
    if op == "branch.miss":
        return "jump"
    if op == "branch.taken":
        return "taken"
    call = builtin_name(op)
    if call is not None:
        if call in FREE_CALLS:
            return "free"
        if call in FMA_CALLS:
            return "dfma" if nbytes == 8 else "fma"
        if call.startswith("convert_"):
            # int <-> int widening/narrowing is a shuffle (SPU: byte/halfword unpack); to or from float a
            # conversion instruction
            src_float = op.rstrip("_").endswith(("f", "d")) and not op.endswith("Dv8_h")
            if "float" in call or "double" in call or src_float:
                return "fpconv"
            return "shuffle"
        if call in ("shuffle", "shuffle2"):
            return "shuffle"
        if call.startswith("vload"):
            return "load"
        if call.startswith("vstore"):
            return "store"
        if call in LLVM_MINMAX:                 # LLVM's integer min/max intrinsics: compare, select
            return "call:max"
        if call in EXPANSIONS:
            return f"call:{call}"
        if not op[5:].startswith(("_Z", "llvm.")):
            return "branch"   # a call of the kernel's own function (its body is counted as it executes)
        raise UnknownInstruction(f"no issue-model mapping for builtin {call!r} ({op}); add it to "
                                 f"cellsim/cost/issue.py")
    if op in FREE:
        return "free"
    if op in CONVERT:
        return "free" if lanes == 1 else "shuffle"
    if op == "getelementptr":
        return "gep"
    if op in INT:
        return "int"
    if op in SHIFT:
        return "shift"
    if op in ("mul",):
        return "imul"
    if op in ("sdiv", "udiv", "srem", "urem"):
        return "idiv"
    if op in FP:
        return "dfp" if nbytes == 8 else "fp"
    if op in ("fdiv", "frem"):
        return "fdiv"
    if op in FPCONV:
        return "fpconv"
    if op in SHUFFLE:
        return "shuffle"
    if op in BRANCH:
        return "branch"
    if op == "load":
        return "load"
    if op == "store":
        return "store"
    if op in ("alloca", "call"):
        return "free"
    raise UnknownInstruction(f"no issue-model mapping for IR opcode {op!r}; add it to cellsim/cost/issue.py")


def regs(lanes: int, nbytes: int, width: int = 16) -> int:
    """Registers of ``width`` bytes one value occupies (at least one)."""
    return max(1, -(-lanes * max(nbytes, 1) // width))


@dataclass
class IssueResult:
    cycles: float
    slots: dict = field(default_factory=dict)   # resource -> busy cycles (cycles = max of these + extra)
    flops: float = 0.0
    instructions: float = 0.0
    extra: float = 0.0                          # stalls added on top (SPU branch mispredicts)

    @property
    def bound(self) -> str:
        return max(self.slots, key=self.slots.get) if self.slots else "none"


class IssueModel:
    processor = ""

    def cycles(self, hist) -> IssueResult:
        raise NotImplementedError

    @staticmethod
    def _split(hist):
        """(class, key, count) with GEPs folded into loads/stores."""
        items = [(classify(k), k, n) for k, n in hist.items() if n]
        memops = sum(n for c, _, n in items if c in ("load", "store"))
        geps = sum(n for c, _, n in items if c == "gep")
        out = [(c, k, n) for c, k, n in items if c != "gep"]
        excess = max(0.0, geps - memops)
        if excess:
            out.append(("int", ("getelementptr", 1, 8, 0), excess))
        return out

    @staticmethod
    def flops(items) -> float:
        f = 0.0
        for c, (op, lanes, nbytes, _), n in items:
            if c in ("fp", "dfp") and op != "fcmp":
                f += n * lanes
            elif c in ("fma", "dfma"):
                f += 2 * n * lanes
        return f


class SpuIssue(IssueModel):
    """SPU: in order, an even (arithmetic) and an odd (load/store, shuffle, branch, channel) pipe, one instruction
    each per cycle (R: SPU issue). Every instruction works on one 128-bit register, so a wider OpenCL value is
    several instructions and a scalar costs a whole one. Loads and stores move aligned quadwords only (R: SPU
    loads/stores): a scalar load also needs a rotate to its preferred slot (odd), a scalar store a load, a
    shuffle and the store (read-modify-write). Double precision: no instruction issues for 6 cycles after a DP
    instruction (R: SPU double precision), so each DP instruction takes 7 even-pipe cycles and denies the odd
    pipe 6: the whole SPU stalls, not one pipe. The SPU has no 32-bit integer multiply (16x16 only): a 32-bit
    multiply is 5 instructions (3 multiplies, 2 adds, as GCC's spu.md expands mulsi3); division and float
    division are software sequences, charged 20 and 8 even-pipe instructions (division is unsourced: avoid it
    in SPE kernels). Branches: hinted by default (each site its majority way; the minority pays 18 cycles);
    ``spu-nohint`` is the same SPU with no hints, where every taken branch pays them."""
    processor = "spu"
    EVEN = {"int": 1, "shift": 1, "fp": 1, "fma": 1, "fpconv": 1, "imul": 5, "idiv": 20, "fdiv": 8,
            "dfp": 7, "dfma": 7}
    ODD = {"load": 1, "store": 1, "shuffle": 1, "branch": 1}
    # R: SPU latencies (cycles): simple fixed 2, shift/rotate/byte 4, SP FP 6, FP-int conversion 7,
    # DP 13, load 6, shuffle 4. imul: mpy is 7 in GCC's spu.md (the 5-instruction 32-bit sequence has a
    # 2-multiply + 2-add chain: 7 + 7 + 2 + 2 = 18); idiv, fdiv: unsourced sequence estimates.
    LATENCY = {"int": 2, "shift": 4, "fp": 6, "fma": 6, "fpconv": 7, "dfp": 13, "dfma": 13, "load": 6,
               "shuffle": 4, "imul": 18, "idiv": 40, "fdiv": 18, "call:add_sat": 6, "call:sub_sat": 6,
               "call:max": 4, "call:min": 4, "call:fmax": 8, "call:fmin": 8, "call:fabs": 2,
               "call:floor": 21, "call:ceil": 21, "call:clamp": 8, "call:popcount": 4, "call:abs_diff": 2,
               "call:exp": 60, "call:log": 66, "call:sqrt": 36, "call:rint": 14, "call:sin": 70, "call:cos": 70, "call:select": 2, "call:any": 6, "gep": 2}
    JUMP_PENALTY = 18  # R: mispredicted/unhinted taken branch: 18-19 cycles
    DP_STALL = 6       # R: no instruction issues for 6 cycles after a DP instruction

    def __init__(self, hints: bool = True):
        # hints: each branch site hinted its majority way (the "branch.miss" count pays the penalty);
        # without hints every taken branch ("branch.taken": a site's common way, as loops lay out) pays it
        self.hints = hints
        if not hints:
            self.processor = "spu-nohint"

    def cycles(self, hist) -> IssueResult:
        items = self._split(hist)
        even = odd = 0.0
        ins = 0.0
        jumps = 0.0
        for c, (op, lanes, nbytes, space), n in items:
            if c in ("jump", "taken"):
                if (c == "jump") == self.hints:
                    jumps += n
                continue
            if c == "free":
                continue
            if c in ("dfp", "dfma"):
                odd += n * regs(lanes, nbytes) * self.DP_STALL
            r = regs(lanes, nbytes)
            if c.startswith("call:"):
                for cls, k in EXPANSIONS[c[5:]]:
                    if cls in self.ODD:
                        odd += n * r * k
                    else:
                        even += n * r * k * self.EVEN[cls]
                    ins += n * r * k
                continue
            if c in self.EVEN:
                even += n * r * self.EVEN[c]
            elif c in self.ODD:
                odd += n * r
                scalar = lanes * nbytes < 16
                if c == "load" and scalar:
                    odd += n           # rotate into the preferred slot
                elif c == "store" and scalar:
                    odd += 2 * n       # load the quadword, shuffle the value in (then the store)
            ins += n * r
        critical = float(hist.get(("@critical", 0, 0, 0), 0.0))
        slots = {"even": even, "odd": odd, "critical": critical}
        extra = jumps * self.JUMP_PENALTY
        return IssueResult(max(slots.values()) + extra, slots, self.flops(items), ins, extra)


def _pipe_class(c: str) -> str:
    """The unit letter of a class on the PPU: X fixed point, L load/store, F floating point, B branch."""
    if c in ("load", "store"):
        return "L"
    if c in ("fp", "fma", "fpconv", "fdiv", "dfp", "dfma") or c in ("call:exp", "call:log", "call:sqrt",
                                                                    "call:floor", "call:ceil", "call:fmax",
                                                                    "call:fmin"):
        return "F"
    if c == "branch":
        return "B"
    return "X"


class PpuIssue(IssueModel):
    """PPE (PPU with VMX): in order, two threads. The counter runs the executed stream through an in-order
    pipeline with the latencies below (``@inorder.ppu``: an instruction issues in program order once its
    operands are ready; two issue together when they go to different units: fixed point, load/store,
    floating point, branch, vector), and reports the cycles in which the thread issued (``@issue.ppu``,
    what it takes of the pipeline it shares with the other thread). The cycles are the larger of that and
    the throughput bound (two instructions a cycle, one per unit), plus the mispredicted branches at the
    pipeline's penalty. VMX works on 128-bit registers like the SPU; scalar loads and stores need no
    rotate. Latencies: docs/REFERENCES.md "PPE pipeline" (estimates with ranges where no table is public).
    ``issue_only``: the cycles of pipeline the thread occupies (for the SMT sharing in the simulator)."""
    processor = "ppu"
    COST = {"int": 1, "shift": 1, "fp": 1, "fma": 1, "fpconv": 1, "imul": 1, "idiv": 20, "fdiv": 8,
            "dfp": 1, "dfma": 1, "load": 1, "store": 1, "shuffle": 1, "branch": 1}
    # ESTIMATE (docs/REFERENCES.md "PPE pipeline"): fixed point 2, load-to-use (L1 hit) 5, scalar FPU 10,
    # VMX simple 4 and float 12 (the vector entry), multiply 9, divide 40, FP divide 30
    LATENCY = {"int": 2, "shift": 2, "fp": 10, "fma": 10, "fpconv": 10, "dfp": 10, "dfma": 10, "load": 5,
               "store": 1, "shuffle": 4, "imul": 9, "idiv": 40, "fdiv": 30, "branch": 1, "gep": 2}
    VECTOR_LATENCY = 12          # VMX float (and anything not below)
    # VMX simple integer, logic, compare, select and permute: 4; integer multiply (vmule/vmsum): 9
    VECTOR = {"int": 4, "shift": 4, "shuffle": 4, "imul": 9, "call:max": 4, "call:min": 4, "call:add_sat": 4,
              "call:sub_sat": 4, "call:select": 4, "call:abs_diff": 4, "call:any": 4, "call:popcount": 4}
    JUMP_PENALTY = 23   # ESTIMATE: a branch resolves at the end of the 23-stage pipeline (R: PPE)

    def __init__(self, issue_only: bool = False):
        self.issue_only = issue_only
        if issue_only:
            self.processor = "ppu.issue"

    def cycles(self, hist) -> IssueResult:
        items = self._split(hist)
        total, units, jumps = 0.0, {}, 0.0
        for c, (op, lanes, nbytes, space), n in items:
            if c == "jump":
                jumps += n
            if c in ("free", "jump", "taken"):
                continue
            r = regs(lanes, nbytes)
            k = sum(k for _, k in EXPANSIONS[c[5:]]) if c.startswith("call:") else self.COST[c]
            u = "V" if lanes > 1 and c not in ("load", "store") else _pipe_class(c)
            total += n * r * k
            units[u] = units.get(u, 0.0) + n * r * k
        inorder = float(hist.get(("@inorder.ppu", 0, 0, 0), 0.0))
        issued = float(hist.get(("@issue.ppu", 0, 0, 0), 0.0))
        if self.issue_only:
            slots = {"issue": max(issued, total / 2)}
            return IssueResult(slots["issue"], slots, self.flops(items), total)
        slots = {"dual-issue": total / 2, **{f"unit {u}": v for u, v in units.items()}, "in-order": inorder}
        extra = jumps * self.JUMP_PENALTY
        return IssueResult(max(slots.values()) + extra, slots, self.flops(items), total, extra)


class K8Issue(IssueModel):
    """AMD K8 (Opteron 280) core: decode/issue of 3 macro-ops per cycle, 3 integer ALUs, three FP pipes
    (FADD, FMUL, FSTORE), two 64-bit loads or stores per cycle (R: PC baseline). SSE2 128-bit operations
    execute as two 64-bit halves (R), so a float4 op is two half-ops on its pipe and two macro-ops; there is
    no fused multiply-add, so a mad is a multiply (FMUL) and an add (FADD). Packed-integer and shuffle
    half-ops go to FADD or FMUL, whichever is free. Scalar integer work (loop counters, address
    arithmetic, branches) runs on the ALUs. Out of order (a 72-entry window): the cycles are the larger of
    the busiest resource and the dependency chain under the K8's latencies (``@critical.k8``; R: PC
    baseline latencies), plus the mispredicted branches at its penalty."""
    processor = "k8"
    # R: PC baseline, "K8 latencies" (AMD 25112 appendix C): integer 1, multiply 3, divide 40, x87/SSE
    # add and multiply 4 (packed single 5 on the vector entry), conversions 4, shuffles 2, L1 load-to-use 3
    LATENCY = {"int": 1, "shift": 1, "fp": 4, "fma": 8, "fpconv": 4, "dfp": 4, "dfma": 8, "load": 3,
               "shuffle": 2, "imul": 3, "idiv": 40, "fdiv": 20, "gep": 1}
    JUMP_PENALTY = 10   # R: PC baseline: branch mispredict penalty

    def cycles(self, hist) -> IssueResult:
        items = self._split(hist)
        mops = alu = mem = fadd = fmul = either = fstore = 0.0
        jumps = 0.0
        for c, (op, lanes, nbytes, space), n in items:
            if c == "jump":
                jumps += n
            if c in ("free", "jump", "taken"):
                continue
            vector = lanes > 1
            halves = regs(lanes, nbytes, 8) if vector else 1
            if c in ("load", "store"):
                mem += n * halves
                mops += n * halves
                if c == "store" and vector:
                    fstore += n * halves
            elif c in ("fp", "dfp", "fpconv"):
                if op == "fmul":
                    fmul += n * halves
                else:
                    fadd += n * halves
                mops += n * halves
            elif c in ("fma", "dfma"):
                fmul += n * halves
                fadd += n * halves
                mops += 2 * n * halves
            elif c in ("fdiv",):
                fmul += n * halves * 8   # unsourced: reciprocal sequence, as on the SPU
                mops += n * halves
            elif c in ("int", "shift", "shuffle", "imul", "idiv") or c.startswith("call:"):
                k = 20 if c == "idiv" else (sum(n_ for _, n_ in K8_EXPANSIONS[c[5:]]) if c.startswith("call:") else 1)
                if vector:
                    either += n * halves * k
                    mops += n * halves * k
                else:
                    alu += n * k
                    mops += n * k
            elif c == "branch":
                alu += n
                mops += n
        slots = {"decode": mops / 3, "alu": alu / 3, "loadstore": mem / 2, "fadd": fadd, "fmul": fmul,
                 "fp-pair": (fadd + fmul + either) / 2, "fstore": fstore,
                 "critical": float(hist.get(("@critical.k8", 0, 0, 0), 0.0))}
        extra = jumps * self.JUMP_PENALTY
        return IssueResult(max(slots.values()) + extra, slots, self.flops(items), mops, extra)


MODELS = {"spu": SpuIssue(), "spu-nohint": SpuIssue(hints=False), "ppu": PpuIssue(),
          "ppu.issue": PpuIssue(issue_only=True), "k8": K8Issue()}


def _expansion_latency(c: str, table: dict) -> float:
    """A builtin's sequence as one dependent chain of its classes' latencies."""
    return sum(k * table.get(cls, 1) for cls, k in EXPANSIONS[c[5:]])


def _table(keys, latency: dict, units: bool, vector: float | None = None, vlat: dict | None = None) -> str:
    """A processor's latency table for the plugin, per opcode string (the largest of its classes):
    ``op=cycles`` for a dependency chain; with ``units``, ``op=cycles/U[,vector cycles]`` for an in-order
    pipeline, and ``@vector=cycles/V`` for vector results ``vlat`` does not name."""
    lat: dict[str, tuple[float, str]] = {}
    vl: dict[str, float] = {}
    for key in keys:
        try:
            c = classify(key)
        except UnknownInstruction:
            continue
        if c in ("free", "jump", "taken"):
            continue
        v = latency.get(c)
        if v is None:
            v = _expansion_latency(c, latency) if c.startswith("call:") else 0
        u = _pipe_class(c) if c != "gep" else ""
        if key[0] not in lat or v > lat[key[0]][0]:
            lat[key[0]] = (v, u)
        if vlat and c in vlat:
            vl[key[0]] = max(vl.get(key[0], 0), vlat[c])
    if not units:
        return ";".join(f"{op}={v}" for op, (v, _) in sorted(lat.items()) if v)
    out = [f"{op}={v}/{u}" + (f",{vl[op]}" if op in vl else "") for op, (v, u) in sorted(lat.items()) if u]
    if vector is not None:
        out.append(f"@vector={vector}/V")
    return ";".join(out)


def spu_latency_table(keys) -> str:
    """``op=cycles;...`` for the counter plugin: the SPU latency of each opcode string it will see."""
    return _table(keys, SpuIssue.LATENCY, False)


def latency_tables(keys) -> dict[str, str]:
    """The other processors' tables for the plugin: the K8's chain, the PPU's in-order pipeline."""
    return {"k8": _table(keys, K8Issue.LATENCY, False),
            "ppu": _table(keys, PpuIssue.LATENCY, True, PpuIssue.VECTOR_LATENCY, PpuIssue.VECTOR)}


def model_for(processor: str) -> IssueModel:
    try:
        return MODELS[processor]
    except KeyError:
        raise CellsimError(f"no issue model for processor {processor!r} (have {sorted(MODELS)})") from None


def combine(per_call: Counter, per_unit: Counter, units: float) -> Counter:
    out = Counter()
    for k, v in per_call.items():
        out[k] += v
    for k, v in per_unit.items():
        out[k] += v * units
    return out

"""The C API's tables, declared once: the step's statuses (enum linmpc_status), the info struct's
fields, and the form of a solver backend's status table (each backend module declares its own).
The header and linmpc_status_string are rendered from them, and the Python runtime builds its
``Status`` enum and its ctypes ``StepInfo`` from the same tables (runtime/compiled.py), checking
the struct's size against the one the library reports.
"""
from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class StatusCode:
    code: int
    name: str            # the C enumerator's suffix (LINMPC_<NAME>) and the Python enum member
    message: str         # what it means: the header's comment and the *_status_string text
    usable: bool = False  # a solver status: a step applies that solution


# What a step did; the same codes in every linmpc library.
STEP_STATUSES = (
    StatusCode(0, "OK", "ok: every QP block solved (a status the solver calls usable), the input is new"),
    StatusCode(1, "INVALID_ARGUMENT", "invalid argument: a NULL pointer, a NaN or infinity in x or goal, "
                                      "or a goal outside the joint limits; the last input is held "
                                      "(u NULL: nothing written)"),
    StatusCode(2, "QP_DATA_FAILED", "QP data failed: the QP data did not evaluate or is not finite; "
                                    "the last input is held"),
    StatusCode(3, "SOLVER_FAILED", "solver failed: the QP solver did not solve a block (see info); "
                                   "the last input is held"),
    StatusCode(4, "NOT_INITIALIZED", "not initialized: call the method's init before its first step; "
                                     "u is the equilibrium input"),
    StatusCode(5, "NO_INSTANCE", "no instance: init found every workspace of the method's pool taken"),
    StatusCode(6, "TIME_LIMIT", "time limit: the step spent its time budget (set_max_step_s) before "
                                "every QP block was solved; the last input is held"),
)


@dataclass(frozen=True)
class InfoField:
    name: str
    c_type: str          # "int" or "double"
    doc: str


# linmpc_<robot>_info, in order: the details of one step.
INFO_FIELDS = (
    InfoField("status", "int", "enum linmpc_status, also the step's return value"),
    InfoField("solver_status", "int", "the solver's status of the last block solved (the method's "
                                      "solver's enum below), 0 if none was (where 0 is also one of "
                                      "the solver's codes, status tells them apart)"),
    InfoField("solver_error", "int", "the solver's error code of its last data update (0: none)"),
    InfoField("iterations", "int", "solver iterations summed over this step's QP blocks"),
    InfoField("failed_block", "int", "the block the solver did not solve, or -1"),
    InfoField("isa", "int", "the instruction set of linmpc's own loops in this controller (enum "
                            "linmpc_isa, chosen by init)"),
    InfoField("qp_data_s", "double", "s, evaluating the QP data: linearization, discretization, QP "
                                     "construction (and, when on, the observer's measurement and the "
                                     "delay compensation's prediction)"),
    InfoField("update_s", "double", "s, handing the data to the solver (what that is for each solver: "
                                    "below), summed over the blocks"),
    InfoField("solve_s", "double", "s, the solver's iterations, summed over the blocks"),
    InfoField("step_s", "double", "s, the whole step, checks and copies included"),
)


@dataclass(frozen=True)
class InstructionSet:
    """An instruction set linmpc's own dense loops (the Riccati solver's block solve, the kernels
    of the hold and the condensing) are built for, each a copy of them in the library; init gives
    each controller the fastest one its CPU runs, or the one the environment variable
    ISA_VARIABLE names."""
    code: int
    name: str            # the enumerator's suffix, LINMPC_ISA_<NAME>
    doc: str
    target: str          # GCC/Clang's target of its functions (attribute, pragma; "": the build's flags)
    compiled_if: str     # the preprocessor condition under which the library carries it
    runs_if: str         # a C expression: this CPU runs it
    vector_doubles: int  # doubles in one vector register its loops fill
    tile_rows: int       # rows of the Riccati recursion's register tiles (of 2 vectors): sums
                         # enough in flight to cover the multiply-add's latency, few wasted rows

    @property
    def request(self) -> str:
        """Its value of ISA_VARIABLE."""
        return self.name.lower().replace("_", "-")


ISA_VARIABLE = "LINMPC_ISA"
# From the slowest to the fastest: with no request, init takes the last one the CPU runs.
INSTRUCTION_SETS = (
    InstructionSet(0, "PORTABLE", "the build's own instruction set (SSE2 on x86-64)", "", "1", "1", 2, 3),
    InstructionSet(1, "AVX2_FMA", "AVX2 and FMA, x86-64 CPUs since about 2015",
               "avx2,fma", "defined(__x86_64__) && defined(__GNUC__)",
               '__builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma")', 4, 4),
)


assert [i.code for i in INSTRUCTION_SETS] == list(range(len(INSTRUCTION_SETS))), "codes index the table"
assert INSTRUCTION_SETS[0].compiled_if == "1", "the first is the portable build, compiled everywhere"


def instruction_set_name(code: int) -> str:
    """The LINMPC_ISA name of an enum linmpc_isa value (info.isa)."""
    if not 0 <= code < len(INSTRUCTION_SETS):
        raise ValueError(f"{code} is no enum linmpc_isa value")
    return INSTRUCTION_SETS[code].request


def instruction_sets() -> list[dict]:
    """INSTRUCTION_SETS as the templates write them."""
    return [{"code": i.code, "enumerator": f"LINMPC_ISA_{i.name}", "suffix": i.name.lower(),
             "request": i.request, "doc": i.doc, "compiled_if": i.compiled_if, "runs_if": i.runs_if,
             "vector_doubles": i.vector_doubles, "tile_rows": i.tile_rows, "target": i.target,
             "attribute": f'__attribute__((target("{i.target}")))' if i.target else ""}
            for i in INSTRUCTION_SETS]


def status_enumerator(prefix: str, status: StatusCode) -> str:
    """The C name of a status: ``LINMPC_`` (a step's) or ``LINMPC_<ROBOT>_<SOLVER>_`` (a solver's)
    and its name."""
    return f"{prefix}{status.name}"

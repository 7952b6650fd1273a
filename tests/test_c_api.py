"""The C API's tables (codegen/c_api.py and each backend's status table) as the header, the
library and the Python runtime carry them: the header of a library solved by one backend names
that backend's statuses, clock and update, and no other backend's; the solver statuses equal the
solver's own constants; Python's Status and StepInfo are the header's enum and struct."""
import ctypes
import re

import pytest

from linmpc.codegen.c_api import INFO_FIELDS, STEP_STATUSES
from linmpc.codegen.generate import write_sources
from linmpc.codegen.mpc import build_problem
from linmpc.codegen.robot import load_robot
from linmpc.codegen.solvers import BACKENDS, solver_override
from linmpc.runtime.compiled import Status, StepInfo
from linmpc.runtime.synthetic_chain import write_chain

# Where each backend's own codes are, in the generated folder, and their C names there (linmpc's
# Riccati solver has none but its table; HPIPM's 5 and 6 are linmpc's)
SOLVER_HEADERS = {"daqp": ("daqp/include/constants.h", "DAQP_EXIT_{}"),
                  "osqp": ("osqp/inc/public/osqp_api_constants.h", "OSQP_{}"),
                  "hpipm": ("hpipm/include/hpipm_common.h", "{}")}


def enum_values(text: str, enum: str) -> dict[str, int]:
    """The enumerators of ``enum <name> { ... }`` in C text, implicit values counted on."""
    body = re.search(r"enum\s+" + re.escape(enum) + r"\s*\{(.*?)\}", text, re.S).group(1)
    body = re.sub(r"/\*.*?\*/|//[^\n]*", "", body, flags=re.S)
    values, value = {}, -1
    for item in filter(None, (part.strip() for part in body.split(","))):
        name, _, given = (s.strip() for s in item.partition("="))
        value = int(given, 0) if given else value + 1
        values[name] = value
    return values


def macro_values(text: str) -> dict[str, int]:
    return {name: int(value) for name, value in re.findall(r"#define\s+(\w+)\s+\(?(-?\d+)\)?\s", text)}


@pytest.fixture(scope="module")
def headers(tmp_path_factory):
    """Per backend, a 2-joint chain's folder whose one method it solves (sources only)."""
    root = tmp_path_factory.mktemp("backends")
    chain = load_robot(write_chain(root, 2))
    out = {}
    for name in BACKENDS:
        rob = chain.with_mpc(**solver_override(name))
        folder = root / name / rob.name
        write_sources(rob, [build_problem(rob, "ts")], folder)
        out[name] = (folder, (folder / "include" / "linmpc" / f"linmpc_{rob.name}.h").read_text(), rob)
    return out


@pytest.mark.parametrize("backend", list(BACKENDS))
def test_the_header_documents_its_backends_statuses_and_no_others(headers, backend):
    folder, header, rob = headers[backend]
    prefix = f"LINMPC_{rob.name.upper()}_"
    chosen = BACKENDS[backend]
    assert enum_values(header, f"linmpc_{rob.name}_{backend}_status") == {
        f"{prefix}{backend.upper()}_{s.name}": s.code for s in chosen.status_table}
    prose = " ".join(line.strip().lstrip("/*").strip() for line in header.splitlines())   # unwrapped
    for text in (chosen.description, chosen.status_source, chosen.update_doc, chosen.time_budget_doc):
        assert text in prose, text
    for other in set(BACKENDS) - {backend}:
        assert f"{prefix}{other.upper()}_" not in header and BACKENDS[other].description not in header
        # nor its name, but in this backend's own description (HPIPM's is "Riccati-based")
        assert not re.search(rf"\b{other}\b", prose.replace(chosen.description, ""), re.I), other
    usable = re.search(r"static int usable_status\(int status\)\s*\{\s*return ([^;]*);",
                       (folder / "src" / f"linmpc_{rob.name}_ts.c").read_text()).group(1)
    assert usable == " || ".join(f"status == {prefix}{backend.upper()}_{s.name}"
                                 for s in chosen.status_table if s.usable)


@pytest.mark.parametrize("backend", list(SOLVER_HEADERS))
def test_a_solvers_status_table_equals_its_own_constants(headers, backend):
    folder, _, _ = headers[backend]
    path, pattern = SOLVER_HEADERS[backend]
    text = (folder / path).read_text()
    first = pattern.format(BACKENDS[backend].status_table[0].name)
    enums = [e for e in re.findall(r"enum\s+(\w+)\s*\{[^}]*\b" + first + r"\b", text)]
    own = {**macro_values(text), **(enum_values(text, enums[0]) if enums else {})}
    linmpcs_own = {5, 6} if backend == "hpipm" else set()
    for status in BACKENDS[backend].status_table:
        if status.code not in linmpcs_own:
            assert own[pattern.format(status.name)] == status.code, status


def test_python_reads_the_headers_step_status_and_info_struct(headers):
    _, header, rob = headers["riccati"]
    assert enum_values(header, "linmpc_status") == {f"LINMPC_{s.name}": s.code for s in STEP_STATUSES}
    assert {s.name: s.value for s in Status} == {s.name: s.code for s in STEP_STATUSES}
    struct = re.search(r"typedef struct \{(.*?)\} linmpc_" + rob.name + "_info;", header, re.S).group(1)
    fields = re.findall(r"^\s*(int|double)\s+(\w+);", struct, re.M)
    assert fields == [(f.c_type, f.name) for f in INFO_FIELDS]
    assert [name for name, _ in StepInfo._fields_] == [name for _, name in fields]
    assert ctypes.sizeof(StepInfo) == 6 * ctypes.sizeof(ctypes.c_int) + 4 * 8   # no padding

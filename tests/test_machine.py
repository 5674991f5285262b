import json

import pytest

from cellsim.cli import main
from cellsim.errors import MachineFileError
from cellsim.machine import builtin_machines, load_machine


def test_builtins_load_with_the_reference_figures(cell, pc):
    """The built-in descriptions carry the REFERENCES.md figures."""
    assert builtin_machines() == ["cell-be", "opteron280x2"]
    assert (cell.spe.count, cell.spe.local_store_bytes, cell.mfc.queue_depth) == (8, 262144, 16)
    assert (cell.mfc.proxy_queue_depth, cell.mfc.tag_groups, cell.clock.core_hz) == (8, 32, 3.2e9)
    assert cell.derived()["spe_port_gbps"] == pytest.approx(25.6)
    assert cell.derived()["memory_latency_ns"] == pytest.approx(312.5)
    assert pc.units == 4 and pc.derived()["memory_gbps_per_socket"] == pytest.approx(6.4)
    assert pc.derived()["peak_sp_gflops"] == pytest.approx(38.4)


def test_every_figure_has_a_source(cell, pc):
    """Each numeric key in a description is cited in its [sources] table."""
    for m in (cell, pc):
        eff = m.effective()
        for sec in m.sections:
            for key in eff[sec]:
                assert f"{sec}.{key}" in m.sources


def test_info_json_has_the_short_keys(capsys):
    """`cellsim info --json` prints the effective description with the documented keys."""
    assert main(["info", "--machine", "cell-be", "--json"]) == 0
    eff = json.loads(capsys.readouterr().out)
    for k in ("name", "spes", "local_store_bytes", "mfc_queue_depth", "tag_groups", "clock_hz"):
        assert k in eff
    assert eff["spes"] == 8 and eff["sources"]["spe.count"].startswith("R:")


@pytest.mark.parametrize("old,new,needle", [
    ("count = 8\n", "count = 8\nturbo = 1\n", "unknown key 'spe.turbo'"),
    ("queue_depth = 16\n", None, "missing key 'mfc.queue_depth'"),
    ("local_store_bytes = 262144", "local_store_bytes = 250000", "'spe.local_store_bytes' = 250000: must be a power of two"),
    ("count = 8\n", "count = 0\n", "'spe.count' = 0"),
    ("count = 8\n", "count = 65\n", "must be in 1..64"),
    ("tag_groups = 32", "tag_groups = -4", "'mfc.tag_groups' = -4: must be positive"),
    ("channels = 2", 'channels = "two"', "expected a number"),
    ('"mfc.tag_groups" = "R: MFC: 32 tag groups (0-31)"\n', None, "'mfc.tag_groups' = 32 has no entry in [sources]"),
    ("[mailbox]", "[mailbx]", "unknown key 'mailbx'"),
    ('name = "cell-be"', 'name = "cell-be', "not valid TOML"),
])
def test_bad_machine_files_name_file_key_and_value(machine_file, old, new, needle):
    """A malformed machine file is refused with the file, the key and the value in the message."""
    path = machine_file(old, new)
    with pytest.raises(MachineFileError) as e:
        load_machine(path)
    assert needle in str(e.value) and path in str(e.value)


def test_unknown_machine_name_lists_the_builtins():
    with pytest.raises(MachineFileError, match="built-in machines are"):
        load_machine("cell-xx")


def test_cli_reports_a_bad_machine_as_one_line(machine_file, capsys):
    """The CLI prints a machine-file error as one line and exits non-zero."""
    path = machine_file("count = 8\n", "count = 99\n")
    assert main(["info", "--machine", path]) == 2
    err = capsys.readouterr().err.strip()
    assert err.count("\n") == 0 and "spe.count" in err and "99" in err


def test_overrides_revalidate_and_lay_out_the_ring(cell):
    """with_overrides() changes keys, validates them again and extends the ring for more SPEs."""
    m16 = cell.with_overrides({"spe.count": 16, "spe.local_store_bytes": 524288})
    assert m16.units == 16 and m16.ls_data_bytes == 524288 - 32768
    assert len(m16.eib.ring_stops) == 20 and "SPE15" in m16.eib.ring_stops
    with pytest.raises(MachineFileError, match="power of two"):
        cell.with_overrides({"spe.local_store_bytes": 300000})
    with pytest.raises(MachineFileError, match="no such key"):
        cell.with_overrides({"spe.colour": 3})

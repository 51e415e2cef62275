"""What a run records of its machine: the CPU's name and bf16 instructions, cores, GPU, versions."""

import pytest
import torch

from entl import machine
from entl.study.aggregate import machines_by_invocation


@pytest.fixture
def cpuinfo(monkeypatch, tmp_path):
    """Point ``machine`` at a fake /proc/cpuinfo with the given text."""
    info = tmp_path / "cpuinfo"
    real_path = machine.Path
    monkeypatch.setattr(machine, "Path", lambda p: real_path(info) if p == "/proc/cpuinfo" else real_path(p))
    return info


def test_the_cpu_name_and_bf16_instructions_come_from_cpuinfo(cpuinfo):
    cpuinfo.write_text("processor\t: 0\nmodel name\t: Intel(R) Xeon(R) Platinum 8481C\nflags\t\t: fpu avx2 amx_bf16 "
                       "avx512_bf16\n\nprocessor\t: 1\nmodel name\t: another\nflags\t\t: fpu\n")
    model, flags = machine._cpuinfo()
    assert model == "Intel(R) Xeon(R) Platinum 8481C"  # the first processor's
    assert machine.cpu_bf16(flags) == "amx"  # AMX tiles outrank AVX512-BF16
    assert machine.cpu_bf16({"avx512f", "avx512_bf16"}) == "avx512_bf16"
    assert machine.cpu_bf16({"avx2", "avx512_bf16x"}) is None
    d = machine.describe()
    assert d["cpu"] == "Intel(R) Xeon(R) Platinum 8481C" and d["cpu_bf16"] == "amx"
    assert d["torch"] == torch.__version__ and d["cores"] >= 1


def test_without_cpuinfo_the_machine_is_still_described(cpuinfo):
    assert not cpuinfo.exists()
    assert machine._cpuinfo() == (None, set())
    d = machine.describe()
    assert d["cpu"] and d["cpu_bf16"] is None


def test_summary_is_one_line():
    m = {"cpu": "AMD EPYC", "cores": 2, "cpu_bf16": "avx512_bf16", "gpu": None}
    assert machine.summary(m) == "AMD EPYC, 2 cores, avx512_bf16"
    assert machine.summary({**m, "cpu_bf16": None, "gpu": "NVIDIA H100"}) == "AMD EPYC, 2 cores, no native bf16, NVIDIA H100"
    assert machine.summary(None) == "not recorded"


def test_a_study_names_its_machines_by_invocation():
    amx = {"cpu": "Xeon", "cores": 2, "cpu_bf16": "amx"}
    epyc = {"cpu": "AMD EPYC", "cores": 2, "cpu_bf16": "avx512_bf16"}
    sessions = [{"seconds": 3600}, {"seconds": 1800, "machine": amx}, {"seconds": 900, "machine": epyc},
                {"seconds": 1800, "machine": amx}]
    assert machines_by_invocation(sessions) == [
        {"machine": "not recorded", "invocations": [1], "seconds": 3600},
        {"machine": "Xeon, 2 cores, amx", "invocations": [2, 4], "seconds": 3600},
        {"machine": "AMD EPYC, 2 cores, avx512_bf16", "invocations": [3], "seconds": 900}]

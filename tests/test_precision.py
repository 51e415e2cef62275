"""``auto`` precision: bf16 only where the device runs it natively; configs record the result."""

import pytest
import torch

from entl import machine, precision


@pytest.mark.parametrize("flags, native", [("fpu avx2 fma", False), ("avx512f avx512_bf16", True),
                                            ("amx_bf16 amx_tile", True), ("avx512_bf16x", False)])
def test_cpu_flags_decide_auto(monkeypatch, tmp_path, flags, native):
    info = tmp_path / "cpuinfo"
    info.write_text(f"processor\t: 0\nflags\t\t: {flags}\n")
    real_path = machine.Path
    monkeypatch.setattr(machine, "Path", lambda p: real_path(info) if p == "/proc/cpuinfo" else real_path(p))
    precision.cpu_has_native_bf16.cache_clear()
    try:
        assert precision.cpu_has_native_bf16() is native
        assert precision.resolve_precision("auto", "cpu") == ("bf16" if native else "fp32")
        assert precision.resolve_precision("fp32", "cpu") == "fp32"
        assert precision.resolve_precision("bf16", "cpu") == "bf16"  # asked for: obeyed, even if slow
    finally:
        precision.cpu_has_native_bf16.cache_clear()


def test_bad_precision_names_the_choices():
    with pytest.raises(ValueError, match="fp16.*bf16"):
        precision.resolve_precision("fp16", "cpu")


def test_autocast_is_off_for_fp32():
    with precision.autocast("cpu", "fp32"):
        assert not torch.is_autocast_enabled("cpu")
    with precision.autocast("cpu", "bf16"):
        assert torch.is_autocast_enabled("cpu")


def test_training_config_records_the_resolved_precision(tmp_path):
    from entl.train.trainer import TrainConfig

    cfg = TrainConfig(data=str(tmp_path), out=str(tmp_path / "run"), device="cpu")
    assert cfg.precision == precision.resolve_precision("auto", "cpu") != "auto"


def test_emulated_bf16_is_reported(monkeypatch, capsys):
    monkeypatch.setattr(precision, "native_bf16", lambda device: False)
    assert precision.warn_if_emulated("bf16", "cpu") and "--precision fp32" in capsys.readouterr().err
    assert not precision.warn_if_emulated("fp32", "cpu") and capsys.readouterr().err == ""
    monkeypatch.setattr(precision, "native_bf16", lambda device: True)
    assert not precision.warn_if_emulated("bf16", "cpu")


@pytest.mark.parametrize("major, native", [(7, False), (8, True), (9, True)])
def test_auto_takes_bf16_on_gpus_that_run_it_natively_only(monkeypatch, major, native):
    """A V100 or T4 (compute capability 7) emulates bf16, though torch's is_bf16_supported says yes."""
    import types

    monkeypatch.setattr(torch.cuda, "is_available", lambda: True)
    monkeypatch.setattr(torch.cuda, "get_device_properties", lambda device: types.SimpleNamespace(major=major))
    assert precision.native_bf16("cuda") is native
    assert precision.resolve_precision("auto", "cuda") == ("bf16" if native else "fp32")

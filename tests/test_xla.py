"""``jaxacrobot.xla``: the CPU compiler options entry points put into ``XLA_FLAGS``."""

import os

import jax
import pytest

from jaxacrobot import xla


def _extra(flags):
    (tok,) = [t for t in flags.split() if t.startswith("--xla_backend_extra_options=")]
    return dict(item.split("=", 1) for item in tok.split("=", 1)[1].split(","))


def test_merged_flags_adds_the_options_and_a_device_count():
    out = xla.merged_flags("", host_devices=3)
    assert "--xla_force_host_platform_device_count=3" in out.split()
    assert _extra(out) == xla.CPU_OPTIONS


def test_merged_flags_keeps_what_the_user_set():
    user = ("--xla_dump_to=/tmp/d --xla_force_host_platform_device_count=5 "
            "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=false,other=1")
    out = xla.merged_flags(user, host_devices=2)
    assert "--xla_dump_to=/tmp/d" in out.split()
    assert [t for t in out.split() if "device_count" in t] == ["--xla_force_host_platform_device_count=5"]
    extra = _extra(out)
    assert extra["xla_cpu_use_multi_output_fusion"] == "false" and extra["other"] == "1"
    assert extra["xla_cpu_small_while_loop_byte_threshold"] == xla.CPU_OPTIONS["xla_cpu_small_while_loop_byte_threshold"]
    assert xla.merged_flags(out) == out  # idempotent


def test_merged_flags_rejects_a_bad_device_count():
    with pytest.raises(ValueError, match="host_devices"):
        xla.merged_flags("", host_devices=0)


def test_configure_is_a_no_op_once_jax_has_started():
    jax.devices()  # the suite's backend is up: XLA has read its flags
    before = os.environ.get("XLA_FLAGS")
    assert xla.configure(host_devices=2) is False
    assert os.environ.get("XLA_FLAGS") == before


def test_merged_flags_without_the_options_sets_only_the_device_count():
    # `jaxacrobot tune` and `emulate` start this way (programs that compile badly under them)
    out = xla.merged_flags("", host_devices=2, options=False)
    assert out == "--xla_force_host_platform_device_count=2"
    user = "--xla_backend_extra_options=xla_cpu_use_multi_output_fusion=false"
    assert xla.merged_flags(user, host_devices=None, options=False) == user

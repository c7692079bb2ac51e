"""The suite's own setup (conftest.py): its cheaper-compile XLA flags are in effect, and the
subprocesses that must run as a user's do get the default compiler."""

import os

import pytest
from conftest import FAST_COMPILE_FLAGS, without_fast_compile_flags


def test_the_suite_compiles_with_its_cheaper_flags():
    if os.environ.get("JAXMDP_TEST_DEFAULT_COMPILER") == "1":
        pytest.skip("JAXMDP_TEST_DEFAULT_COMPILER=1: the default compiler was asked for")
    flags = os.environ.get("XLA_FLAGS", "").split()
    missing = [flag for flag in FAST_COMPILE_FLAGS if flag not in flags]
    assert not missing, (
        f"this jaxlib rejects {missing}, so the suite compiles with the default flags (about "
        "1.5x its time): update FAST_COMPILE_FLAGS in tests/conftest.py"
    )


def test_the_default_compiler_environment_keeps_every_other_flag():
    device_count = "--xla_force_host_platform_device_count=4"
    environment = {"XLA_FLAGS": " ".join([device_count, *FAST_COMPILE_FLAGS]), "HOME": "/x"}
    assert without_fast_compile_flags(environment) == {"XLA_FLAGS": device_count, "HOME": "/x"}
    assert without_fast_compile_flags({"XLA_FLAGS": " ".join(FAST_COMPILE_FLAGS)}) == {}
    assert without_fast_compile_flags({"HOME": "/x"}) == {"HOME": "/x"}

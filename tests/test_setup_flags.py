"""The llama.cpp build flags `make setup` picks: each SIMD extension only where the CPU reports it.

A build that asks for an extension the CPU lacks installs fine and then dies with SIGILL in its
first episode (an AMD EPYC, Zen 4, has AVX-512 VNNI but not AVX-VNNI; the old script assumed it).
"""
from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parent.parent / "scripts" / "llama_cmake_args.sh"

# Flag lines as /proc/cpuinfo prints them (trimmed to what matters here, order as the kernel prints).
BASE = "fpu sse sse2 ssse3 sse4_1 sse4_2 popcnt"
HASWELL = f"{BASE} fma avx f16c avx2 bmi2"
AVX512 = "avx512f avx512dq avx512cd avx512bw avx512vl"
SAPPHIRE_RAPIDS = f"{HASWELL} {AVX512} avx512ifma avx_vnni avx512_bf16 avx512vbmi avx512_vnni amx_bf16 amx_tile amx_int8"
ZEN4 = f"{HASWELL} {AVX512} avx512ifma avx512vbmi avx512_bf16 avx512_vnni avx512_bitalg"
IVY_BRIDGE = f"{BASE} avx f16c"


def cmake_args(tmp_path: Path, flags: str) -> set[str]:
    cpuinfo = tmp_path / "cpuinfo"
    cpuinfo.write_text(f"processor\t: 0\nmodel name\t: test\nflags\t\t: {flags}\n\nprocessor\t: 1\nflags\t\t: {flags}\n")
    out = subprocess.run(["bash", str(SCRIPT), str(cpuinfo)], check=True, capture_output=True, text=True).stdout
    return set(out.split())


def test_zen4_gets_avx512_but_not_avx_vnni(tmp_path: Path) -> None:
    args = cmake_args(tmp_path, ZEN4)
    assert {"-DGGML_NATIVE=OFF", "-DGGML_AVX512=ON", "-DGGML_AVX512_VNNI=ON", "-DGGML_AVX512_VBMI=ON",
            "-DGGML_AVX512_BF16=ON"} <= args
    assert not any("AVX_VNNI" in a for a in args)
    assert [a for a in args if a.startswith("-DGGML_") and a.endswith("=OFF")] == ["-DGGML_NATIVE=OFF"]


def test_sapphire_rapids_gets_every_extension_it_reports(tmp_path: Path) -> None:
    args = cmake_args(tmp_path, SAPPHIRE_RAPIDS)
    assert {"-DGGML_AVX512=ON", "-DGGML_AVX512_VNNI=ON", "-DGGML_AVX512_VBMI=ON", "-DGGML_AVX512_BF16=ON",
            "-DGGML_AVX_VNNI=ON"} <= args


def test_no_avx512_asks_for_none_of_it(tmp_path: Path) -> None:
    args = cmake_args(tmp_path, HASWELL)
    assert not any("AVX512" in a or "AVX_VNNI" in a for a in args)


@pytest.mark.parametrize("missing", ["AVX2", "FMA", "BMI2"])
def test_a_cpu_without_avx2_turns_ggmls_defaults_off(tmp_path: Path, missing: str) -> None:
    args = cmake_args(tmp_path, IVY_BRIDGE)
    assert f"-DGGML_{missing}=OFF" in args
    assert "-DGGML_AVX=OFF" not in args and "-DGGML_F16C=OFF" not in args


def test_avx512_needs_all_five_foundation_sets(tmp_path: Path) -> None:
    # An AVX-512 CPU missing one of the sets GGML_AVX512 compiles for (here BW) gets no AVX-512 build.
    args = cmake_args(tmp_path, HASWELL + " avx512f avx512dq avx512cd avx512vl avx512_vnni")
    assert not any("AVX512" in a for a in args)


def test_this_machine_is_never_asked_for_an_extension_it_lacks() -> None:
    flags = set(next((ln.split(":", 1)[1].split() for ln in Path("/proc/cpuinfo").read_text().splitlines()
                      if ln.startswith("flags")), []))
    out = subprocess.run(["bash", str(SCRIPT)], check=True, capture_output=True, text=True).stdout.split()
    needs = {"-DGGML_AVX512=ON": "avx512bw", "-DGGML_AVX512_VNNI=ON": "avx512_vnni",
             "-DGGML_AVX512_VBMI=ON": "avx512vbmi", "-DGGML_AVX512_BF16=ON": "avx512_bf16",
             "-DGGML_AVX_VNNI=ON": "avx_vnni"}
    asked = [a for a in out if a in needs]
    assert [a for a in asked if needs[a] not in flags] == []


def test_a_study_worker_killed_by_sigill_says_how_to_mend_it() -> None:
    import signal

    from comparison.running.executor import exit_reason

    assert "compiled for another CPU" in exit_reason(-signal.SIGILL)
    assert "./scripts/setup.sh" in exit_reason(-signal.SIGILL)
    assert exit_reason(-signal.SIGSEGV) == "killed by SIGSEGV"

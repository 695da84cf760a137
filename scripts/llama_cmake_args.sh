#!/usr/bin/env bash
# Prints the CMAKE_ARGS llama-cpp-python is compiled with on this CPU (or on the CPU a cpuinfo file
# describes: `scripts/llama_cmake_args.sh FILE`). A native build (-march=native) dies with SIGILL on
# these VMs where the CPU reports AMX, so the build is a generic x86-64 plus each extension the CPU
# reports, each asked for on its own: an AMD EPYC (Zen 4) has AVX-512 VNNI but not AVX-VNNI, and a
# build that assumed it died with SIGILL in its first episode.
set -euo pipefail
CPUINFO=${1:-/proc/cpuinfo}
FLAGS=" $(grep -m1 '^flags' "$CPUINFO" 2>/dev/null | cut -d: -f2) "
has() { [[ "$FLAGS" == *" $1 "* ]]; }
ARGS="-DGGML_NATIVE=OFF -DLLAVA_BUILD=OFF"
# With NATIVE off, ggml turns AVX, AVX2, BMI2, FMA and F16C on by default: off where the CPU lacks one.
for pair in avx:AVX avx2:AVX2 bmi2:BMI2 fma:FMA f16c:F16C; do
  if ! has "${pair%%:*}"; then ARGS="$ARGS -DGGML_${pair##*:}=OFF"; fi
done
if has avx512f && has avx512cd && has avx512vl && has avx512dq && has avx512bw; then
  ARGS="$ARGS -DGGML_AVX512=ON"
  if has avx512_vnni; then ARGS="$ARGS -DGGML_AVX512_VNNI=ON"; fi
  if has avx512vbmi; then ARGS="$ARGS -DGGML_AVX512_VBMI=ON"; fi
  if has avx512_bf16; then ARGS="$ARGS -DGGML_AVX512_BF16=ON"; fi
fi
if has avx_vnni; then ARGS="$ARGS -DGGML_AVX_VNNI=ON"; fi
echo "$ARGS"

cmake_minimum_required(VERSION 3.25)
project(brickray VERSION 0.1.0 LANGUAGES CXX)

# Release unless the user asks otherwise (single-config generators only).
if(NOT CMAKE_BUILD_TYPE AND NOT CMAKE_CONFIGURATION_TYPES)
  set(CMAKE_BUILD_TYPE Release CACHE STRING "Build type" FORCE)
endif()

set(CMAKE_CXX_STANDARD 17)
set(CMAKE_CXX_STANDARD_REQUIRED ON)
set(CMAKE_CXX_EXTENSIONS OFF)
set(CMAKE_EXPORT_COMPILE_COMMANDS ON)
set(CMAKE_RUNTIME_OUTPUT_DIRECTORY ${CMAKE_BINARY_DIR}/bin)

option(BRICKRAY_BUILD_TESTS "Build the brickray test suite" ON)
option(BRICKRAY_BUILD_BENCHMARKS "Build the brickray Google Benchmark binaries" ON)
option(BRICKRAY_NATIVE "Compile for the host CPU (-march=native)" OFF)
option(BRICKRAY_SIMD "Render-core SIMD kernels for AVX-512/AVX2/SSE4, picked at run time (OFF: Highway's scalar target only)" ON)
option(BRICKRAY_FUZZ "Build the libFuzzer targets of tests/fuzz (target brickray_fuzzers); everything under ASan+UBSan, needs clang" OFF)

add_compile_options(-Wall -Wextra)
# No fused multiply-add contraction anywhere: a pixel is a pure function of scene and volume,
# and the render core's SIMD paths equal its scalar paths bit for bit only when every a·b + c
# is rounded twice on every target (the default for ISO C++, made explicit for -march=native
# and the per-target code Highway compiles with FMA enabled).
add_compile_options(-ffp-contract=off)
if(BRICKRAY_NATIVE)
  add_compile_options(-march=native)
endif()

# Fuzzing (scripts/fuzz.sh): every library is instrumented for libFuzzer's coverage and
# sanitized; only the fuzz executables link libFuzzer's main (tests/fuzz).
if(BRICKRAY_FUZZ)
  if(NOT CMAKE_CXX_COMPILER_ID STREQUAL "Clang")
    message(FATAL_ERROR "BRICKRAY_FUZZ needs clang (CC=clang-14 CXX=clang++-14), not ${CMAKE_CXX_COMPILER_ID}")
  endif()
  add_compile_options(-fsanitize=address,undefined -fno-sanitize-recover=undefined -fsanitize=fuzzer-no-link
                      -fno-omit-frame-pointer -g -O1)
  # Narrowing in braces is a warning in g++ and an error in clang; some tests have it, and the
  # tests build here too (under the sanitizers).
  add_compile_options(-Wno-c++11-narrowing)
  add_link_options(-fsanitize=address,undefined)
endif()

include(cmake/BrickrayDependencies.cmake)

add_subdirectory(common)
add_subdirectory(proto)
add_subdirectory(dataserver)
add_subdirectory(master)
add_subdirectory(deploy)
add_subdirectory(worker)

if(BRICKRAY_BUILD_TESTS)
  enable_testing()
  add_subdirectory(tests)
endif()
if(BRICKRAY_FUZZ)
  add_subdirectory(tests/fuzz)
endif()

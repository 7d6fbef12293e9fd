# One gtest binary per module and label. Test files are picked up by folder, so adding a test
# file needs no CMake change. Labels: unit, golden, stability, integration, tsan.
include(GoogleTest)

set(BRICKRAY_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" CACHE PATH
    "Folder with the real volumes (../shared/data); tests that need it skip when it is absent")

add_library(brickray_test_support STATIC support/test_support.cpp support/process.cpp support/leftovers.cpp)
target_include_directories(brickray_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(brickray_test_support PUBLIC
  BRICKRAY_DATA_DIR="${BRICKRAY_DATA_DIR}"
  BRICKRAY_SOURCE_DIR="${PROJECT_SOURCE_DIR}"
  BRICKRAY_BINARY_DIR="${CMAKE_BINARY_DIR}")
target_link_libraries(brickray_test_support PUBLIC brickray_common GTest::gtest)

function(brickray_add_test_binary name folder label)
  file(GLOB srcs CONFIGURE_DEPENDS ${CMAKE_CURRENT_SOURCE_DIR}/${folder}/*.cpp)
  if(NOT srcs)
    return()
  endif()
  add_executable(${name} ${srcs})
  target_link_libraries(${name} PRIVATE brickray_test_support ${ARGN} GTest::gtest_main)
  gtest_discover_tests(${name}
    WORKING_DIRECTORY ${CMAKE_BINARY_DIR}
    PROPERTIES LABELS ${label}
    DISCOVERY_TIMEOUT 60)
endfunction()

brickray_add_test_binary(brickray_common_tests common unit)
brickray_add_test_binary(brickray_render_tests render unit brickray_render brickray_dataserver hwy::hwy OpenVDB::openvdb)
if(TARGET brickray_render_tests)
  add_dependencies(brickray_render_tests brickray)  # the in-place memory test runs `brickray render`
endif()
brickray_add_test_binary(brickray_stability_tests stability stability brickray_render)
brickray_add_test_binary(brickray_golden_tests golden golden brickray_render)
brickray_add_test_binary(brickray_study_tests study unit brickray_study nlohmann_json::nlohmann_json)
brickray_add_test_binary(brickray_master_tests master unit brickray_master)
brickray_add_test_binary(brickray_proto_tests proto unit brickray_proto)
brickray_add_test_binary(brickray_dataserver_tests dataserver unit brickray_dataserver PkgConfig::OIIO OpenVDB::openvdb)

if(BRICKRAY_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()

# The CLI as a user meets it (tests/cli): real `brickray` processes, exit status and the files
# they write compared with in-process renders.
brickray_add_test_binary(brickray_cli_tests cli unit brickray_render nlohmann_json::nlohmann_json)
if(TARGET brickray_cli_tests)
  add_dependencies(brickray_cli_tests brickray)
endif()

# Interop with zarr-python 3 from PyPI (a virtual environment in the build folder; skipped
# without the real data or without PyPI).
add_test(NAME Interop.ZarrPython
  COMMAND bash ${CMAKE_CURRENT_SOURCE_DIR}/interop/zarr_python_test.sh $<TARGET_FILE:brickray> ${CMAKE_BINARY_DIR}
          ${BRICKRAY_DATA_DIR})
set_tests_properties(Interop.ZarrPython PROPERTIES LABELS unit SKIP_RETURN_CODE 77 TIMEOUT 600)

# Integration tests: real DataServer processes and worker-like clients on loopback (label
# integration). brickray_cache_probe is the client process they start.
add_executable(brickray_cache_probe tools/cache_probe.cpp)
target_link_libraries(brickray_cache_probe PRIVATE brickray_dataserver_rpc)
add_executable(brickray_stall_worker tools/stall_worker.cpp)
target_link_libraries(brickray_stall_worker PRIVATE brickray_proto)
brickray_add_test_binary(brickray_integration_tests integration integration brickray_worker_node brickray_dataserver brickray_study
  brickray_master_rpc brickray_proto nlohmann_json::nlohmann_json)
if(TARGET brickray_integration_tests)
  add_dependencies(brickray_integration_tests brickray_cache_probe brickray_stall_worker brickray-dataserver brickray-master brickray-worker brickray)
endif()

# Not in a BRICKRAY_FUZZ build: ThreadSanitizer does not combine with its AddressSanitizer.
if(NOT BRICKRAY_FUZZ)
# The slot table's pin protocol under ThreadSanitizer (label tsan): the segment and slot table
# sources compiled into one instrumented test binary (gtest itself is not instrumented, which
# TSan tolerates). The same test also runs uninstrumented in brickray_tsan_free_tests (unit).
set(BRICKRAY_TSAN_SOURCES ${PROJECT_SOURCE_DIR}/dataserver/shm_segment.cpp ${PROJECT_SOURCE_DIR}/dataserver/slot_table.cpp
    ${PROJECT_SOURCE_DIR}/common/error.cpp ${CMAKE_CURRENT_SOURCE_DIR}/tsan/slot_table_stress_test.cpp)
add_executable(brickray_tsan_tests ${BRICKRAY_TSAN_SOURCES})
target_include_directories(brickray_tsan_tests PRIVATE ${PROJECT_SOURCE_DIR})
target_compile_options(brickray_tsan_tests PRIVATE -fsanitize=thread -O1 -g)
target_link_options(brickray_tsan_tests PRIVATE -fsanitize=thread)
target_link_libraries(brickray_tsan_tests PRIVATE GTest::gtest GTest::gtest_main Threads::Threads rt)
gtest_discover_tests(brickray_tsan_tests WORKING_DIRECTORY ${CMAKE_BINARY_DIR} TEST_PREFIX "Tsan."
  PROPERTIES LABELS tsan ENVIRONMENT "TSAN_OPTIONS=halt_on_error=1 exitcode=66" DISCOVERY_TIMEOUT 60)
add_executable(brickray_tsan_free_tests ${BRICKRAY_TSAN_SOURCES})
target_include_directories(brickray_tsan_free_tests PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(brickray_tsan_free_tests PRIVATE GTest::gtest GTest::gtest_main Threads::Threads rt)
gtest_discover_tests(brickray_tsan_free_tests WORKING_DIRECTORY ${CMAKE_BINARY_DIR} PROPERTIES LABELS unit DISCOVERY_TIMEOUT 60)
endif()

# Deployment (label integration): the Slurm batch script under a real slurmctld and two slurmd
# on this host (skipped, exit 77, without root), and the Kubernetes manifests validated offline.
add_test(NAME Deploy.SlurmJobServesFramesAndLeavesNothing
  COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/test_slurm.sh ${CMAKE_BINARY_DIR})
set_tests_properties(Deploy.SlurmJobServesFramesAndLeavesNothing PROPERTIES LABELS integration SKIP_RETURN_CODE 77
  TIMEOUT 600 RUN_SERIAL TRUE)
add_test(NAME Deploy.EmulatedHostsSurviveALinkCut COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/test_netns.sh ${CMAKE_BINARY_DIR})
set_tests_properties(Deploy.EmulatedHostsSurviveALinkCut PROPERTIES LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 600
  RUN_SERIAL TRUE)
add_test(NAME Deploy.KubernetesManifestsValidateStrictly COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/validate_k8s.sh)
set_tests_properties(Deploy.KubernetesManifestsValidateStrictly PROPERTIES LABELS integration SKIP_RETURN_CODE 77
  TIMEOUT 300)

# libFuzzer targets (tests/fuzz) under ASan+UBSan, 10 s each, built by clang into BUILD-fuzz
# (label fuzz; run alone, since it builds; skipped, exit 77, where clang cannot be installed).
if(NOT BRICKRAY_FUZZ)
  add_test(NAME Fuzz.EveryTargetBriefly COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/fuzz.sh 10)
  set_tests_properties(Fuzz.EveryTargetBriefly PROPERTIES LABELS fuzz SKIP_RETURN_CODE 77 TIMEOUT 2400 RUN_SERIAL TRUE
    ENVIRONMENT "BRICKRAY_FUZZ_BUILD_DIR=${CMAKE_BINARY_DIR}-fuzz")
endif()

# The browser viewer (master/web) in Debian's chromium driven by Playwright, against a real local
# cluster (label integration; skipped, exit 77, without chromium or PyPI).
add_test(NAME Viewer.BrowserAgainstALocalCluster COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/test_viewer.sh ${CMAKE_BINARY_DIR})
set_tests_properties(Viewer.BrowserAgainstALocalCluster PROPERTIES LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 600)

# The Python package (proto/python) in a virtual environment, with pytest against a real local
# cluster (label integration; skipped, exit 77, where no virtual environment can be made).
add_test(NAME Python.ClientAgainstALocalCluster COMMAND bash ${PROJECT_SOURCE_DIR}/scripts/test_python.sh ${CMAKE_BINARY_DIR})
set_tests_properties(Python.ClientAgainstALocalCluster PROPERTIES LABELS integration SKIP_RETURN_CODE 77 TIMEOUT 900)

# One gtest binary per module and label. Test files are picked up by folder, so adding a test
# file needs no CMake change. Labels: unit, golden, stability.
include(GoogleTest)

set(BRICKRAY_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" CACHE PATH
    "Folder with the real volumes (../shared/data); tests that need it skip when it is absent")

add_library(brickray_test_support STATIC support/test_support.cpp support/process.cpp)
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
brickray_add_test_binary(brickray_render_tests render unit brickray_render brickray_dataserver)
brickray_add_test_binary(brickray_stability_tests stability stability brickray_render)
brickray_add_test_binary(brickray_golden_tests golden golden brickray_render)
brickray_add_test_binary(brickray_master_tests master unit brickray_master)
brickray_add_test_binary(brickray_dataserver_tests dataserver unit brickray_dataserver PkgConfig::OIIO OpenVDB::openvdb)

if(BRICKRAY_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()

# The CLI as a user meets it: exit status and messages for good and bad input.
set(BRICKRAY_CLI_TMP ${CMAKE_BINARY_DIR}/cli-test)
file(MAKE_DIRECTORY ${BRICKRAY_CLI_TMP})
file(WRITE ${BRICKRAY_CLI_TMP}/ml.json
  "{\"volume\":{\"path\":\"procedural:marschner-lobb:41\"},\"camera\":{\"eye\":[2.6,-1.9,2.2],\"lookAt\":[0,0,0],\"up\":[0,0,1]},\"image\":{\"width\":64,\"height\":48},\"render\":{\"iso\":{\"values\":[0.5]}}}")
file(WRITE ${BRICKRAY_CLI_TMP}/bad_json.json "{\"volume\": {\"path\": \"x.raw\"},, }")
file(WRITE ${BRICKRAY_CLI_TMP}/unknown_key.json
  "{\"volume\":{\"path\":\"procedural:sphere:8\"},\"camera\":{\"eye\":[3,0,0],\"lookAt\":[0,0,0]},\"render\":{\"iso\":{\"values\":[0.5],\"colour\":[1,0,0]}}}")
file(WRITE ${BRICKRAY_CLI_TMP}/missing_volume.json
  "{\"volume\":{\"path\":\"no_such_volume.nhdr\"},\"camera\":{\"eye\":[3,0,0],\"lookAt\":[0,0,0]},\"render\":{\"iso\":{\"values\":[0.5]}}}")
add_test(NAME Cli.RenderWritesPngExrAndStats
  COMMAND brickray render ${BRICKRAY_CLI_TMP}/ml.json -o ${BRICKRAY_CLI_TMP}/ml.png --exr ${BRICKRAY_CLI_TMP}/ml.exr --stats --threads 2)
set_tests_properties(Cli.RenderWritesPngExrAndStats PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "wrote .*ml\\.png.*min/max grid for time step 0: 2 level.*rays +3072 cast")
add_test(NAME Cli.BadJsonNamesFileAndPosition COMMAND brickray render ${BRICKRAY_CLI_TMP}/bad_json.json -o ${BRICKRAY_CLI_TMP}/x.png)
set_tests_properties(Cli.BadJsonNamesFileAndPosition PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "error: .*bad_json\\.json.*line 1")
add_test(NAME Cli.UnknownKeyIsNamed COMMAND brickray render ${BRICKRAY_CLI_TMP}/unknown_key.json -o ${BRICKRAY_CLI_TMP}/x.png)
set_tests_properties(Cli.UnknownKeyIsNamed PROPERTIES LABELS unit PASS_REGULAR_EXPRESSION "render\\.iso\\.colour")
add_test(NAME Cli.MissingVolumeIsNamed COMMAND brickray render ${BRICKRAY_CLI_TMP}/missing_volume.json -o ${BRICKRAY_CLI_TMP}/x.png)
set_tests_properties(Cli.MissingVolumeIsNamed PROPERTIES LABELS unit PASS_REGULAR_EXPRESSION "no_such_volume\\.nhdr.*not found")
add_test(NAME Cli.ErrorsExitWithStatusOne
  COMMAND sh -c "$<TARGET_FILE:brickray> render ${BRICKRAY_CLI_TMP}/missing_volume.json -o ${BRICKRAY_CLI_TMP}/x.png; test $? -eq 1")
set_tests_properties(Cli.ErrorsExitWithStatusOne PROPERTIES LABELS unit)
add_test(NAME Cli.UsageErrorsExitWithStatusTwo COMMAND sh -c "$<TARGET_FILE:brickray> render; test $? -eq 2")
set_tests_properties(Cli.UsageErrorsExitWithStatusTwo PROPERTIES LABELS unit)

# Volume modes through the CLI: the value channel in the EXR, an orbit's frames and timings,
# the resolved transfer function, and a bad transfer function named by its key.
file(WRITE ${BRICKRAY_CLI_TMP}/ml_mip.json
  "{\"volume\":{\"path\":\"procedural:marschner-lobb:41\"},\"camera\":{\"eye\":[2.6,-1.9,2.2],\"lookAt\":[0,0,0],\"up\":[0,0,1]},\"image\":{\"width\":32,\"height\":24},\"transferFunction\":{\"colormap\":\"viridis\"},\"render\":{\"mode\":\"mip\"}}")
file(WRITE ${BRICKRAY_CLI_TMP}/ml_dvr_bad_tf.json
  "{\"volume\":{\"path\":\"procedural:marschner-lobb:41\"},\"camera\":{\"eye\":[2.6,-1.9,2.2],\"lookAt\":[0,0,0],\"up\":[0,0,1]},\"transferFunction\":{\"opacity\":[[0.5,0.2],[0.1,0.4]]},\"render\":{\"mode\":\"dvr\"}}")
add_test(NAME Cli.MipWritesValueChannelAndSampleStats
  COMMAND brickray render ${BRICKRAY_CLI_TMP}/ml_mip.json -o ${BRICKRAY_CLI_TMP}/ml_mip.png --exr ${BRICKRAY_CLI_TMP}/ml_mip.exr --stats)
set_tests_properties(Cli.MipWritesValueChannelAndSampleStats PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "R G B A Z value.*scene +mip.*samples +[1-9][0-9]* taken.*nodes +[0-9]+ visited, [0-9]+ skipped")
add_test(NAME Cli.OrbitWritesFramesAndTimes
  COMMAND brickray render ${BRICKRAY_CLI_TMP}/ml_mip.json -o ${BRICKRAY_CLI_TMP}/orbit.png --orbit 3 --threads 1)
set_tests_properties(Cli.OrbitWritesFramesAndTimes PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "frame 0 [0-9.]+\nframe 1 [0-9.]+\nframe 2 [0-9.]+\nmedian [0-9.]+\nwrote 3 frames .*orbit_000\\.png .. .*orbit_002\\.png")
add_test(NAME Cli.TfPrintsTheResolvedTransferFunction COMMAND brickray tf ${BRICKRAY_CLI_TMP}/ml_mip.json)
set_tests_properties(Cli.TfPrintsTheResolvedTransferFunction PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "\"colors\": \\[\\[[-0-9.e]+, 0\\.0[0-9]+.*\"opacity\": \\[\\[[-0-9.e]+, 1\\]\\].*\"opacityUnitDistance\": 0\\.05")
add_test(NAME Cli.BadTransferFunctionIsNamed COMMAND brickray render ${BRICKRAY_CLI_TMP}/ml_dvr_bad_tf.json -o ${BRICKRAY_CLI_TMP}/x.png)
set_tests_properties(Cli.BadTransferFunctionIsNamed PROPERTIES LABELS unit
  PASS_REGULAR_EXPRESSION "error: .*ml_dvr_bad_tf\\.json.*transferFunction\\.opacity\\[1\\].*must not decrease")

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
brickray_add_test_binary(brickray_integration_tests integration integration brickray_worker_node brickray_dataserver
  brickray_master_rpc brickray_proto nlohmann_json::nlohmann_json)
if(TARGET brickray_integration_tests)
  add_dependencies(brickray_integration_tests brickray_cache_probe brickray-dataserver brickray-master brickray-worker brickray)
endif()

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

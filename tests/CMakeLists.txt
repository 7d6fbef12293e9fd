# One gtest binary per module and label. Test files are picked up by folder, so adding a test
# file needs no CMake change. Labels: unit, golden, stability.
include(GoogleTest)

set(BRICKRAY_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data" CACHE PATH
    "Folder with the real volumes (../shared/data); tests that need it skip when it is absent")

add_library(brickray_test_support STATIC support/test_support.cpp)
target_include_directories(brickray_test_support PUBLIC ${PROJECT_SOURCE_DIR})
target_compile_definitions(brickray_test_support PUBLIC
  BRICKRAY_DATA_DIR="${BRICKRAY_DATA_DIR}"
  BRICKRAY_SOURCE_DIR="${PROJECT_SOURCE_DIR}")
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
brickray_add_test_binary(brickray_render_tests render unit brickray_render)
brickray_add_test_binary(brickray_stability_tests stability stability brickray_render)
brickray_add_test_binary(brickray_golden_tests golden golden brickray_render)

if(BRICKRAY_BUILD_BENCHMARKS)
  add_subdirectory(bench)
endif()

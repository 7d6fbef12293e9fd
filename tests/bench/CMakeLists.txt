# brickray_render_bench: Google Benchmark figures of the render core (rays/s per method and
# thread count, min/max grid build, iso-value change to frame). scripts/bench_render.sh builds
# and runs it. Benchmarks report figures; no test asserts a timing (STYLE.md).
add_executable(brickray_render_bench ${CMAKE_CURRENT_LIST_DIR}/render_bench.cpp)
target_link_libraries(brickray_render_bench PRIVATE brickray_render brickray_common TBB::tbb benchmark::benchmark)

# The real-data folder (embryo); tests/CMakeLists.txt defines the cache entry, a standalone
# include of this folder falls back to the same default.
if(NOT DEFINED BRICKRAY_DATA_DIR)
  set(BRICKRAY_DATA_DIR "${PROJECT_SOURCE_DIR}/../shared/data")
endif()
target_compile_definitions(brickray_render_bench PRIVATE
  BRICKRAY_DATA_DIR="${BRICKRAY_DATA_DIR}"
  BRICKRAY_SOURCE_DIR="${PROJECT_SOURCE_DIR}")

# brickray_dataserver_bench: brick access latency through the DataServer (shared-memory hit,
# store read, local miss, peer fetch over loopback). scripts/bench_dataserver.sh runs it.
add_executable(brickray_dataserver_bench ${CMAKE_CURRENT_LIST_DIR}/dataserver_bench.cpp
               ${PROJECT_SOURCE_DIR}/tests/support/process.cpp)
target_include_directories(brickray_dataserver_bench PRIVATE ${PROJECT_SOURCE_DIR})
target_link_libraries(brickray_dataserver_bench PRIVATE brickray_dataserver_rpc brickray_proto brickray_common benchmark::benchmark)
target_compile_definitions(brickray_dataserver_bench PRIVATE
  BRICKRAY_DATA_DIR="${BRICKRAY_DATA_DIR}" BRICKRAY_BINARY_DIR="${CMAKE_BINARY_DIR}")
add_dependencies(brickray_dataserver_bench brickray-dataserver)

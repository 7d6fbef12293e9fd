# libFuzzer targets (BRICKRAY_FUZZ=ON, clang): one executable per parser of untrusted bytes,
# brickray_fuzz_<target> in bin/. `brickray_fuzzers` builds them and only what they link, so a
# fuzz build need not build the rest of the tree. scripts/fuzz.sh builds and runs them; seeds
# are in seeds/<target>/.
set(BRICKRAY_FUZZ_TARGETS scene session_patch zarr_meta chunk grid headers tile_planes proto)

add_library(brickray_fuzz_support STATIC fuzz_support.cpp)
target_include_directories(brickray_fuzz_support PUBLIC ${PROJECT_SOURCE_DIR})
target_link_libraries(brickray_fuzz_support PUBLIC brickray_common)

add_custom_target(brickray_fuzzers)
foreach(t ${BRICKRAY_FUZZ_TARGETS})
  add_executable(brickray_fuzz_${t} ${t}_fuzzer.cpp)
  target_link_libraries(brickray_fuzz_${t} PRIVATE brickray_fuzz_support)
  target_link_options(brickray_fuzz_${t} PRIVATE -fsanitize=fuzzer)
  add_dependencies(brickray_fuzzers brickray_fuzz_${t})
endforeach()
target_link_libraries(brickray_fuzz_session_patch PRIVATE brickray_master)
target_link_libraries(brickray_fuzz_zarr_meta PRIVATE nlohmann_json::nlohmann_json)
target_link_libraries(brickray_fuzz_proto PRIVATE brickray_master brickray_proto)

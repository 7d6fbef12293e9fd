add_subdirectory(render)

# The user-facing CLI: brickray render | info | tf | ingest.
add_executable(brickray cli/brickray_main.cpp)
target_link_libraries(brickray PRIVATE brickray_render brickray_dataserver brickray_common TBB::tbb CLI11::CLI11)
